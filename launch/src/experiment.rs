//! `d2a experiment`: the paper's settings, N trials with different seeds, every trial's run under one
//! experiment directory, and the dissatisfaction curve (mean and standard deviation per step) across trials.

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
    fn initial(self) -> &'static str {
        match self {
            Self::Random8 => "random",
            Self::Fixed12 => "fixed:5",
        }
    }
}

/// Runs `trials` trials of `setting` one after another; returns the experiment directory.
pub async fn run_experiment(
    setting: Setting,
    trials: u32,
    first_seed: u64,
    base: RunOptions,
) -> anyhow::Result<PathBuf> {
    anyhow::ensure!(trials >= 1, "--trials must be at least 1");
    let scenario = scenario::load(&base.scenario)?;
    let id = format!("{}-{}-{}", setting.name(), scenario.name, &uuid::Uuid::new_v4().simple().to_string()[..8]);
    let dir = base.out.join(&id);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut traces = Vec::new();
    for k in 1..=trials {
        let mut options = base.clone();
        options.out = dir.clone();
        options.steps = setting.steps();
        options.seed = Some(first_seed + u64::from(k));
        options.run_id = Some(RunId::new(format!("trial-{k}")).expect("a valid id"));
        // The setting decides the initial values; drop any --initial the caller gave.
        let mut agent_args = Vec::new();
        let mut given = options.agent_args.iter();
        while let Some(a) = given.next() {
            if a == "--initial" {
                given.next();
            } else {
                agent_args.push(a.clone());
            }
        }
        agent_args.extend(["--initial".to_owned(), setting.initial().to_owned()]);
        options.agent_args = agent_args;
        options.show_progress = false;
        eprintln!("{id}: trial {k}/{trials} (seed {})", first_seed + u64::from(k));
        let trace = run_party(options, std::future::pending::<()>()).await.with_context(|| format!("trial {k}"))?;
        traces.push(trace);
    }
    let curve = dissatisfaction_curve(&traces)?;
    let summary = json!({"experiment": id, "setting": setting.name(), "trials": trials, "first_seed": first_seed,
                         "steps": setting.steps(), "traces": traces, "dissatisfaction": curve});
    let path = dir.join("experiment.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&summary)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(dir)
}

/// Per desire-driven agent and step: mean and standard deviation of dissatisfaction across the traces.
pub fn dissatisfaction_curve(traces: &[PathBuf]) -> anyhow::Result<Value> {
    let mut values: BTreeMap<(String, u64), Vec<f64>> = BTreeMap::new();
    for trace in traces {
        let text = std::fs::read_to_string(trace).with_context(|| format!("reading {}", trace.display()))?;
        for line in text.lines() {
            let r: Value =
                serde_json::from_str(line).with_context(|| format!("{}: a line is not JSON", trace.display()))?;
            if let (Some(agent), Some(step), Some(d)) =
                (r["agent"].as_str(), r["step"].as_u64(), r["dissatisfaction"].as_f64())
            {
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
