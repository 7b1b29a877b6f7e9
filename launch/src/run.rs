//! `d2a run`: the party as separate processes: a router (or an existing one), the GM, one agent process
//! per participant; a live progress display; per-process logs and run metadata; the trace's path at the end.

use crate::children::{spawn, tail, terminate, Participant};
use crate::progress::Progress;
use anyhow::{bail, Context};
use bus_schema::{RunId, RunKeys};
use serde_json::json;
use std::future::Future;
use std::path::PathBuf;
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
    /// Where our router listens (when not joining one).
    pub listen: String,
    /// An existing router to join instead of opening one.
    pub connect: Option<String>,
    /// Model options passed through to the GM and every agent (`--llm ...`, `--model ...`).
    pub llm_args: Vec<String>,
    /// Options passed to every agent only (ablations: `--width`, `--description`, `--initial`).
    pub agent_args: Vec<String>,
    /// Draw the progress display (off for experiments' inner runs).
    pub show_progress: bool,
}

fn now_secs() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0)
}

/// Runs the party to the end and returns the trace's path.
pub async fn run_party(options: RunOptions, shutdown: impl Future<Output = ()>) -> anyhow::Result<PathBuf> {
    let scenario = scenario::load(&options.scenario)?;
    anyhow::ensure!((1..=10_080).contains(&options.steps), "--steps must be between 1 and 10080");
    let seed = options.seed.unwrap_or_else(|| u64::from(uuid::Uuid::new_v4().as_fields().0));
    let run = match &options.run_id {
        Some(id) => id.clone(),
        None => RunId::new(format!("{}-{}", scenario.name, &uuid::Uuid::new_v4().simple().to_string()[..8]))
            .context("the scenario name makes no valid run id; pass --run-id")?,
    };
    let run_dir = options.out.join(run.as_str());
    let logs = run_dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let scenario_path =
        options.scenario.canonicalize().with_context(|| format!("resolving {}", options.scenario.display()))?;

    let (session, endpoint) = match &options.connect {
        Some(e) => (bus_schema::open_client(std::slice::from_ref(e)).await?, e.clone()),
        None => {
            let session = bus_schema::open_router(std::slice::from_ref(&options.listen), &[])
                .await
                .with_context(|| format!("opening the router at {}", options.listen))?;
            (session, options.listen.replace("0.0.0.0", "127.0.0.1"))
        }
    };
    eprintln!(
        "run {run}: router {} {endpoint}; seed {seed}; {} steps",
        if options.connect.is_some() { "joined at" } else { "listening at" },
        options.steps
    );
    eprintln!("tap it live: d2a tap --connect {endpoint} --run {run}");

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
        args.extend(extra);
        args.extend(options.llm_args.iter().cloned());
        args
    };
    let mut gm = spawn(
        "gm",
        "d2a-gm",
        &common(vec!["--steps".into(), options.steps.to_string(), "--out".into(), options.out.display().to_string()]),
        &logs.join("gm.log"),
    )?;
    let mut agents: Vec<Participant> = Vec::new();
    for p in &scenario.participants {
        let label = p.name.to_string();
        let mut extra =
            vec!["--name".into(), label.clone(), "--state-dir".into(), run_dir.join("agents").display().to_string()];
        extra.extend(options.agent_args.iter().cloned());
        agents.push(spawn(&label, "d2a-agent", &common(extra), &logs.join(format!("{label}.log")))?);
    }
    let mut pids = serde_json::Map::new();
    pids.insert("d2a".into(), json!(std::process::id()));
    pids.insert("gm".into(), json!(gm.child.id()));
    for a in &agents {
        pids.insert(a.label.clone(), json!(a.child.id()));
    }
    let started = now_secs();
    let meta = |status: &str| {
        json!({
            "run": run.as_str(), "scenario": scenario.name, "scenario_file": scenario_path, "steps": options.steps,
            "seed": seed, "endpoint": endpoint, "llm_args": options.llm_args, "agent_args": options.agent_args, "processes": pids,
            "started_unix": started, "status": status, "updated_unix": now_secs(),
        })
    };
    let meta_path = run_dir.join("meta.json");
    let write_meta = |value: serde_json::Value| {
        std::fs::write(&meta_path, serde_json::to_vec_pretty(&value).expect("json"))
            .with_context(|| format!("writing {}", meta_path.display()))
    };
    write_meta(meta("running"))?;

    let mut progress = Progress::new(options.steps, options.show_progress);
    tokio::pin!(shutdown);
    let outcome: anyhow::Result<()> = loop {
        tokio::select! {
            _ = &mut shutdown => break Err(anyhow::anyhow!("interrupted")),
            sample = tap.recv_async() => {
                if let Ok(sample) = sample { progress.observe(&sample); }
            }
            status = gm.child.wait() => {
                let status = status.context("waiting for the GM")?;
                if status.success() { break Ok(()); }
                break Err(anyhow::anyhow!("the GM exited with {status}; its log ({}) ends with:\n{}", gm.log.display(), tail(&gm.log, 15)));
            }
            (i, status) = wait_any(&mut agents) => {
                let a = &agents[i];
                match status {
                    Ok(s) if s.success() && progress.finished => { agents.remove(i); }
                    Ok(s) => break Err(anyhow::anyhow!("participant {} exited with {s} before the run finished; its log ({}) ends with:\n{}", a.label, a.log.display(), tail(&a.log, 15))),
                    Err(e) => break Err(anyhow::anyhow!("waiting for {}: {e}", a.label)),
                }
            }
        }
    };
    progress.finish();

    // Let the others leave on their own (they exit when the GM announces the end), then make sure.
    for a in &mut agents {
        if outcome.is_err() {
            terminate(&a.child);
        }
        if tokio::time::timeout(Duration::from_secs(10), a.child.wait()).await.is_err() {
            terminate(&a.child);
            let _ = tokio::time::timeout(Duration::from_secs(5), a.child.wait()).await;
            let _ = a.child.kill().await;
        }
    }
    if outcome.is_err() {
        terminate(&gm.child);
        let _ = tokio::time::timeout(Duration::from_secs(5), gm.child.wait()).await;
        let _ = gm.child.kill().await;
    }
    let _ = session.close().await;
    let trace = run_dir.join("trace.jsonl");
    match outcome {
        Ok(()) => {
            write_meta(meta("finished"))?;
            if !trace.exists() {
                bail!("the GM finished but wrote no trace at {}", trace.display());
            }
            Ok(trace)
        }
        Err(e) => {
            write_meta(meta("failed"))?;
            Err(e.context(format!("run {run} failed; logs in {}", logs.display())))
        }
    }
}

/// Waits for whichever agent exits first (never resolves when there are none).
async fn wait_any(agents: &mut [Participant]) -> (usize, std::io::Result<std::process::ExitStatus>) {
    if agents.is_empty() {
        return std::future::pending().await;
    }
    let waits = agents.iter_mut().map(|a| Box::pin(a.child.wait()));
    let (status, index, _) = futures::future::select_all(waits).await;
    (index, status)
}
