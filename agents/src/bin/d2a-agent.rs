//! `d2a-agent`: one participant (D2A agent or NPC) as its own process on the bus.

use anyhow::Context;
use bus_schema::{ParticipantName, RunId};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

/// Runs one participant of a scenario.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// Router endpoint(s) to connect to.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    connect: Vec<String>,
    /// Run id (as printed by `d2a run`).
    #[arg(long)]
    run: RunId,
    /// Scenario file shared with the GM.
    #[arg(long)]
    scenario: PathBuf,
    /// Which participant of the scenario to play.
    #[arg(long)]
    name: ParticipantName,
    /// Run seed: every random draw derives from it.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    llm: llm::LlmArgs,
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> ExitCode {
    bus_schema::process::init_tracing();
    match run(Cli::parse()).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            eprintln!("d2a-agent: {e:#}");
            ExitCode::FAILURE
        }
    }
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    let scenario = scenario::load(&cli.scenario)?;
    let me = scenario
        .participant(cli.name.as_str())
        .cloned()
        .with_context(|| format!("{} has no participant named {}", cli.scenario.display(), cli.name))?;
    let llm = cli.llm.build(cli.seed).context("setting up the language model")?;
    let config =
        agents::AgentConfig { run: cli.run, scenario: Arc::new(scenario), me, seed: cli.seed, connect: cli.connect };
    agents::run(config, llm, bus_schema::process::shutdown_signal())
        .await
        .with_context(|| format!("participant {}", cli.name))
}
