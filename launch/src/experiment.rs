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
    /// Its steps per trial, as the paper's name for it says.
    pub fn steps(self) -> u32 {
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
    #[serde(default)]
    pub kinds: Vec<scenario::AgentKind>,
    /// Variants of a kind run beside the kinds (the ablations of section 6.4), each under its own name.
    #[serde(default)]
    pub variants: Vec<Variant>,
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
    /// The paper's figures and tables these runs make (`[[paper]]`): `d2a report` puts the paper's number
    /// on them and lists them, and `d2a reproduce` judges an experiment that names a heatmap.
    #[serde(default)]
    pub paper: Vec<evaluation::paper::PaperItem>,
}

fn three() -> u32 {
    3
}

/// A kind run with other agent options, e.g. D2A with `--width 1`: its trials go under
/// `<setting>/<name>/trial-<k>/` and figures draw it as a line of its own, named `name`.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    /// The directory and the figures' label: the kind's name, a dash and a word (`d2a-w1`), which is how
    /// `d2a report` knows it for a variant of that kind.
    pub name: String,
    /// The kind it varies.
    pub kind: scenario::AgentKind,
    /// The agents' options it adds: any of `--width N`, `--description llm|table|numbers`, `--plan`,
    /// `--proposal free|slots`, `--memory-chars N`.
    #[serde(default)]
    pub args: Vec<String>,
    /// Steps per trial (default: the spec's, else the setting's).
    pub steps: Option<u32>,
    /// Trials (default: the spec's).
    pub trials: Option<u32>,
}

/// The agent options a variant may set: the ablations'. The setting's own (initial values, traits) and
/// everything about the bus or the model stay the experiment's, or the variant would not be comparable.
const VARIANT_FLAGS: [(&str, bool); 5] =
    [("--width", true), ("--description", true), ("--plan", false), ("--proposal", true), ("--memory-chars", true)];

impl Variant {
    /// Why this variant cannot run, if it cannot: a name that is not `<kind>-<word>` or no valid run id, or
    /// an option outside [`VARIANT_FLAGS`] (or one without its value).
    fn check(&self) -> Result<(), String> {
        let prefix = format!("{}-", self.kind.as_str());
        let word = self.name.strip_prefix(&prefix).unwrap_or("");
        if word.is_empty() || RunId::new(self.name.clone()).is_err() {
            return Err(format!("variant name {:?} must be {prefix}<word> (letters, digits, dashes)", self.name));
        }
        let mut args = self.args.iter();
        while let Some(flag) = args.next() {
            match VARIANT_FLAGS.iter().find(|(f, _)| f == flag) {
                Some((_, true)) if args.next().is_none() => {
                    return Err(format!("variant {}: {flag} needs a value", self.name))
                }
                Some(_) => {}
                None => {
                    let allowed: Vec<&str> = VARIANT_FLAGS.iter().map(|(f, _)| *f).collect();
                    return Err(format!("variant {}: {flag} is not one of {}", self.name, allowed.join(", ")));
                }
            }
        }
        Ok(())
    }
}

/// One line of a figure: a kind as it is, or a variant of one.
pub(crate) struct Arm {
    /// The kind's name, or the variant's.
    pub(crate) name: String,
    /// The kind it plays.
    pub(crate) kind: scenario::AgentKind,
    /// The agents' options it adds.
    args: Vec<String>,
    /// Its steps per trial, if not the setting's.
    pub(crate) steps: Option<u32>,
    /// Its trials.
    pub(crate) trials: u32,
}

/// A spec read and checked, with the command line's overrides applied: what `run_spec` runs and what `d2a
/// reproduce` estimates the cost of.
pub(crate) struct LoadedSpec {
    /// The spec as written (trials and steps overridden).
    pub(crate) spec: Spec,
    /// Its lines: the kinds, then the variants.
    pub(crate) arms: Vec<Arm>,
    /// The scenario file, relative to where the command runs.
    pub(crate) scenario_path: PathBuf,
    /// The scenario.
    pub(crate) scenario: scenario::Scenario,
}

