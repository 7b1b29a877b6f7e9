//! `d2a run`: the party as separate processes: a router (or an existing one), the GM, one agent process
//! per participant, each supervised with a restart policy; a live progress display; per-process logs and
//! run metadata (restarts included); the trace's path at the end.
//!
//! Given the id of an interrupted run (`--run-id`), it resumes it: the GM replays its journal and the agents
//! their snapshots.

use crate::children::{tail, terminate};
use crate::credentials::RunSecrets;
use crate::preflight::ModelServer;
use crate::progress::{Output, Progress};
use crate::supervise::{next_restart, sleep_until, wait_any, RestartOptions, RestartRecord, Supervised, Verdict};
use anyhow::{bail, Context};
use bus_schema::acl::Grant;
use bus_schema::{RunId, RunKeys};
use serde_json::json;
use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Everything `d2a run` was asked for.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The scenario file.
    pub scenario: PathBuf,
    /// Steps to simulate.
    pub steps: u32,
    /// Run seed; drawn at random when not given.
    pub seed: Option<u64>,
    /// Run id; made up when not given.
    pub run_id: Option<RunId>,
    /// Directory of run outputs.
    pub out: PathBuf,
    /// Where our router listens (when not joining one). None: the default endpoint, or a free port when
    /// another process holds it.
    pub listen: Option<String>,
    /// An existing router to join instead of opening one.
    pub connect: Option<String>,
    /// How long to wait for the router at `connect` before giving up.
    pub wait: Duration,
    /// The model server the participants will call, checked before any of them starts (None: embedded, or
    /// `--replay`, which calls no model).
    pub model_server: Option<ModelServer>,
    /// Model options passed through to the GM and every agent (`--llm ...`, `--model ...`).
    pub llm_args: Vec<String>,
    /// Options passed to every agent only (ablations: `--width`, `--description`, `--initial`).
    pub agent_args: Vec<String>,
    /// Draw the progress display (off for experiments' inner runs).
    pub show_progress: bool,
    /// How often a run without a terminal says who is still thinking.
    pub heartbeat: Duration,
    /// How children that exit are restarted.
    pub restart: RestartOptions,
    /// Milliseconds the GM waits for a participant that went away before marking it absent for the step.
    pub grace_ms: u64,
    /// Participants played as another kind for this run (`--agent Alice=babyagi`), told to the GM and agents.
    pub kinds: Vec<scenario::KindOverride>,
    /// `--secure`: per-run credentials for every process, a router that demands them and enforces the
    /// access-control list of the key layout (also on when the scenario says `secure = true`).
    pub secure: bool,
    /// TLS files of the run's router (with `tls_listen`, for links from routers on other hosts).
    pub tls: Option<bus_schema::RouterTls>,
    /// A further endpoint (`tls/HOST:PORT`) where the run's router listens for other routers.
    pub tls_listen: Option<String>,
}

fn now_secs() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0)
}

/// How long the model server may take to answer the check before the run starts.
const PREFLIGHT_TIMEOUT: Duration = Duration::from_secs(4);

/// Removes a run directory this run created, unless disarmed: a run that fails before it starts leaves
/// nothing behind (a directory that existed before, a run being resumed, is never removed).
struct NewRunDir {
    path: Option<PathBuf>,
}

impl NewRunDir {
    fn create(path: &Path) -> anyhow::Result<Self> {
        let existed = path.exists();
        std::fs::create_dir_all(path.join("logs")).with_context(|| format!("creating {}", path.display()))?;
        Ok(Self { path: (!existed).then(|| path.to_owned()) })
    }

    /// The run has started: its directory holds logs worth keeping.
    fn keep(&mut self) {
        self.path = None;
    }
}

impl Drop for NewRunDir {
    fn drop(&mut self) {
        if let Some(path) = &self.path {
            let _ = std::fs::remove_dir_all(path);
        }
    }
}

