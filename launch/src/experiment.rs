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
use std::path::{Path, PathBuf};

/// The paper's two experimental settings (section 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Setting {
    /// Random initial desire values, 8 steps.
    #[value(name = "random-8")]
    #[serde(rename = "random-8")]
    Random8,
    /// Every initial value 5, 12 steps.
    #[value(name = "fixed-12")]
    #[serde(rename = "fixed-12")]
    Fixed12,
}

impl Setting {
    /// The setting's name, as in specs and directories.
    pub fn name(self) -> &'static str {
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
        crate::say!(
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
        let mut agent_args = without_setting_flags(&options.agent_args);
        agent_args.extend(setting.agent_args(init_seed));
        options.agent_args = agent_args;
        options.show_progress = false;
        crate::say!("{id}: trial {k}/{trials} (seed {}, initialisation seed {init_seed})", first_seed + u64::from(k));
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

/// A comparison as the paper makes them (section 6.3.2): agent kinds x settings x trials, from a spec file
/// such as `experiments/paper.toml`.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// The scenario, relative to the spec file.
    pub scenario: PathBuf,
    /// The participant whose kind varies (the desire-driven role).
    pub agent: String,
    /// The kinds it plays as, e.g. `["d2a", "react", "babyagi", "llmob"]`.
    pub kinds: Vec<scenario::AgentKind>,
    /// The settings, e.g. `["random-8", "fixed-12"]`.
    pub settings: Vec<Setting>,
    /// Trials per kind and setting.
    #[serde(default = "three")]
    pub trials: u32,
    /// Steps per trial (default: each setting's).
    pub steps: Option<u32>,
    /// Seed of the initialisation every kind and trial of a setting shares (random when not given).
    pub init_seed: Option<u64>,
    /// Trial k runs with this seed plus k.
    #[serde(default)]
    pub first_seed: u64,
}

fn three() -> u32 {
    3
}

/// Runs a spec's kinds x settings x trials under `OUT/<id>/<setting>/<kind>/trial-<k>/` (the id is `--run-id`
/// or the spec file's name), skipping trials already finished and resuming an interrupted one from its
/// journals, so running the same command again after an interruption carries on. Writes `experiment.json`
/// with every trace and, per setting, one dissatisfaction curve per kind.
pub async fn run_spec(
    path: &Path,
    trials: Option<u32>,
    steps: Option<u32>,
    id: Option<String>,
    base: RunOptions,
) -> anyhow::Result<PathBuf> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut spec: Spec =
        toml::from_str(&text).with_context(|| format!("{} is not a valid experiment spec", path.display()))?;
    if let Some(t) = trials {
        spec.trials = t;
    }
    if steps.is_some() {
        spec.steps = steps;
    }
    anyhow::ensure!(
        spec.trials >= 1 && !spec.kinds.is_empty() && !spec.settings.is_empty(),
        "{}: needs kinds, settings and at least one trial",
        path.display()
    );
    let scenario_path = path.parent().unwrap_or(Path::new(".")).join(&spec.scenario);
    let scenario = scenario::load(&scenario_path)?;
    anyhow::ensure!(
        scenario.participant(&spec.agent).is_some_and(|p| p.kind.is_desire_driven()),
        "{}: {:?} is no desire-driven participant of {}",
        path.display(),
        spec.agent,
        scenario_path.display()
    );
    let id =
        id.unwrap_or_else(|| path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or("experiment".into()));
    let id =
        RunId::new(id.clone()).map(|r| r.to_string()).with_context(|| format!("{id:?} is no valid experiment id"))?;
    let dir = base.out.join(&id);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let saved = saved_manifest(&dir);
    let init_seed = match spec.init_seed {
        Some(s) => s,
        None => saved
            .as_ref()
            .and_then(|m| m["init_seed"].as_u64())
            .unwrap_or_else(|| u64::from(uuid::Uuid::new_v4().as_fields().0)),
    };
    // What the finished trials were made with: a resume with other settings would mix them in one curve.
    let scenario_text = std::fs::read_to_string(&scenario_path)?;
    let manifest = json!({"scenario": scenario_path, "scenario_text": scenario_text, "agent": spec.agent,
                          "init_seed": init_seed, "steps": spec.steps, "first_seed": spec.first_seed});
    if let Some(saved) = saved.filter(|m| m != &manifest) {
        let differs: Vec<&str> = ["scenario", "scenario_text", "agent", "init_seed", "steps", "first_seed"]
            .into_iter()
            .filter(|k| saved[*k] != manifest[*k])
            .collect();
        anyhow::bail!(
            "{} holds trials made with another {}; use another --run-id (or --out) for this spec",
            dir.display(),
            differs.join(", ")
        );
    }
    let manifest_path = dir.join("manifest.json");
    std::fs::write(&manifest_path, serde_json::to_vec_pretty(&manifest)?)
        .with_context(|| format!("writing {}", manifest_path.display()))?;
    let mut settings = serde_json::Map::new();
    for setting in &spec.settings {
        let mut curves = serde_json::Map::new();
        let mut traces_by_kind = serde_json::Map::new();
        for kind in &spec.kinds {
            let out = dir.join(setting.name()).join(kind.as_str());
            let mut traces = Vec::new();
            for k in 1..=spec.trials {
                let run_id = format!("trial-{k}");
                let trace = out.join(&run_id).join("trace.jsonl");
                if finished(&out.join(&run_id)) {
                    crate::say!("{id}: {} {} trial {k}: already finished", setting.name(), kind.as_str());
                    traces.push(trace);
                    continue;
                }
                let mut options = base.clone();
                options.scenario = scenario_path.clone();
                options.out = out.clone();
                options.steps = spec.steps.unwrap_or(setting.steps());
                options.seed = Some(spec.first_seed + u64::from(k));
                options.run_id = Some(RunId::new(run_id).expect("a valid id"));
                options.kinds = vec![scenario::KindOverride { name: spec.agent.clone(), kind: *kind }];
                options.agent_args = without_setting_flags(&options.agent_args);
                options.agent_args.extend(setting.agent_args(init_seed));
                options.show_progress = false;
                crate::say!(
                    "{id}: {} {} trial {k}/{} (seed {})",
                    setting.name(),
                    kind.as_str(),
                    spec.trials,
                    spec.first_seed + u64::from(k)
                );
                let trace = run_party(options, std::future::pending::<()>())
                    .await
                    .with_context(|| format!("{} {} trial {k}", setting.name(), kind.as_str()))?;
                traces.push(trace);
            }
            let curve = dissatisfaction_curve(&traces)?;
            curves.insert(kind.as_str().to_owned(), curve.get(&spec.agent).cloned().unwrap_or(Value::Null));
            traces_by_kind.insert(kind.as_str().to_owned(), json!(traces));
        }
        settings.insert(setting.name().to_owned(), json!({"dissatisfaction": curves, "traces": traces_by_kind}));
    }
    let summary = json!({"experiment": id, "spec": path, "scenario": scenario_path, "agent": spec.agent,
                         "trials": spec.trials, "init_seed": init_seed, "first_seed": spec.first_seed, "settings": settings});
    let out = dir.join("experiment.json");
    std::fs::write(&out, serde_json::to_vec_pretty(&summary)?).with_context(|| format!("writing {}", out.display()))?;
    Ok(dir)
}

/// Whether a trial's run directory says it finished.
fn finished(run_dir: &Path) -> bool {
    std::fs::read(run_dir.join("meta.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<Value>(&b).ok())
        .is_some_and(|m| m["status"] == "finished")
}

/// What an interrupted experiment was started with, so that resuming keeps it (or refuses to mix).
fn saved_manifest(dir: &Path) -> Option<Value> {
    serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).ok()?).ok()
}

/// `args` without the options a setting decides (where traits and initial values come from).
fn without_setting_flags(args: &[String]) -> Vec<String> {
    let mut kept = Vec::new();
    let mut given = args.iter();
    while let Some(a) = given.next() {
        if SETTING_FLAGS.contains(&a.as_str()) {
            given.next();
        } else {
            kept.push(a.clone());
        }
    }
    kept
}
