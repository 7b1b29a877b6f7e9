//! `d2a-gm`: the Game Master as its own process on the bus.

use anyhow::Context;
use bus_schema::RunId;
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

/// Longest run accepted (a week of 1-minute steps); keeps the clock arithmetic far from overflow.
const MAX_STEPS: u32 = 7 * 24 * 60;

/// Runs the Game Master of one party.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// Router endpoint(s) to connect to.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    connect: Vec<String>,
    /// This process's credential file (USER:PASSWORD, mode 0600) for a `--secure` run's router.
    #[arg(long)]
    credentials: Option<PathBuf>,
    /// Run id; the trace goes to OUT/RUN/trace.jsonl.
    #[arg(long)]
    run: RunId,
    /// Scenario file.
    #[arg(long)]
    scenario: PathBuf,
    /// Steps to simulate.
    #[arg(long, default_value_t = 3)]
    steps: u32,
    /// Run seed (passed to the model for reproducible sampling).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Directory of run outputs.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Milliseconds between re-sends of a turn whose action is not in yet.
    #[arg(long, default_value_t = 2000)]
    resend_ms: u64,
    /// Milliseconds a participant that went away may take to come back before it is marked absent for the step.
    #[arg(long, default_value_t = 30_000)]
    grace_ms: u64,
    /// Participants played as another kind for this run (`Alice=babyagi`), as the agents were told; the trace
    /// names the kind each played as.
    #[arg(long = "agent")]
    kinds: Vec<scenario::KindOverride>,
    #[command(flatten)]
    llm: llm::LlmArgs,
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> ExitCode {
    bus_schema::process::init_tracing();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if e.use_stderr() => {
            let _ = e.print(); // bad arguments: a restart with the same ones cannot help
            return ExitCode::from(bus_schema::process::EXIT_CONFIG);
        }
        Err(e) => e.exit(), // --help, --version
    };
    bus_schema::process::exit_code_classified("d2a-gm", run(cli).await, is_config_error)
}

/// Errors no restart can fix: the scenario does not load or the model cannot be set up.
fn is_config_error(e: &anyhow::Error) -> bool {
    e.is::<scenario::ScenarioError>() || e.is::<llm::LlmError>()
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    anyhow::ensure!((1..=MAX_STEPS).contains(&cli.steps), "--steps must be between 1 and {MAX_STEPS}");
    let (scenario, scenario_toml) = scenario::load_with_text(&cli.scenario)?;
    let mut scenario = scenario.furnished(cli.seed);
    scenario.override_kinds(&cli.kinds)?;
    let llm = cli.llm.build(cli.seed).context("setting up the language model")?;
    let config = gamemaster::GmConfig {
        run_dir: cli.out.join(cli.run.as_str()),
        run: cli.run,
        scenario: Arc::new(scenario),
        scenario_toml,
        seed: cli.seed,
        steps: cli.steps,
        connect: cli.connect,
        security: bus_schema::ClientSecurity { credentials: cli.credentials },
        resend_every: Duration::from_millis(cli.resend_ms.max(50)),
        grace: Duration::from_millis(cli.grace_ms),
    };
    let summary = gamemaster::run(config, llm, bus_schema::process::shutdown_signal()).await?;
    println!("{}", summary.trace.display());
    Ok(())
}