/// Runs the party to the end and returns the trace's path.
pub async fn run_party(options: RunOptions, shutdown: impl Future<Output = ()>) -> anyhow::Result<PathBuf> {
    let (mut scenario, scenario_text) = scenario::load_with_text(&options.scenario)?;
    scenario.override_kinds(&options.kinds)?;
    anyhow::ensure!((1..=10_080).contains(&options.steps), "--steps must be between 1 and 10080");
    let run = match &options.run_id {
        Some(id) => id.clone(),
        None => RunId::new(format!("{}-{}", scenario.name, &uuid::Uuid::new_v4().simple().to_string()[..8]))
            .context("the scenario name makes no valid run id; pass --run-id")?,
    };
    let run_dir = options.out.join(run.as_str());
    // A resume must be the same run; checked before anything is started or written.
    let resumed = crate::resume::existing_start(&run_dir)
        .with_context(|| format!("reading the journal of run {run} in {}", run_dir.display()))?;
    let seed = match &resumed {
        Some(start) => crate::resume::check_resume(start, options.seed, options.steps, &scenario_text)?,
        None => options.seed.unwrap_or_else(|| u64::from(uuid::Uuid::new_v4().as_fields().0)),
    };
    // A finished run (given as it was made: anything else was refused above) is said to be so, and nothing
    // is started or written.
    if let Some(trace) = finished_already(&run_dir) {
        crate::say!(
            "run {run} (seed {seed}) is finished already; its trace is {} (nothing was started, nothing changed; `d2a report {}` \
             draws it, another --run-id starts a new run)",
            trace.display(),
            run_dir.display()
        );
        return Ok(trace);
    }
    if resumed.is_some() {
        crate::say!("run {run}: resuming from its journal (seed {seed})");
    }
    let scenario_path =
        options.scenario.canonicalize().with_context(|| format!("resolving {}", options.scenario.display()))?;
    let secure = options.secure || scenario.secure;
    if secure && options.connect.is_some() {
        bail!(
            "a --secure run opens its own router (the run's credentials are made with it); instead of --connect, \
             link the other hosts' routers to it (--tls-listen, see the README)"
        );
    }
    if (options.tls_listen.is_some() || options.tls.is_some()) && !secure {
        bail!("--tls-listen and the TLS files go with --secure (the certificates are how the routers know each other)");
    }
    if scenario.secure && !options.secure {
        crate::say!("run {run}: scenario {} requires --secure; the run is secure", scenario.name);
    }
    if let Some(server) = &options.model_server {
        server
            .check(PREFLIGHT_TIMEOUT)
            .await
            .context("the model server does not answer; no participant was started")?;
    }

    let mut new_run_dir = NewRunDir::create(&run_dir)?;
    let secrets = if secure {
        let grants: Vec<Grant> = scenario.participants.iter().map(|p| Grant::Participant(p.name.clone())).collect();
        Some(RunSecrets::issue(&run_dir, &run, &grants).context("issuing the run's credentials")?)
    } else {
        None
    };
    let (session, endpoint) = match &options.connect {
        Some(e) => {
            let plain = bus_schema::ClientSecurity::default();
            (crate::locate::connect(e, &plain, options.wait, "d2a run").await?, e.clone())
        }
        None => {
            let security = secrets.as_ref().map(|s| s.router_security(options.tls.clone()));
            open_router(options.listen.as_deref(), options.tls_listen.as_deref(), security.as_ref()).await?
        }
    };
    let logs = run_dir.join("logs");
    crate::say!(
        "run {run}: router {} {endpoint}; seed {seed}; {} steps",
        if options.connect.is_some() { "joined at" } else { "listening at" },
        options.steps
    );
    crate::say!("tap it live: d2a tap --run-dir {}   (or: --connect {endpoint} --run {run})", run_dir.display());

    let keys = RunKeys::new(run.clone());
    let tap = session.declare_subscriber(keys.all()).await.map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;

    let common = |extra: Vec<String>| -> Vec<String> {
        let mut args = vec![
            "--connect".into(),
            endpoint.clone(),
            "--run".into(),
            run.to_string(),
            "--scenario".into(),
            scenario_path.display().to_string(),
            "--seed".into(),
            seed.to_string(),
        ];
        for k in &options.kinds {
            args.extend(["--agent".to_owned(), format!("{}={}", k.name, k.kind.as_str())]);
        }
        args.extend(extra);
        args.extend(options.llm_args.iter().cloned());
        args
    };
    let gm_args = common(vec![
        "--steps".into(),
        options.steps.to_string(),
        "--out".into(),
        options.out.display().to_string(),
        "--grace-ms".into(),
        options.grace_ms.to_string(),
    ]);
    // Each process is handed the path of its own credential file, never the secret itself.
    let credential = |path: Option<PathBuf>| -> Vec<String> {
        path.map(|p| vec!["--credentials".to_owned(), p.display().to_string()]).unwrap_or_default()
    };
    let mut gm_args = gm_args;
    gm_args.extend(credential(secrets.as_ref().map(RunSecrets::gm)));
    let mut children = vec![Supervised::start("gm", "d2a-gm", gm_args, logs.join("gm.log"))?];
    for p in &scenario.participants {
        let label = p.name.to_string();
        if p.kind == scenario::AgentKind::Human {
            // A person plays this one from their own terminal; the GM waits for them as for anyone.
            // `d2a play --run-dir` takes the scenario, seed and the agents' options from meta.json.
            crate::say!(
                "{label} is played by a person: in another terminal, run\n  d2a play {label} --run-dir {}   (it takes the run's model options from there)",
                run_dir.display()
            );
            continue;
        }
        let mut extra =
            vec!["--name".into(), label.clone(), "--state-dir".into(), run_dir.join("agents").display().to_string()];
        // This launcher keeps the GM going (and takes every child with it when it dies): its agents never
        // give up on the GM, however long it takes to start.
        extra.extend(["--gm-wait-secs".into(), "0".into()]);
        extra.extend(options.agent_args.iter().cloned());
        extra.extend(credential(secrets.as_ref().map(|s| s.participant(&p.name)).transpose()?));
        children.push(Supervised::start(&label, "d2a-agent", common(extra), logs.join(format!("{label}.log")))?);
    }
    new_run_dir.keep();
    let started = now_secs();
    let mut restarts: Vec<RestartRecord> = Vec::new();
    let meta = |status: &str, children: &[Supervised], restarts: &[RestartRecord]| {
        let mut pids = serde_json::Map::new();
        pids.insert("d2a".into(), json!(std::process::id()));
        for c in children {
            pids.insert(c.label.clone(), json!(c.pid()));
        }
        json!({
            "run": run.as_str(), "scenario": scenario.name, "scenario_file": scenario_path, "steps": options.steps,
            "seed": seed, "endpoint": endpoint, "llm_args": options.llm_args, "agent_args": options.agent_args,
            "restart_policy": options.restart, "grace_ms": options.grace_ms, "secure": secure, "processes": pids, "restarts": restarts,
            "started_unix": started, "status": status, "updated_unix": now_secs(),
        })
    };
    let mut meta_file = MetaFile { path: run_dir.join("meta.json"), last: None, settled: false };
    meta_file.write(meta("running", &children, &restarts))?;

    let mut progress = Progress::new(options.steps, Output::detect(options.show_progress));
    let mut heartbeat = tokio::time::interval_at(tokio::time::Instant::now() + options.heartbeat, options.heartbeat);
    tokio::pin!(shutdown);
    // The live GM's answer to an event that says the run is finished, while it is awaited.
    let mut confirming: Option<tokio::task::JoinHandle<bool>> = None;
    let started_at = std::time::Instant::now();
    let outcome: Result<(), Ended> = loop {
        let due = next_restart(&children);
        tokio::select! {
            _ = &mut shutdown => break Err(Ended::Interrupted),
            _ = heartbeat.tick() => progress.heartbeat(),
            sample = tap.recv_async() => {
                if let Ok(sample) = sample {
                    observe(&mut progress, &sample, &mut confirming, &session, &keys);
                }
            }
            confirmed = async { confirming.as_mut().expect("awaited only while set").await }, if confirming.is_some() => {
                confirming = None;
                progress.finished |= confirmed.unwrap_or(false);
            }
            () = sleep_until(due) => {
                let mut changed = false;
                let mut failed = None;
                for c in &mut children {
                    let record = match c.restart_if_due() {
                        Ok(record) => record,
                        Err(e) => {
                            failed = Some(e);
                            break;
                        }
                    };
                    if let Some(record) = record {
                        progress.restarted(&format!("{} restarted (attempt {}, previous exit: {})", record.participant, record.attempt, record.exit));
                        restarts.push(record);
                        changed = true;
                    }
                }
                if let Some(e) = failed {
                    break Err(Ended::Failed(e));
                }
                if changed {
                    if let Err(e) = meta_file.write(meta("running", &children, &restarts)) {
                        break Err(Ended::Failed(e));
                    }
                }
            }
            (i, status) = wait_any(&mut children) => {
                let status = match status {
                    Ok(s) => s,
                    Err(e) => break Err(Ended::Failed(anyhow::anyhow!("waiting for {}: {e}", children[i].label))),
                };
                let child = &mut children[i];
                if child.label == "gm" && status.success() {
                    child.process = None;
                    break Ok(());
                }
                if child.label != "gm" && status.success() && !progress.finished {
                    // A participant that exits cleanly believes the run is over: the event that told it so may
                    // still be queued here, or its confirmation under way. Both are read before judging.
                    while let Ok(Some(sample)) = tap.try_recv() {
                        observe(&mut progress, &sample, &mut confirming, &session, &keys);
                    }
                    if let Some(pending) = confirming.take() {
                        progress.finished |= pending.await.unwrap_or(false);
                    }
                }
                let child = &mut children[i];
                if child.label != "gm" && progress.finished && status.success() {
                    child.process = None;
                    continue;
                }
                let log = child.log.clone();
                match child.exited(&status, &options.restart) {
                    Verdict::Restart(delay) => progress.println(format!("{} exited ({status}); restarting in {} ms", child.label, delay.as_millis())),
                    Verdict::StayDown(why) if child.label != "gm" => progress.println(format!("{why}; the run goes on without it")),
                    Verdict::StayDown(why) | Verdict::GiveUp(why) => {
                        break Err(Ended::Failed(anyhow::anyhow!("{why}; its log ({}) ends with:\n{}", log.display(), tail(&log, 15))));
                    }
                }
                if let Err(e) = meta_file.write(meta("running", &children, &restarts)) {
                    break Err(Ended::Failed(e));
                }
            }
        }
    };
    progress.finish();

    // Let the agents leave on their own (they exit when the GM announces the end), then make sure. The GM is
    // first in `children`: when the run is cut short it stops before the agents, so it journals no departures
    // and the run resumes as it was.
    for c in children.iter_mut() {
        let Some(p) = c.process.as_mut() else { continue };
        if outcome.is_err() {
            terminate(&p.child);
        }
        if tokio::time::timeout(Duration::from_secs(10), p.child.wait()).await.is_err() {
            terminate(&p.child);
            let _ = tokio::time::timeout(Duration::from_secs(5), p.child.wait()).await;
            let _ = p.child.kill().await;
        }
    }
    let _ = session.close().await;
    let trace = run_dir.join("trace.jsonl");
    let reached = progress.step().min(options.steps);
    let ended = |status: &str, children: &[Supervised], restarts: &[RestartRecord]| {
        let mut value = meta(status, children, restarts);
        value["step_reached"] = json!(reached);
        value
    };
    match outcome {
        Ok(()) => {
            // How the model served the run goes to meta.json here, and to the console in the summary below.
            meta_file.settle(crate::served::report(&trace, ended("finished", &children, &restarts), false))?;
            if !trace.exists() {
                bail!("the GM finished but wrote no trace at {}", trace.display());
            }
            if options.show_progress {
                let end = crate::summary::RunEnd {
                    run: &run,
                    run_dir: &run_dir,
                    trace: &trace,
                    restarts: &restarts,
                    wall: started_at.elapsed(),
                };
                for line in crate::summary::lines(&end) {
                    crate::say!("{line}");
                }
            }
            Ok(trace)
        }
        Err(Ended::Interrupted) => {
            meta_file.settle(ended("interrupted", &children, &restarts))?;
            Err(Interrupted {
                run: run.clone(),
                step: progress.step(),
                total: options.steps,
                resume: resume_command(&run),
                logs: logs.clone(),
            }
            .into())
        }
        Err(Ended::Failed(e)) => {
            meta_file.settle(ended("failed", &children, &restarts))?;
            Err(e.context(format!("run {run} failed; logs in {}", logs.display())))
        }
    }
}