/// Where trial `k` of `arm` in `setting` lives below the experiment directory `dir`.
pub(crate) fn trial_dir(dir: &Path, setting: Setting, arm: &str, k: u32) -> PathBuf {
    dir.join(setting.name()).join(arm).join(format!("trial-{k}"))
}

/// Reads the spec at `path` and checks it (kinds or variants, settings, trials, variants' options, paper
/// items, the agent a desire-driven participant of the scenario); `trials` and `steps` override the spec's.
pub(crate) fn load_spec(path: &Path, trials: Option<u32>, steps: Option<u32>) -> anyhow::Result<LoadedSpec> {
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
        spec.trials >= 1 && !(spec.kinds.is_empty() && spec.variants.is_empty()) && !spec.settings.is_empty(),
        "{}: needs kinds (or variants), settings and at least one trial",
        path.display()
    );
    for v in &spec.variants {
        v.check().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    let mut arms: Vec<Arm> = spec
        .kinds
        .iter()
        .map(|k| Arm {
            name: k.as_str().to_owned(),
            kind: *k,
            args: Vec::new(),
            steps: spec.steps,
            trials: spec.trials,
        })
        .collect();
    for v in &spec.variants {
        anyhow::ensure!(!arms.iter().any(|a| a.name == v.name), "{}: {} is named twice", path.display(), v.name);
        arms.push(Arm {
            name: v.name.clone(),
            kind: v.kind,
            args: v.args.clone(),
            // `--steps` on the command line (a quick try of the whole spec) overrides a variant's too.
            steps: if steps.is_some() { spec.steps } else { v.steps.or(spec.steps) },
            trials: if trials.is_some() { spec.trials } else { v.trials.unwrap_or(spec.trials) },
        });
    }
    check_paper_items(&spec, &arms).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let scenario_path = path.parent().unwrap_or(Path::new(".")).join(&spec.scenario);
    let scenario = scenario::load(&scenario_path)?;
    anyhow::ensure!(
        scenario.participant(&spec.agent).is_some_and(|p| p.kind.is_desire_driven()),
        "{}: {:?} is no desire-driven participant of {}",
        path.display(),
        spec.agent,
        scenario_path.display()
    );
    Ok(LoadedSpec { spec, arms, scenario_path, scenario })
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
    let LoadedSpec { spec, arms, scenario_path, scenario: _ } = load_spec(path, trials, steps)?;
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
        for arm in &arms {
            let kind = &arm.kind;
            let out = dir.join(setting.name()).join(&arm.name);
            let mut traces = Vec::new();
            for k in 1..=arm.trials {
                let run_id = format!("trial-{k}");
                let trace = out.join(&run_id).join("trace.jsonl");
                if finished(&trial_dir(&dir, *setting, &arm.name, k)) {
                    crate::say!("{id}: {} {} trial {k}: already finished", setting.name(), arm.name);
                    traces.push(trace);
                    continue;
                }
                let mut options = base.clone();
                options.scenario = scenario_path.clone();
                options.out = out.clone();
                options.steps = arm.steps.unwrap_or(setting.steps());
                options.seed = Some(spec.first_seed + u64::from(k));
                options.run_id = Some(RunId::new(run_id).expect("a valid id"));
                options.kinds = vec![scenario::KindOverride { name: spec.agent.clone(), kind: *kind }];
                options.agent_args = without_setting_flags(&options.agent_args);
                options.agent_args.extend(setting.agent_args(init_seed));
                // The variant's options replace the command line's own of the same name.
                options.agent_args = without_variant_flags(&options.agent_args, &arm.args);
                options.agent_args.extend(arm.args.iter().cloned());
                options.show_progress = false;
                crate::say!(
                    "{id}: {} {} trial {k}/{} (seed {})",
                    setting.name(),
                    arm.name,
                    arm.trials,
                    spec.first_seed + u64::from(k)
                );
                let trace = run_party(options, std::future::pending::<()>())
                    .await
                    .with_context(|| format!("{} {} trial {k}", setting.name(), arm.name))?;
                traces.push(trace);
            }
            let curve = dissatisfaction_curve(&traces)?;
            curves.insert(arm.name.clone(), curve.get(&spec.agent).cloned().unwrap_or(Value::Null));
            traces_by_kind.insert(arm.name.clone(), json!(traces));
        }
        settings.insert(setting.name().to_owned(), json!({"dissatisfaction": curves, "traces": traces_by_kind}));
    }
    let summary = json!({"experiment": id, "spec": path, "scenario": scenario_path, "agent": spec.agent,
                         "trials": spec.trials, "init_seed": init_seed, "first_seed": spec.first_seed, "settings": settings,
                         "paper": spec.paper});
    let out = dir.join("experiment.json");
    std::fs::write(&out, serde_json::to_vec_pretty(&summary)?).with_context(|| format!("writing {}", out.display()))?;
    Ok(dir)
}

