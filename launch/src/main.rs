//! `d2a`: run a party of separate processes, tap a run, validate a scenario, open a router.

use anyhow::Context;
use bus_schema::RunId;
use clap::{Parser, Subcommand};
use launch::preflight::{ModelServer, ServerApi};
use launch::DEFAULT_ENDPOINT;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(version, about = "Desire-driven agents on a zenoh bus")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a scenario: a router, the GM and one process per participant.
    Run(RunArgs),
    /// Run one of the paper's experiments: N trials with different seeds under one directory.
    ///
    /// `--steps` overrides the setting's (and a spec's) step count, `--seed` is the first trial's seed minus one (trial k
    /// runs with seed + k; default 0), and `--run-id` names the experiment's directory.
    Experiment {
        /// A spec file of kinds x settings x trials (e.g. experiments/paper.toml), or one setting: random-8 (one
        /// random initialisation shared by the trials, 8 steps) or fixed-12 (all values 5, 12 steps), followed
        /// by the scenario file.
        what: String,
        /// Trials (one run each; default 3, or the spec's).
        #[arg(long)]
        trials: Option<u32>,
        /// Seed of the initialisation the trials share (random when not given; kept in experiment.json).
        #[arg(long)]
        init_seed: Option<u64>,
        #[command(flatten)]
        run: RunArgs,
    },
    /// The paper in one command: every experiment spec of --specs, the judge over each comparison that
    /// names a heatmap, and one report (OUT/RUN_ID/report.html) with every figure and table under the paper's
    /// number. First says what it will cost (runs, model calls, prompt tokens, time at the latency of a few
    /// probe calls); starts only with --yes. The same command again carries on after an interruption.
    Reproduce {
        /// The directory of experiment specs (every *.toml in it).
        #[arg(long, default_value = "experiments")]
        specs: PathBuf,
        /// Only these specs (names without .toml, comma-separated).
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
        /// Trials per kind and setting, overriding every spec's (the paper: the specs' 3).
        #[arg(long)]
        trials: Option<u32>,
        /// The judge's comparisons per pair of kinds.
        #[arg(short = 'k', long, default_value_t = 100)]
        k: usize,
        /// Probe calls that measure the agents' model latency for the estimate (0: none).
        #[arg(long, default_value_t = 3)]
        probes: u32,
        /// Start; without it only the plan and its cost are said.
        #[arg(long)]
        yes: bool,
        #[command(flatten)]
        run: RunArgs,
        #[command(flatten)]
        judge: JudgeModelOpts,
    },
    /// Print every message of a live run as JSON lines.
    Tap {
        /// Router endpoint (default: the run directory's, else tcp/127.0.0.1:7447).
        #[arg(long)]
        connect: Option<String>,
        /// Only this run.
        #[arg(long)]
        run: Option<RunId>,
        /// The run's directory (as `d2a run` printed it): its run id and router come from its meta.json.
        #[arg(long)]
        run_dir: Option<PathBuf>,
        /// Seconds to wait for the router and the run's GM before giving up.
        #[arg(long, default_value_t = 60)]
        wait_secs: u64,
        /// Key expression below the run (`event`, `state/*`, `act/Alice`), or a full one (`d2a/**`).
        keyexpr: Option<String>,
        /// Exit once the GM announces the end of the run.
        #[arg(long)]
        until_finished: bool,
        #[command(flatten)]
        secure: SecureOpts,
    },
    /// Enter a running party as a new NPC process, defined only by its own file; Ctrl-C leaves the party.
    Join {
        /// The NPC file: name, kind = "npc", goal, profile, backstory.
        npc: PathBuf,
        /// The run to join (as `d2a run` printed it).
        #[arg(long, required_unless_present = "run_dir")]
        run: Option<RunId>,
        /// The run's directory: its run id and router come from its meta.json.
        #[arg(long)]
        run_dir: Option<PathBuf>,
        /// Router endpoint of the run (default: the run directory's, else tcp/127.0.0.1:7447).
        #[arg(long)]
        connect: Option<String>,
        /// Seconds to wait for the router and the run's GM before giving up.
        #[arg(long, default_value_t = 60)]
        wait_secs: u64,
        /// Directory for the NPC's snapshot journal, so a restarted `d2a join` resumes.
        #[arg(long)]
        state_dir: Option<PathBuf>,
        #[command(flatten)]
        secure: SecureOpts,
        #[command(flatten)]
        llm: LlmOpts,
    },
    /// Play a participant of a running party yourself, from this terminal: each turn shows the time, what it
    /// perceives and how it feels, and asks for its action.
    Play {
        /// The participant to play (as named in the scenario).
        name: String,
        /// The run's directory (as `d2a run` printed it): run id, router, scenario, seed and the agents' options
        /// come from its meta.json.
        #[arg(long)]
        run_dir: Option<PathBuf>,
        /// The run to play in (as `d2a run` printed it), without --run-dir.
        #[arg(long)]
        run: Option<RunId>,
        /// Router endpoint of the run (default: the run directory's, else tcp/127.0.0.1:7447).
        #[arg(long)]
        connect: Option<String>,
        /// The run's scenario file, without --run-dir.
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// The run's seed (as `d2a run` printed it), without --run-dir.
        #[arg(long)]
        seed: Option<u64>,
        /// Seconds to answer a turn; past them the participant stays put and the party goes on (default: wait).
        #[arg(long)]
        timeout_secs: Option<u64>,
        /// Directory for the player's journal, so a restarted `d2a play` resumes.
        #[arg(long)]
        state_dir: Option<PathBuf>,
        #[command(flatten)]
        secure: SecureOpts,
        #[command(flatten)]
        llm: LlmOpts,
    },
    /// Draw a run's or an experiment's figures and tables into DIR/report.html (self-contained) and
    /// DIR/report.md: dissatisfaction curves, desire trajectories, activity sequences, action categories
    /// (assigned by the evaluator's model), model use, and the judge's heatmap once `d2a judge` ran.
    Report {
        /// A run directory or an experiment directory.
        dir: PathBuf,
        /// Skip the action categories (no model is asked).
        #[arg(long)]
        no_categories: bool,
        /// Draw each desire as its value; by default hunger, thirst and sleepiness are drawn as 10 minus the
        /// value, as the paper's case studies do, so that higher is better in every panel.
        #[arg(long)]
        raw_desires: bool,
        #[command(flatten)]
        model: evaluation::EvaluatorArgs,
    },
    /// The likelihood metric (paper 6.3.1): pairwise comparisons of the agent kinds' activity sequences by
    /// one judge model or several (after a style rewrite by the agents' own model, as the paper); writes
    /// judge.json into the first directory. Also exports a questionnaire for people and reads their answers.
    Judge(launch::evaluate::JudgeArgs),
    /// Serve a live page of a run on 127.0.0.1 (a finished run is shown from its trace).
    Watch {
        /// The run (as `d2a run` printed it).
        #[arg(long, required_unless_present = "run_dir")]
        run: Option<RunId>,
        /// The run's directory: its run id and router come from its meta.json.
        #[arg(long)]
        run_dir: Option<PathBuf>,
        /// Router endpoint of the run (default: the run directory's, else tcp/127.0.0.1:7447).
        #[arg(long)]
        connect: Option<String>,
        /// Port on 127.0.0.1 (0: any free one; the page's address is printed).
        #[arg(long, default_value_t = 8737)]
        port: u16,
        /// Seconds to wait for the router and the run's GM before giving up.
        #[arg(long, default_value_t = 60)]
        wait_secs: u64,
        /// A --secure run's page reads the bus with the run's read-only tap credential.
        #[command(flatten)]
        secure: SecureOpts,
    },
    /// Check a scenario file; errors name the offending key.
    Validate {
        /// The scenario file.
        file: PathBuf,
    },
    /// Run a zenoh router, for participants started by hand or on other hosts.
    Router {
        /// Where to listen.
        #[arg(long, default_value = DEFAULT_ENDPOINT)]
        listen: Vec<String>,
        /// Other routers to link to.
        #[arg(long)]
        connect: Vec<String>,
        /// Admit only the run's credentials and enforce its access-control list (needs --run-dir: the run's
        /// `secrets/`, as `d2a run --secure` issued them, copied to this host).
        #[arg(long, requires = "run_dir")]
        secure: bool,
        /// The run's directory (its meta.json and secrets/).
        #[arg(long)]
        run_dir: Option<PathBuf>,
        #[command(flatten)]
        tls: TlsOpts,
    },
    /// List the runs under an output directory: status, steps done of the run's count, scenario.
    Runs {
        /// Directory of run outputs.
        #[arg(long, default_value = "runs")]
        out: PathBuf,
    },
    /// Manage the credentials of a --secure run.
    Credentials {
        #[command(subcommand)]
        action: CredentialsCommand,
    },
}