/// How the supervision loop of a run ended, short of the GM finishing it.
enum Ended {
    /// Ctrl-C or SIGTERM.
    Interrupted,
    /// A child that cannot go on, or the launcher's own trouble.
    Failed(anyhow::Error),
}

/// A run stopped by Ctrl-C or SIGTERM: not a failure, since its journals let it carry on from where it was.
#[derive(Debug)]
pub struct Interrupted {
    /// The run.
    pub run: RunId,
    /// The step under way when it stopped (0: before the first; past `total`: the closing turn).
    pub step: u32,
    /// The run's step count.
    pub total: u32,
    /// The command that resumes it.
    pub resume: String,
    /// Where the processes' logs are.
    pub logs: PathBuf,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "run {} interrupted {}; resume with: {}  (logs in {})",
            self.run,
            at_step(self.step, self.total),
            self.resume,
            self.logs.display()
        )
    }
}

impl std::error::Error for Interrupted {}

fn at_step(step: u32, total: u32) -> String {
    match step {
        0 => format!("before step 1 of {total}"),
        s if s > total => format!("in the closing turn after step {total} of {total}"),
        s => format!("at step {s} of {total}"),
    }
}

/// This command line again, with `--run-id` added when it was not given: the command that resumes the run.
fn resume_command(run: &RunId) -> String {
    let mut args: Vec<String> = std::env::args().collect();
    if !args.iter().any(|a| a == "--run-id" || a.starts_with("--run-id=")) {
        args.extend(["--run-id".to_owned(), run.to_string()]);
    }
    args.iter().map(|a| shell_word(a)).collect::<Vec<_>>().join(" ")
}