/// Why the spec's paper items cannot be drawn, if they cannot: an id named twice, a setting the spec does
/// not run, or a line that is none of its kinds and variants.
fn check_paper_items(spec: &Spec, arms: &[Arm]) -> Result<(), String> {
    let mut ids = std::collections::BTreeSet::new();
    for item in &spec.paper {
        if !ids.insert(item.id.as_str()) {
            return Err(format!("paper item {} is named twice", item.id));
        }
        if !item.setting.is_empty() && !spec.settings.iter().any(|s| s.name() == item.setting) {
            return Err(format!("paper item {}: the spec runs no setting {:?}", item.id, item.setting));
        }
        if let Some(line) = item.lines.iter().find(|l| !arms.iter().any(|a| &a.name == *l)) {
            return Err(format!("paper item {}: {line:?} is none of the spec's kinds and variants", item.id));
        }
    }
    Ok(())
}

/// Whether a trial's run directory says it finished.
pub(crate) fn finished(run_dir: &Path) -> bool {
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
/// `args` without the options `variant` sets (each with its value, where it takes one).
fn without_variant_flags(args: &[String], variant: &[String]) -> Vec<String> {
    let mut kept = Vec::new();
    let mut given = args.iter();
    while let Some(a) = given.next() {
        match VARIANT_FLAGS.iter().find(|(f, _)| f == a) {
            Some((_, takes_value)) if variant.contains(a) => {
                if *takes_value {
                    given.next();
                }
            }
            _ => kept.push(a.clone()),
        }
    }
    kept
}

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

#[cfg(test)]
mod tests {
    use super::*;

    fn variant(name: &str, args: &[&str]) -> Variant {
        Variant {
            name: name.into(),
            kind: scenario::AgentKind::D2a,
            args: args.iter().map(|a| a.to_string()).collect(),
            steps: None,
            trials: None,
        }
    }

    #[test]
    fn a_variant_is_named_after_its_kind_and_sets_only_the_ablations_options() {
        assert_eq!(variant("d2a-w1", &["--width", "1"]).check(), Ok(()));
        assert_eq!(variant("d2a-plan", &["--plan"]).check(), Ok(()));
        assert!(variant("w1", &[]).check().unwrap_err().contains("d2a-<word>"));
        assert!(variant("d2a-", &[]).check().is_err());
        assert!(variant("d2a-w1", &["--width"]).check().unwrap_err().contains("needs a value"));
        assert!(variant("d2a-x", &["--initial", "fixed:5"]).check().unwrap_err().contains("not one of"));
        assert!(variant("d2a-x", &["--llm", "openai"]).check().is_err(), "the model is the experiment's");
    }

    #[test]
    fn a_variants_options_replace_the_command_lines_own() {
        let base: Vec<String> =
            ["--width", "3", "--plan", "--description", "llm"].iter().map(|a| a.to_string()).collect();
        let replaced = without_variant_flags(&base, &["--width".into(), "5".into()]);
        assert_eq!(replaced, ["--plan", "--description", "llm"]);
        assert_eq!(without_variant_flags(&base, &["--plan".into()]), ["--width", "3", "--description", "llm"]);
    }
}
