//! `d2a experiment`: the paper's settings (section 6.3.2), N trials with different seeds, every trial's run
//! under one experiment directory, and the dissatisfaction curve (mean and standard deviation per step, from
//! delta^0, the initial state) across trials.
//!
//! Random-8-Steps draws one random initialisation per experiment (each trait paired with a random degree, and
//! random initial values) from the initialisation seed, and every trial shares it; Fixed-12-Steps starts every
//! value at 5. Each trial has its own run seed, so trials differ in their decay draws and sampling.

use crate::run::{run_party, RunOptions};
use anyhow::Context;
use bus_schema::RunId;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// The paper's two experimental settings (section 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Setting {
    /// Random initial desire values, 8 steps.
    #[value(name = "random-8")]
    Random8,
    /// Every initial value 5, 12 steps.
    #[value(name = "fixed-12")]
    Fixed12,
}

impl Setting {
    fn name(self) -> &'static str {
        match self {
            Self::Random8 => "random-8",
            Self::Fixed12 => "fixed-12",
        }
    }
    fn steps(self) -> u32 {
        match self {
            Self::Random8 => 8,
            Self::Fixed12 => 12,
        }
    }
    /// The agent options of the setting: where initial values and traits come from.
    fn agent_args(self, init_seed: u64) -> Vec<String> {
        let mut args: Vec<String> = match self {
            Self::Random8 => ["--initial", "random", "--traits", "random"],
            Self::Fixed12 => ["--initial", "fixed:5", "--traits", "scenario"],
        }
        .map(String::from)
        .to_vec();
        args.extend(["--init-seed".to_owned(), init_seed.to_string()]);
        args
    }
}

/// What an experiment was asked for beyond the runs' own options.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    /// The setting.
    pub setting: Setting,
    /// Trials (one run each).
    pub trials: u32,
    /// Seed of trial k is this plus k.
    pub first_seed: u64,
    /// Seed of the shared initialisation (random when not given; kept in experiment.json).
    pub init_seed: Option<u64>,
    /// Steps per trial (default: the setting's).
    pub steps: Option<u32>,
    /// The experiment's directory name under `--out` (made up when not given).
    pub id: Option<String>,
}

/// Options that set where traits and initial values come from: the setting decides them.
const SETTING_FLAGS: [&str; 3] = ["--initial", "--traits", "--init-seed"];

/// Runs the trials one after another; returns the experiment directory.
pub async fn run_experiment(experiment: ExperimentOptions, base: RunOptions) -> anyhow::Result<PathBuf> {
    let ExperimentOptions { setting, trials, first_seed, init_seed, steps, id } = experiment;
    anyhow::ensure!(trials >= 1, "--trials must be at least 1");
    let scenario = scenario::load(&base.scenario)?;
    if base.llm_args.windows(2).any(|w| w[0] == "--llm" && w[1] == "embedded") {
        eprintln!(
            "note: the embedded 135M model proves the pipeline, not behaviour: these numbers are not a \
             reproduction of the paper's (use --llm openai|ollama with a capable model for that)"
        );
    }
    let init_seed = init_seed.unwrap_or_else(|| u64::from(uuid::Uuid::new_v4().as_fields().0));
    let steps = steps.unwrap_or(setting.steps());
    let id = id.unwrap_or_else(|| {
        format!("{}-{}-{}", setting.name(), scenario.name, &uuid::Uuid::new_v4().simple().to_string()[..8])
    });
    let id =
        RunId::new(id.clone()).map(|r| r.to_string()).with_context(|| format!("{id:?} is no valid experiment id"))?;
    let dir = base.out.join(&id);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut traces = Vec::new();
    for k in 1..=trials {
        let mut options = base.clone();
        options.out = dir.clone();
        options.steps = steps;
        options.seed = Some(first_seed + u64::from(k));
        options.run_id = Some(RunId::new(format!("trial-{k}")).expect("a valid id"));
        let mut agent_args = Vec::new();
        let mut given = options.agent_args.iter();
        while let Some(a) = given.next() {
            if SETTING_FLAGS.contains(&a.as_str()) {
                given.next();
            } else {
                agent_args.push(a.clone());
            }
        }
        agent_args.extend(setting.agent_args(init_seed));
        options.agent_args = agent_args;
        options.show_progress = false;
        eprintln!("{id}: trial {k}/{trials} (seed {}, initialisation seed {init_seed})", first_seed + u64::from(k));
        let trace = run_party(options, std::future::pending::<()>()).await.with_context(|| format!("trial {k}"))?;
        traces.push(trace);
    }
    let curve = dissatisfaction_curve(&traces)?;
    let summary = json!({"experiment": id, "setting": setting.name(), "trials": trials, "first_seed": first_seed,
                         "init_seed": init_seed, "steps": steps, "traces": traces, "dissatisfaction": curve});
    let path = dir.join("experiment.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&summary)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(dir)
}

/// Per desire-driven agent and step: mean and standard deviation of dissatisfaction across the traces,
/// starting at step 0 with delta^0, the dissatisfaction of the initial values.
pub fn dissatisfaction_curve(traces: &[PathBuf]) -> anyhow::Result<Value> {
    let mut values: BTreeMap<(String, u64), Vec<f64>> = BTreeMap::new();
    for trace in traces {
        let text = std::fs::read_to_string(trace).with_context(|| format!("reading {}", trace.display()))?;
        for line in text.lines() {
            let r: Value =
                serde_json::from_str(line).with_context(|| format!("{}: a line is not JSON", trace.display()))?;
            let (Some(agent), Some(step)) = (r["agent"].as_str(), r["step"].as_u64()) else { continue };
            if let Some(d0) = r["initial_dissatisfaction"].as_f64().filter(|_| step == 1) {
                values.entry((agent.to_owned(), 0)).or_default().push(d0);
            }
            if let Some(d) = r["dissatisfaction"].as_f64() {
                values.entry((agent.to_owned(), step)).or_default().push(d);
            }
        }
    }
    let mut out: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for ((agent, step), vs) in values {
        let n = vs.len() as f64;
        let mean = vs.iter().sum::<f64>() / n;
        let std = (vs.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        out.entry(agent).or_default().push(json!({"step": step, "mean": mean, "std": std, "trials": vs.len()}));
    }
    Ok(json!(out))
}