#[derive(Debug, Subcommand)]
enum CredentialsCommand {
    /// Issue a credential to a newcomer before it runs `d2a join` (prints the file to hand it). A router
    /// reads the run's credentials when it opens: a router already running must be opened again to admit it.
    Add {
        /// The newcomer's name (as in its NPC file).
        name: bus_schema::ParticipantName,
        /// The run's directory.
        #[arg(long, required_unless_present = "run")]
        run_dir: Option<PathBuf>,
        /// The run id (its directory is OUT/ID).
        #[arg(long)]
        run: Option<RunId>,
        /// Directory of run outputs, with --run.
        #[arg(long, default_value = "runs")]
        out: PathBuf,
    },
}

/// How `d2a tap`, `d2a join` and `d2a play` authenticate to a --secure run.
#[derive(Debug, Clone, clap::Args)]
struct SecureOpts {
    /// The run is --secure (implied by a --run-dir whose meta.json says so): use its credential.
    #[arg(long)]
    secure: bool,
    /// The credential file to use (USER:PASSWORD, mode 0600), instead of the run directory's.
    #[arg(long)]
    credentials: Option<PathBuf>,
}

impl SecureOpts {
    fn args(self) -> launch::credentials::SecureArgs {
        launch::credentials::SecureArgs { secure: self.secure, credentials: self.credentials }
    }
}