/// `word` as a shell reads it back: as is when it holds nothing special, else in single quotes.
fn shell_word(word: &str) -> String {
    let plain = !word.is_empty() && word.chars().all(|c| c.is_ascii_alphanumeric() || "-_./:=,+@%".contains(c));
    if plain {
        word.to_owned()
    } else {
        format!("'{}'", word.replace('\'', r"'\''"))
    }
}

/// The trace of a run whose `meta.json` says it finished (and whose trace is there), if so.
fn finished_already(run_dir: &Path) -> Option<PathBuf> {
    let meta = crate::locate::RunMeta::read(run_dir).ok()?;
    let trace = run_dir.join("trace.jsonl");
    (meta.finished() && trace.is_file()).then_some(trace)
}

/// The run's `meta.json`, replaced whole at each write (through a temporary file, so a reader never sees
/// half of it). However the launcher leaves the run, the file never goes on saying `running`: a run not
/// settled is recorded as `failed` after a panic, `interrupted` when it was dropped (cancelled).
struct MetaFile {
    path: PathBuf,
    last: Option<serde_json::Value>,
    settled: bool,
}

impl MetaFile {
    fn write(&mut self, value: serde_json::Value) -> anyhow::Result<()> {
        let tmp = self.path.with_extension("json.tmp");
        let bytes = serde_json::to_vec_pretty(&value).expect("a JSON value serialises");
        self.last = Some(value);
        std::fs::write(&tmp, bytes)
            .and_then(|()| std::fs::rename(&tmp, &self.path))
            .with_context(|| format!("writing {}", self.path.display()))
    }

