//! `d2a-agent`: one participant (D2A agent or NPC) as its own process on the bus.

use anyhow::Context;
use bus_schema::{ParticipantName, RunId};
use clap::Parser;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

/// Runs one participant of a scenario.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// Router endpoint(s) to connect to.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    connect: Vec<String>,
    /// This process's credential file (USER:PASSWORD, mode 0600) for a `--secure` run's router.
    #[arg(long)]
    credentials: Option<PathBuf>,
    /// Run id (as printed by `d2a run`).
    #[arg(long)]
    run: RunId,
    /// Scenario file shared with the GM (not needed with --join: the GM sends it).
    #[arg(long, required_unless_present = "join")]
    scenario: Option<PathBuf>,
    /// Which participant of the scenario to play.
    #[arg(long, required_unless_present = "join", conflicts_with = "join")]
    name: Option<ParticipantName>,
    /// Enter the running party as the NPC defined in this file (name, goal, profile, backstory).
    #[arg(long)]
    join: Option<PathBuf>,
    /// Run seed: every random draw derives from it.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Ablation: planner width N (overrides the scenario's d2a.width).
    #[arg(long)]
    width: Option<u32>,
    /// Ablation: how desire values are put into words (overrides d2a.description).
    #[arg(long, value_enum)]
    description: Option<Description>,
    /// Directory of participant snapshots; with it a restarted process resumes where it was.
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Ablation: add the hourly multi-step plan component.
    #[arg(long)]
    plan: bool,
    /// Initial desire values: as the scenario says, drawn from the seed, or all fixed (e.g. `fixed:5`).
    #[arg(long, default_value = "scenario")]
    initial: agents::InitialValues,
    /// Trait degrees: as the scenario says, or each drawn at random (the paper's random initialisation).
    #[arg(long, value_enum, default_value = "scenario")]
    traits: Traits,
    /// Seed of the traits and initial values drawn (default: the run seed); experiments share one across
    /// their trials.
    #[arg(long)]
    init_seed: Option<u64>,
    /// How candidates are proposed: free (the paper's) or slots (one per company; an aid for small models).
    #[arg(long, value_enum)]
    proposal: Option<Proposal>,
    /// Characters of memory a prompt carries (recent lines plus a summary); overrides d2a.memory_chars.
    #[arg(long)]
    memory_chars: Option<usize>,
    /// Play a participant as another kind for this run (`Alice=babyagi`; kinds: d2a, npc, react, babyagi,
    /// llmob, human). Repeatable.
    #[arg(long = "agent")]
    kinds: Vec<scenario::KindOverride>,
    /// A human player's time to answer a turn, in seconds; past it the participant stays put (default: wait).
    #[arg(long)]
    human_timeout_secs: Option<u64>,
    /// Seconds to wait without a live GM on the bus (none yet, or gone: the GM ended without a word, or
    /// the router vanished) before leaving with an error; 0 waits for ever.
    #[arg(long, default_value_t = 600)]
    gm_wait_secs: u64,
    #[command(flatten)]
    llm: llm::LlmArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Traits {
    Scenario,
    Random,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Proposal {
    Free,
    Slots,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Description {
    Llm,
    Table,
    Numbers,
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
    bus_schema::process::exit_code_classified("d2a-agent", run(cli).await, is_config_error)
}

/// Errors no restart can fix: the scenario does not load or the model cannot be set up.
fn is_config_error(e: &anyhow::Error) -> bool {
    e.is::<scenario::ScenarioError>() || e.is::<llm::LlmError>()
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    let (scenario, me, seed) = match &cli.join {
        Some(file) => admitted(&cli, file).await?,
        None => from_scenario(&cli)?,
    };
    let llm = cli.llm.build(seed).context("setting up the language model")?;
    let name = me.name.clone();
    let security = security(&cli);
    let gm_wait = gm_wait(&cli);
    let config = agents::AgentConfig {
        run: cli.run,
        scenario: Arc::new(scenario),
        me,
        seed,
        init_seed: cli.init_seed.unwrap_or(seed),
        human: agents::minds::human::HumanOptions {
            timeout: cli.human_timeout_secs.map(std::time::Duration::from_secs),
        },
        security,
        connect: cli.connect,
        state_dir: cli.state_dir,
        gm_wait,
    };
    agents::run(config, llm, bus_schema::process::shutdown_signal())
        .await
        .with_context(|| format!("participant {name}"))
}

/// How long to wait without a live GM (None: for ever).
fn gm_wait(cli: &Cli) -> Option<std::time::Duration> {
    (cli.gm_wait_secs > 0).then(|| std::time::Duration::from_secs(cli.gm_wait_secs))
}

/// How this process authenticates to a `--secure` router.
fn security(cli: &Cli) -> bus_schema::ClientSecurity {
    bus_schema::ClientSecurity { credentials: cli.credentials.clone() }
}

/// A newcomer: its own NPC file, and the scenario and seed the GM sends when it admits it.
async fn admitted(cli: &Cli, file: &Path) -> anyhow::Result<(scenario::Scenario, scenario::Participant, u64)> {
    let npc = scenario::load_npc(file)?;
    let security = security(cli);
    let admission = tokio::select! {
        a = agents::join::enter(&cli.connect, &security, &cli.run, &npc, gm_wait(cli)) => a.with_context(|| format!("joining run {}", cli.run))?,
        _ = bus_schema::process::shutdown_signal() => anyhow::bail!("interrupted while waiting to join"),
    };
    Ok((admission.scenario, npc, admission.seed))
}

/// A participant of the scenario file, with the ablation flags applied.
fn from_scenario(cli: &Cli) -> anyhow::Result<(scenario::Scenario, scenario::Participant, u64)> {
    let (Some(scenario_file), Some(name)) = (&cli.scenario, &cli.name) else {
        anyhow::bail!("--scenario and --name are required without --join");
    };
    let mut scenario = scenario::load(scenario_file)?.furnished(cli.seed);
    scenario.override_kinds(&cli.kinds)?;
    if let Some(width) = cli.width {
        anyhow::ensure!((1..=10).contains(&width), "--width must be between 1 and 10");
        scenario.d2a.width = width;
    }
    if let Some(d) = cli.description {
        scenario.d2a.description = match d {
            Description::Llm => scenario::DescriptionMode::Llm,
            Description::Table => scenario::DescriptionMode::Table,
            Description::Numbers => scenario::DescriptionMode::Numbers,
        };
    }
    scenario.d2a.hourly_plan |= cli.plan;
    if let Some(p) = cli.proposal {
        scenario.d2a.proposal = Some(match p {
            Proposal::Free => scenario::ProposalMode::Free,
            Proposal::Slots => scenario::ProposalMode::Slots,
        });
    }
    if scenario.d2a.proposal.is_none() {
        // The measured aid for the small embedded model; the paper's free proposal everywhere else.
        let embedded = cli.llm.backend == llm::BackendKind::Embedded;
        scenario.d2a.proposal =
            Some(if embedded { scenario::ProposalMode::Slots } else { scenario::ProposalMode::Free });
    }
    if let Some(chars) = cli.memory_chars {
        anyhow::ensure!((400..=200_000).contains(&chars), "--memory-chars must be between 400 and 200000");
        scenario.d2a.memory_chars = chars;
    }
    let dimensions: Vec<String> = scenario.dimensions.iter().map(|d| d.name.clone()).collect();
    let mut me = scenario
        .participant(name.as_str())
        .cloned()
        .with_context(|| format!("{} has no participant named {name}", scenario_file.display()))?;
    if cli.traits == Traits::Random {
        me.traits.clear();
    }
    Ok((scenario, cli.initial.apply(me, &dimensions), cli.seed))
}