/// TLS files of a router: a certificate authority, and this router's certificate and key signed by it.
#[derive(Debug, Clone, clap::Args)]
struct TlsOpts {
    /// The certificate authority routers of the party trust (their certificates must be signed by it).
    #[arg(long, requires_all = ["tls_cert", "tls_key"])]
    tls_ca: Option<PathBuf>,
    /// This router's certificate (PEM).
    #[arg(long, requires = "tls_ca")]
    tls_cert: Option<PathBuf>,
    /// This router's private key (PEM).
    #[arg(long, requires = "tls_ca")]
    tls_key: Option<PathBuf>,
}

impl TlsOpts {
    fn files(self) -> Option<bus_schema::RouterTls> {
        match (self.tls_ca, self.tls_cert, self.tls_key) {
            (Some(ca), Some(cert), Some(key)) => Some(bus_schema::RouterTls { ca, cert, key }),
            _ => None,
        }
    }
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// The scenario file, e.g. scenarios/outdoor-party.toml (for a spec, the spec names it).
    scenario: Option<PathBuf>,
    /// Steps to simulate (default 3; for experiments, the setting's).
    #[arg(long)]
    steps: Option<u32>,
    /// Run seed (random when not given; printed and kept in meta.json).
    #[arg(long, alias = "first-seed")]
    seed: Option<u64>,
    /// Run id (made up when not given). The id of an interrupted run resumes it from its journals.
    #[arg(long)]
    run_id: Option<RunId>,
    /// Directory of run outputs.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Where the run's router listens (default tcp/127.0.0.1:7447, or a free port when that is taken).
    #[arg(long, conflicts_with = "connect")]
    listen: Option<String>,
    /// Join this router instead of opening one.
    #[arg(long)]
    connect: Option<String>,
    /// Seconds to wait for the router at --connect before giving up.
    #[arg(long, default_value_t = 60)]
    wait_secs: u64,
    /// Seconds between the lines that say who is still thinking, when the output is not a terminal.
    #[arg(long, default_value_t = 30)]
    heartbeat_secs: u64,
    /// When a child process that exits is started again.
    #[arg(long, value_enum, default_value = "on-failure")]
    restart: launch::supervise::RestartPolicy,
    /// Restarts allowed per child process.
    #[arg(long, default_value_t = 5)]
    max_restarts: u32,
    /// Milliseconds before the first restart of a child (doubled each time, up to ten times this).
    #[arg(long, default_value_t = 500)]
    restart_backoff_ms: u64,
    /// Milliseconds a participant that went away may take to come back before it is marked absent for a step.
    #[arg(long, default_value_t = 30_000)]
    grace_ms: u64,
    #[command(flatten)]
    llm: LlmOpts,
    /// Ablation: planner width N (candidates per step), overriding the scenario.
    #[arg(long)]
    width: Option<u32>,
    /// Ablation: llm (the paper's state sentences), table (fixed sentences) or numbers (no description).
    #[arg(long, value_parser = ["llm", "table", "numbers"])]
    description: Option<String>,
    /// Initial desire values: scenario, random, or fixed:V.
    #[arg(long)]
    initial: Option<String>,
    /// Trait degrees: scenario, or random (each trait paired with a random degree).
    #[arg(long, value_parser = ["scenario", "random"])]
    traits: Option<String>,
    /// How the planner asks for candidates: free (the paper's, default) or slots (one per company; an aid
    /// for small models).
    #[arg(long, value_parser = ["free", "slots"])]
    proposal: Option<String>,
    /// Characters of memory a prompt carries: recent lines plus a model-written summary (default 3000).
    #[arg(long)]
    memory_chars: Option<usize>,
    /// Play a participant as another kind for this run: `Alice=react` (kinds: d2a, npc, react, react-memory,
    /// babyagi, llmob, human). Repeatable.
    #[arg(long = "agent")]
    kinds: Vec<scenario::KindOverride>,
    /// Ablation: add the hourly multi-step plan component.
    #[arg(long)]
    plan: bool,
    /// Authenticate every process with credentials made for this run (in RUN_DIR/secrets/) and let each do
    /// only what its role needs on the bus.
    #[arg(long)]
    secure: bool,
    /// A further endpoint where the run's router listens for routers on other hosts (tls/HOST:PORT; needs
    /// --tls-ca, --tls-cert, --tls-key).
    #[arg(long, requires = "tls_ca", conflicts_with = "connect")]
    tls_listen: Option<String>,
    #[command(flatten)]
    tls: TlsOpts,
}