    /// Writes how the run ended, for good.
    fn settle(&mut self, value: serde_json::Value) -> anyhow::Result<()> {
        self.settled = true;
        self.write(value)
    }
}

impl Drop for MetaFile {
    fn drop(&mut self) {
        if self.settled {
            return;
        }
        if let Some(mut value) = self.last.take() {
            // A panic is a failure; a run whose future was dropped (an experiment stopped by Ctrl-C) was
            // interrupted and resumes as any other.
            value["status"] = json!(if std::thread::panicking() { "failed" } else { "interrupted" });
            value["updated_unix"] = json!(now_secs());
            let _ = self.write(value);
        }
    }
}

/// Feeds one tapped sample to the progress display; an event claiming the end of the run starts asking the
/// live GM whether it is so (one question at a time), since anyone on the bus can publish such an event.
fn observe(
    progress: &mut Progress,
    sample: &zenoh::sample::Sample,
    confirming: &mut Option<tokio::task::JoinHandle<bool>>,
    session: &zenoh::Session,
    keys: &RunKeys,
) {
    if progress.observe(sample) && !progress.finished && confirming.is_none() {
        *confirming = Some(tokio::spawn(gm_confirms_end(session.clone(), keys.clone())));
    }
}

/// Whether the GM's live instance says the run is finished (only its `gm/status` reply counts).
async fn gm_confirms_end(session: zenoh::Session, keys: RunKeys) -> bool {
    let status = bus_schema::query_gm::<bus_schema::StatusReply>(&session, &keys, &keys.gm_status(), None).await;
    let finished = status.as_ref().is_some_and(|s| s.finished);
    if !finished {
        tracing::warn!(gm_answered = status.is_some(), "ignoring an end of run the live GM does not confirm");
    }
    finished
}