/// The judge's model for `d2a reproduce` (as `d2a judge` takes it; the cache and replay are the run's).
#[derive(Debug, Clone, clap::Args)]
struct JudgeModelOpts {
    /// The judge's backend: embedded (no server), openai (any OpenAI-compatible server), ollama.
    #[arg(long = "judge-llm", value_enum, default_value = "embedded")]
    judge_llm: llm::BackendKind,
    /// The judge's server URL (openai: ending in /v1; ollama: the server root).
    #[arg(long)]
    judge_base_url: Option<String>,
    /// The judge's model name as its server knows it.
    #[arg(long)]
    judge_model: Option<String>,
    /// The judge's sampling temperature (default: 0.5 for servers, 0 for the embedded model).
    #[arg(long)]
    judge_temperature: Option<f32>,
    /// Environment variable holding the judge server's API key (if set).
    #[arg(long, default_value = "OPENAI_API_KEY")]
    judge_api_key_env: String,
    /// Seconds to wait for one of the judge's answers.
    #[arg(long, default_value_t = 300)]
    judge_timeout_secs: u64,
    /// The judge's calls in flight at once.
    #[arg(long, default_value_t = 4)]
    judge_concurrency: usize,
}

impl JudgeModelOpts {
    fn args(self, replay: bool) -> evaluation::EvaluatorArgs {
        evaluation::EvaluatorArgs {
            backend: self.judge_llm,
            base_url: self.judge_base_url,
            model: self.judge_model,
            temperature: self.judge_temperature,
            api_key_env: self.judge_api_key_env,
            timeout_secs: self.judge_timeout_secs,
            concurrency: self.judge_concurrency,
            cache_dir: None,
            replay,
            model_dir: std::env::var_os("D2A_MODEL_DIR").map(PathBuf::from),
        }
    }
}

/// The language-model options every process gets.
#[derive(Debug, Clone, clap::Args)]
struct LlmOpts {
    /// Model backend: embedded (no server; the default), openai (any OpenAI-compatible server), ollama.
    /// `d2a join` and `d2a play` with --run-dir take the run's (from its meta.json) unless told otherwise.
    #[arg(long, value_parser = ["embedded", "openai", "ollama"])]
    llm: Option<String>,
    /// Server URL (openai: ending in /v1; ollama: the server root).
    #[arg(long)]
    base_url: Option<String>,
    /// Model name as the server knows it.
    #[arg(long)]
    model: Option<String>,
    /// Sampling temperature (0 = greedy).
    #[arg(long)]
    temperature: Option<f32>,
    /// Seconds to wait for one model answer.
    #[arg(long)]
    llm_timeout_secs: Option<u64>,
    /// Retries a process may spend in all (on 429, 5xx, time-outs); once spent, a failing call fails at once.
    #[arg(long)]
    llm_retry_budget: Option<usize>,
    /// Model calls in flight at once from each process (default 16; the embedded model decodes at most 16
    /// together, and 1 serves its calls one after another).
    #[arg(long)]
    llm_concurrency: Option<usize>,
    /// Completion cache directory (default: OUT/cache for runs, runs/cache for join; shared by runs).
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// Answer only from the completion cache; a miss is an error.
    #[arg(long)]
    replay: bool,
}

impl LlmOpts {
    /// The agents' model as an evaluator's options: what `d2a reproduce` probes for its estimate.
    fn as_evaluator(&self) -> anyhow::Result<evaluation::EvaluatorArgs> {
        let name = self.llm.as_deref().unwrap_or("embedded");
        let backend = <llm::BackendKind as clap::ValueEnum>::from_str(name, false)
            .map_err(|e| anyhow::anyhow!("--llm {name}: {e}"))?;
        Ok(evaluation::EvaluatorArgs {
            backend,
            base_url: self.base_url.clone(),
            model: self.model.clone(),
            temperature: self.temperature,
            api_key_env: "OPENAI_API_KEY".to_owned(),
            timeout_secs: self.llm_timeout_secs.unwrap_or(300),
            concurrency: 1,
            cache_dir: None,
            replay: self.replay,
            model_dir: std::env::var_os("D2A_MODEL_DIR").map(PathBuf::from),
        })
    }

    /// The server every participant will call, to check before any starts (none for embedded or replay).
    fn server(&self) -> Option<ModelServer> {
        let (api, default) = match self.llm.as_deref().unwrap_or("embedded") {
            "openai" => (ServerApi::OpenAi, launch::preflight::DEFAULT_OPENAI_URL),
            "ollama" => (ServerApi::Ollama, launch::preflight::DEFAULT_OLLAMA_URL),
            _ => return None,
        };
        (!self.replay).then(|| ModelServer { api, base_url: self.base_url.clone().unwrap_or_else(|| default.into()) })
    }

    fn args(&self, default_cache: PathBuf) -> Vec<String> {
        self.model_options(Some(default_cache)).args()
    }

    /// The options given on the command line (a cache directory only when given, or `default_cache`).
    fn model_options(&self, default_cache: Option<PathBuf>) -> launch::join::ModelOptions {
        let mut given = launch::join::ModelOptions::default();
        // For a run, the embedded model unless told otherwise; for a newcomer, only what was given.
        let llm = self.llm.clone().or_else(|| default_cache.as_ref().map(|_| "embedded".to_owned()));
        let values = [
            ("--llm", llm),
            ("--base-url", self.base_url.clone()),
            ("--model", self.model.clone()),
            ("--temperature", self.temperature.map(|t| t.to_string())),
            ("--llm-timeout-secs", self.llm_timeout_secs.map(|t| t.to_string())),
            ("--llm-retry-budget", self.llm_retry_budget.map(|t| t.to_string())),
            ("--llm-concurrency", self.llm_concurrency.map(|t| t.to_string())),
            ("--cache-dir", self.cache_dir.clone().or(default_cache).map(|c| c.display().to_string())),
        ];
        for (flag, value) in values {
            if let Some(v) = value {
                given.set(flag, v);
            }
        }
        given.replay = self.replay;
        given
    }