/// Why the run's own router could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum ListenError {
    /// The endpoint asked for with `--listen` is held by another process.
    #[error("--listen {endpoint}: the address is already in use (another run or router?); choose another port")]
    Taken {
        /// The endpoint.
        endpoint: String,
    },
    /// zenoh could not listen there.
    #[error("--listen {endpoint}: {source}")]
    Open {
        /// The endpoint.
        endpoint: String,
        /// zenoh's complaint.
        source: bus_schema::BusError,
    },
}

/// The socket address of a `tcp/HOST:PORT` endpoint.
fn tcp_address(endpoint: &str) -> Option<std::net::SocketAddr> {
    endpoint.strip_prefix("tcp/")?.parse().ok()
}

/// Whether another process listens at `endpoint` (only TCP endpoints can be told).
fn taken(endpoint: &str) -> bool {
    tcp_address(endpoint).is_some_and(
        |addr| matches!(std::net::TcpListener::bind(addr), Err(e) if e.kind() == std::io::ErrorKind::AddrInUse),
    )
}

/// Opens the run's router: at `listen` (an error naming `--listen` if that is taken), or at the default
/// endpoint, moving to a free port (and saying so) when another run holds the default one.
async fn open_router(
    listen: Option<&str>,
    tls_listen: Option<&str>,
    security: Option<&bus_schema::RouterSecurity>,
) -> anyhow::Result<(zenoh::Session, String)> {
    let open = |endpoint: String| async move {
        let mut all = vec![endpoint.clone()];
        all.extend(tls_listen.map(str::to_owned));
        bus_schema::open_router_secure(&all, &[], security)
            .await
            .map(|session| (session, endpoint.replace("0.0.0.0", "127.0.0.1")))
            .map_err(|source| ListenError::Open { endpoint, source })
    };
    if let Some(endpoint) = listen {
        if taken(endpoint) {
            return Err(ListenError::Taken { endpoint: endpoint.to_owned() }.into());
        }
        return Ok(open(endpoint.to_owned()).await?);
    }
    let default = crate::DEFAULT_ENDPOINT;
    if !taken(default) {
        return Ok(open(default.to_owned()).await?);
    }
    // Another process may take the free port between our probe and zenoh's bind: try a few.
    let mut last = None;
    for _ in 0..3 {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .context("finding a free port for the router")?
            .port();
        match open(format!("tcp/127.0.0.1:{port}")).await {
            Ok((session, endpoint)) => {
                crate::say!("{default} is taken (another run?); the router listens at {endpoint} instead (choose with --listen)");
                return Ok((session, endpoint));
            }
            Err(e) => last = Some(e),
        }
    }
    Err(last.expect("tried at least once").into())
}