    /// The options of `d2a join` / `d2a play`: the run's (from its meta.json, when the run directory is
    /// known), each overridden by the command line; with a sentence saying which model that is.
    fn for_newcomer(&self, meta: Option<&launch::locate::RunMeta>) -> (Vec<String>, String) {
        let given = self.model_options(None);
        let (options, from) = match meta.and_then(|m| m.llm_args.as_deref()) {
            Some(run_args) => {
                let mut options = launch::join::ModelOptions::parse(run_args);
                options.override_with(&given);
                (options, "the run's model options from its meta.json, overridden by the command line where given")
            }
            None => {
                let mut options = launch::join::ModelOptions::default();
                options.set("--llm", "embedded".to_owned());
                options.set("--cache-dir", "runs/cache".to_owned());
                options.override_with(&given);
                (options, "the command line's model options")
            }
        };
        let said = format!("{} ({from})", options.describe());
        (options.args(), said)
    }
}

impl RunArgs {
    fn agent_args(&self) -> Vec<String> {
        let mut args = Vec::new();
        if self.plan {
            args.push("--plan".to_owned());
        }
        for (flag, value) in [
            ("--width", self.width.map(|w| w.to_string())),
            ("--description", self.description.clone()),
            ("--initial", self.initial.clone()),
            ("--traits", self.traits.clone()),
            ("--proposal", self.proposal.clone()),
            ("--memory-chars", self.memory_chars.map(|c| c.to_string())),
        ] {
            if let Some(v) = value {
                args.push(flag.to_owned());
                args.push(v);
            }
        }
        args
    }

    fn options(self) -> launch::run::RunOptions {
        launch::run::RunOptions {
            llm_args: self.llm.args(self.out.join("cache")),
            model_server: self.llm.server(),
            agent_args: self.agent_args(),
            show_progress: true,
            heartbeat: std::time::Duration::from_secs(self.heartbeat_secs.max(1)),
            wait: std::time::Duration::from_secs(self.wait_secs),
            restart: launch::supervise::RestartOptions {
                policy: self.restart,
                max_restarts: self.max_restarts,
                backoff: std::time::Duration::from_millis(self.restart_backoff_ms),
            },
            grace_ms: self.grace_ms,
            kinds: self.kinds,
            scenario: self.scenario.unwrap_or_default(),
            steps: self.steps.unwrap_or(3),
            seed: self.seed,
            run_id: self.run_id,
            out: self.out,
            listen: self.listen,
            connect: self.connect,
            secure: self.secure,
            tls: self.tls.files(),
            tls_listen: self.tls_listen,
        }
    }
}

/// The target of `d2a tap` / `d2a join`, with the credential its process uses when the run is --secure.
fn secure_target(
    run_dir: Option<&std::path::Path>,
    run: Option<RunId>,
    connect: Option<String>,
    secure: SecureOpts,
    holder: &launch::credentials::Holder,
) -> anyhow::Result<launch::locate::Target> {
    let mut target = launch::locate::Target::resolve(run_dir, run, connect)?;
    target.security = launch::credentials::client_security(&secure.args(), run_dir, &target, holder)?;
    Ok(target)
}

/// What `d2a router` enforces: nothing, or (with --secure) the credentials and access control of the run.
fn router_security(
    secure: bool,
    run_dir: Option<PathBuf>,
    tls: TlsOpts,
) -> anyhow::Result<Option<bus_schema::RouterSecurity>> {
    let tls = tls.files();
    if !secure {
        anyhow::ensure!(tls.is_none(), "TLS between routers goes with --secure (it authenticates the routers)");
        return Ok(None);
    }
    let dir = run_dir.context("--secure needs --run-dir")?;
    let meta = launch::locate::RunMeta::read(&dir)?;
    let secrets = launch::credentials::RunSecrets::load(&dir, &meta.run)?;
    Ok(Some(secrets.router_security(tls)))
}

/// `d2a credentials add`: the newcomer's credential file in the run's secrets.
fn add_credential(
    name: &bus_schema::ParticipantName,
    run_dir: Option<PathBuf>,
    run: Option<RunId>,
    out: &std::path::Path,
) -> anyhow::Result<PathBuf> {
    let (dir, run) = match (run_dir, run) {
        (Some(dir), run) => {
            let meta = launch::locate::RunMeta::read(&dir)?;
            if let Some(r) = run.filter(|r| r != &meta.run) {
                anyhow::bail!("{} is run {}, not --run {r}", dir.display(), meta.run);
            }
            (dir, meta.run)
        }
        (None, Some(run)) => (out.join(run.as_str()), run),
        (None, None) => anyhow::bail!("name the run: --run-dir DIR or --run ID"),
    };
    let mut secrets = launch::credentials::RunSecrets::load(&dir, &run)?;
    Ok(secrets.add_newcomer(name)?)
}

/// Exit code of a run stopped by Ctrl-C or SIGTERM (128 + SIGINT, as shells report it): not a failure.
const EXIT_INTERRUPTED: i32 = 130;

/// An experiment or a reproduction stopped by Ctrl-C or SIGTERM: its finished trials are kept and an
/// interrupted one resumes from its journals, so it exits as an interrupted run does, not as a failure.
#[derive(Debug)]
struct CommandInterrupted;

impl std::fmt::Display for CommandInterrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted; run the same command again to carry on")
    }
}

impl std::error::Error for CommandInterrupted {}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> ExitCode {
    launch::console::init_tracing();
    let shutdown = bus_schema::process::shutdown_signal();
    let result = match Cli::parse().command {
        Command::Run(args) if args.scenario.is_none() => Err(anyhow::anyhow!("d2a run needs a scenario file")),
        Command::Run(args) => {
            launch::run::run_party(args.options(), shutdown).await.map(|trace| launch::out!("{}", trace.display()))
        }
        Command::Experiment { what, trials, init_seed, run } => {
            let id = run.run_id.as_ref().map(|r| r.to_string());
            let printed = |dir: std::path::PathBuf| launch::out!("{}", dir.join("experiment.json").display());
            if what.ends_with(".toml") {
                let spec = PathBuf::from(&what);
                let steps = run.steps;
                let options = run.options();
                tokio::select! {
                    r = launch::experiment::run_spec(&spec, trials, steps, id, options) => r.map(printed),
                    _ = shutdown => Err(anyhow::Error::new(CommandInterrupted)),
                }
            } else {
                match <launch::experiment::Setting as clap::ValueEnum>::from_str(&what, false) {
                    Err(_) => Err(anyhow::anyhow!(
                        "{what:?} is neither a spec file (.toml) nor a setting (random-8, fixed-12)"
                    )),
                    Ok(_) if run.scenario.is_none() => {
                        Err(anyhow::anyhow!("d2a experiment {what} needs a scenario file"))
                    }
                    Ok(setting) => {
                        let experiment = launch::experiment::ExperimentOptions {
                            setting,
                            trials: trials.unwrap_or(3),
                            first_seed: run.seed.unwrap_or(0),
                            init_seed,
                            steps: run.steps,
                            id,
                        };
                        let options = run.options();
                        tokio::select! {
                            r = launch::experiment::run_experiment(experiment, options) => r.map(printed),
                            _ = shutdown => Err(anyhow::Error::new(CommandInterrupted)),
                        }
                    }
                }
            }
        }
        Command::Reproduce { specs, only, trials, k, probes, yes, run, judge } => {
            let replay = run.llm.replay;
            match run.llm.as_evaluator() {
                Err(e) => Err(e),
                Ok(_) if run.scenario.is_some() => {
                    Err(anyhow::anyhow!("d2a reproduce takes no scenario: the specs in --specs name theirs"))
                }
                Ok(agents) => {
                    let options = launch::reproduce::ReproduceOptions {
                        specs,
                        only,
                        trials,
                        steps: run.steps,
                        id: run.run_id.as_ref().map_or_else(|| "reproduction".to_owned(), |r| r.to_string()),
                        k,
                        probes,
                        yes,
                        judge: judge.args(replay),
                        agents,
                    };
                    tokio::select! {
                        r = launch::reproduce::reproduce(options, run.options()) => {
                            r.map(|report| if let Some(path) = report { launch::out!("{}", path.display()) })
                        }
                        _ = shutdown => Err(anyhow::Error::new(CommandInterrupted)),
                    }
                }
            }
        }
        Command::Tap { connect, run, run_dir, wait_secs, keyexpr, until_finished, secure } => {
            match secure_target(run_dir.as_deref(), run, connect, secure, &launch::credentials::Holder::Tap) {
                Ok(target) => {
                    let wait = std::time::Duration::from_secs(wait_secs);
                    let options = launch::tap::TapOptions { target, keyexpr, until_finished, wait };
                    launch::tap::tap(options, shutdown).await
                }
                Err(e) => Err(e),
            }
        }
        Command::Join { npc, run, run_dir, connect, wait_secs, state_dir, llm, secure } => {
            let target = scenario::load_npc(&npc).map_err(anyhow::Error::from).and_then(|me| {
                let holder = launch::credentials::Holder::Participant(me.name);
                secure_target(run_dir.as_deref(), run, connect, secure, &holder)
            });
            match target {
                Ok(target) => {
                    let mut args = vec!["--join".to_owned(), npc.display().to_string()];
                    if let Some(dir) = state_dir {
                        args.extend(["--state-dir".to_owned(), dir.display().to_string()]);
                    }
                    let (model, said) = llm.for_newcomer(target.meta.as_ref());
                    launch::say!("join: model: {said}");
                    args.extend(model);
                    let wait = std::time::Duration::from_secs(wait_secs);
                    launch::join::join(target, wait, args, shutdown).await
                }
                Err(e) => Err(e),
            }
        }
        Command::Play { name, run_dir, run, connect, scenario, seed, timeout_secs, state_dir, llm, secure } => {
            let secure = secure.args();
            let options = launch::play::PlayOptions {
                name,
                run_dir,
                run,
                connect,
                scenario,
                seed,
                timeout_secs,
                state_dir,
                secure,
            };
            let meta = options.run_dir.as_deref().map(launch::locate::RunMeta::read).transpose();
            match launch::play::agent_args(&options).and_then(|args| Ok((args, meta?))) {
                Ok((mut args, meta)) => {
                    let (model, said) = llm.for_newcomer(meta.as_ref());
                    launch::say!("play: model: {said}");
                    args.extend(model);
                    launch::join::foreground(args, "the player's process", shutdown).await
                }
                Err(e) => Err(e),
            }
        }
        Command::Report { dir, no_categories, raw_desires, model } => {
            let options = evaluation::report::ReportOptions { raw_desires };
            launch::evaluate::report(&dir, no_categories, &options, &model).await
        }
        Command::Judge(args) => launch::evaluate::judge(args).await,
        Command::Watch { run, run_dir, connect, port, wait_secs, secure } => {
            match secure_target(run_dir.as_deref(), run, connect, secure, &launch::credentials::Holder::Tap) {
                Ok(target) => {
                    let wait = std::time::Duration::from_secs(wait_secs);
                    launch::evaluate::watch(run_dir, target, port, wait, shutdown).await
                }
                Err(e) => Err(e),
            }
        }
        Command::Validate { file } => {
            launch::validate(&file).map(|summary| launch::out!("{summary}")).map_err(Into::into)
        }
        Command::Runs { out } => match launch::summary::list_runs(&out) {
            Ok(runs) if runs.is_empty() => {
                launch::say!("no runs under {} (a run directory holds a meta.json)", out.display());
                Ok(())
            }
            Ok(runs) => {
                for line in launch::summary::table(&runs) {
                    launch::out!("{line}");
                }
                Ok(())
            }
            Err(e) => Err(anyhow::Error::new(e).context(format!("reading {}", out.display()))),
        },
        Command::Router { listen, connect, secure, run_dir, tls } => match router_security(secure, run_dir, tls) {
            Ok(security) => launch::router(listen, connect, security, shutdown).await,
            Err(e) => Err(e),
        },
        Command::Credentials { action: CredentialsCommand::Add { name, run_dir, run, out } } => {
            add_credential(&name, run_dir, run, &out).map(|path| launch::out!("{}", path.display()))
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e)
            if e.downcast_ref::<launch::run::Interrupted>().is_some()
                || e.downcast_ref::<CommandInterrupted>().is_some() =>
        {
            launch::say!("d2a: {}", launch::console::render_error(&e));
            std::process::exit(EXIT_INTERRUPTED);
        }
        Err(e) => {
            launch::say!("d2a: {}", launch::console::render_error(&e));
            // At once: a zenoh session still trying to reach a router that is not there holds a runtime
            // thread, and shutting the runtime down would wait for it.
            std::process::exit(1);
        }
    }
}
