//! `d2a reproduce`: the paper in one command. Every experiment spec of a directory (`experiments/`) runs
//! under one output directory, the judge compares the kinds of each experiment that names a heatmap among
//! its paper items, and one report over them all carries every figure and table under the paper's number.
//!
//! It first says what it will cost (runs, model calls, prompt tokens, and the time at the latency a few
//! probe calls measure on the agents' server) and starts only with `--yes`. The same command again carries
//! on after an interruption: finished trials are kept, an interrupted one resumes from its journals, and the
//! judge's and the categories' answers come back from the completion cache.

use crate::experiment::{finished, load_spec, run_spec, trial_dir, LoadedSpec};
use crate::run::RunOptions;
use anyhow::Context;
use evaluation::paper::Made;
use evaluation::EvaluatorArgs;
use scenario::AgentKind;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What `d2a reproduce` was asked beyond the runs' own options.
#[derive(Debug, Clone)]
pub struct ReproduceOptions {
    /// The directory of the experiment specs (every `*.toml` in it).
    pub specs: PathBuf,
    /// Only the specs of these names (file stems); all when empty.
    pub only: Vec<String>,
    /// Trials per kind and setting, overriding every spec's (a quick try of the whole paper).
    pub trials: Option<u32>,
    /// Steps per trial, overriding every spec's and setting's.
    pub steps: Option<u32>,
    /// The output directory's name under `--out`.
    pub id: String,
    /// The judge's comparisons per pair of kinds.
    pub k: usize,
    /// Probe calls that measure the agents' server latency for the estimate (0: none).
    pub probes: u32,
    /// Start; without it only the plan and its cost are said.
    pub yes: bool,
    /// The judge's model, which also puts the actions in their categories.
    pub judge: EvaluatorArgs,
    /// The agents' model as an evaluator's options, for the probe calls.
    pub agents: EvaluatorArgs,
}

/// Model calls of one step of one participant, by kind: the procedure's calls (README, "what each kind
/// sees"), plus the hidden value system that rates every desire-driven participant's desires (a rating and
/// a "was it reasonable?" check for each of ten) and describes some of them. Coarse: an estimate's basis.
fn calls_per_step(kind: AgentKind, width: u32) -> f64 {
    const TRACKER: f64 = 20.0 + 3.0;
    match kind {
        // describe (mostly cached), propose, imagine x width, select.
        AgentKind::D2a => TRACKER + 2.0 + f64::from(width),
        AgentKind::React | AgentKind::ReactMemory => TRACKER + 1.0,
        // analyze, create, prioritize.
        AgentKind::Babyagi => TRACKER + 3.0,
        // motivation, change the plan?, sometimes a plan, act.
        AgentKind::Llmob => TRACKER + 3.5,
        AgentKind::Human => TRACKER,
        AgentKind::Npc => 1.0,
    }
}

/// Prompt tokens a call carries, about: what the long prompts of the procedure (profile, facilities,
/// memory) come to on the paper's scenarios.
const PROMPT_TOKENS_PER_CALL: f64 = 900.0;

/// One experiment of the plan.
struct Planned {
    name: String,
    path: PathBuf,
    loaded: LoadedSpec,
    runs: usize,
    runs_left: usize,
    calls: f64,
    judged: bool,
    judge_calls: f64,
    actions: f64,
}

/// Plans, says the cost, and with `yes` runs every spec, the judges and the report; returns the report's
/// path (None when it only planned).
pub async fn reproduce(options: ReproduceOptions, base: RunOptions) -> anyhow::Result<Option<PathBuf>> {
    let out = base.out.join(&options.id);
    let plan = plan(&options, &out)?;
    let mut calls = 0.0;
    crate::say!("reproduce: {} experiment(s) from {} into {}", plan.len(), options.specs.display(), out.display());
    for p in &plan {
        crate::say!(
            "  {}: {} line(s) x {} setting(s): {} run(s), {} still to run; about {:.0} model calls{}",
            p.name,
            p.loaded.arms.len(),
            p.loaded.spec.settings.len(),
            p.runs,
            p.runs_left,
            p.calls,
            if p.judged {
                format!("; the judge: about {:.0} calls (K={} a pair, with the rewrites)", p.judge_calls, options.k)
            } else {
                String::new()
            }
        );
        calls += p.calls + p.judge_calls + p.actions;
    }
    let actions: f64 = plan.iter().map(|p| p.actions).sum();
    crate::say!("  the report: at most {actions:.0} calls putting actions in their categories");
    let latency = probe(&options).await?;
    let tokens = calls * PROMPT_TOKENS_PER_CALL;
    match latency {
        Some((seconds, n)) => crate::say!(
            "in all: about {calls:.0} model calls and {:.1} M prompt tokens; at {seconds:.2} s a call (the mean of \
             {n} probe calls to {}), about {:.1} h one call at a time (the calls of one step run side by side, so \
             likely less)",
            tokens / 1e6,
            options.agents.label(),
            calls * seconds / 3600.0
        ),
        None => crate::say!(
            "in all: about {calls:.0} model calls and {:.1} M prompt tokens (no probe calls: --probes 0 or --replay)",
            tokens / 1e6
        ),
    }
    if !options.yes {
        crate::say!(
            "reproduce: nothing started; add --yes to start (the same command again carries on after an interruption)"
        );
        return Ok(None);
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let started = Instant::now();
    for p in &plan {
        let mut base = base.clone();
        base.out = out.clone();
        crate::say!("reproduce: experiment {} ({})", p.name, p.path.display());
        run_spec(&p.path, options.trials, options.steps, Some(p.name.clone()), base).await?;
    }
    for p in plan.iter().filter(|p| p.judged) {
        crate::say!("reproduce: the judge over {}", p.name);
        crate::evaluate::write_judgement(judge_args(&options, out.join(&p.name))).await?;
    }
    let html =
        crate::evaluate::write_report(&out, false, &evaluation::report::ReportOptions::default(), &options.judge)
            .await?;
    crate::say!("reproduce: done in {:.0} s", started.elapsed().as_secs_f64());
    Ok(Some(html))
}

/// The specs to run, in name order, each with its runs and the calls it will take.
fn plan(options: &ReproduceOptions, out: &Path) -> anyhow::Result<Vec<Planned>> {
    let entries = std::fs::read_dir(&options.specs)
        .with_context(|| format!("reading the spec directory {}", options.specs.display()))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    paths.sort();
    let name_of = |p: &Path| p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    for wanted in &options.only {
        anyhow::ensure!(
            paths.iter().any(|p| &name_of(p) == wanted),
            "--only {wanted}: no {wanted}.toml in {}",
            options.specs.display()
        );
    }
    if !options.only.is_empty() {
        paths.retain(|p| options.only.contains(&name_of(p)));
    }
    anyhow::ensure!(!paths.is_empty(), "{} holds no experiment spec (*.toml)", options.specs.display());
    let mut plan = Vec::new();
    for path in paths {
        let name = name_of(&path);
        // Checked before anything runs: an experiment's directory is named after its spec.
        bus_schema::RunId::new(name.clone())
            .map_err(|e| anyhow::anyhow!("{}: its name is no valid experiment id: {e}", path.display()))?;
        let loaded = load_spec(&path, options.trials, options.steps)?;
        let dir = out.join(&name);
        let (mut runs, mut runs_left, mut calls, mut actions) = (0, 0, 0.0, 0.0);
        let others: f64 = loaded
            .scenario
            .participants
            .iter()
            .filter(|p| p.name.as_str() != loaded.spec.agent)
            .map(|p| calls_per_step(p.kind, loaded.scenario.d2a.width) + 1.0)
            .sum();
        for setting in &loaded.spec.settings {
            for arm in &loaded.arms {
                let steps = f64::from(arm.steps.unwrap_or(setting.steps()));
                for k in 1..=arm.trials {
                    runs += 1;
                    // One resolution by the GM per participant and step, besides each one's own calls.
                    let per_step = calls_per_step(arm.kind, loaded.scenario.d2a.width) + 1.0 + others;
                    actions += steps;
                    if !finished(&trial_dir(&dir, *setting, &arm.name, k)) {
                        runs_left += 1;
                        calls += per_step * steps;
                    }
                }
            }
        }
        let judged = loaded.spec.paper.iter().any(|i| i.figure == Made::Heatmap);
        let judge_calls = if judged {
            let kinds = loaded.arms.len() as f64;
            let pairs = kinds * (kinds - 1.0) / 2.0;
            let sequences: f64 = loaded.arms.iter().map(|a| f64::from(a.trials)).sum::<f64>();
            loaded.spec.settings.len() as f64 * (pairs * options.k as f64 + sequences)
        } else {
            0.0
        };
        plan.push(Planned { name, path, loaded, runs, runs_left, calls, judged, judge_calls, actions });
    }
    Ok(plan)
}

/// The mean latency of `options.probes` calls to the agents' model, each a prompt of the size the
/// procedure sends (a fresh one each time, so the completion cache cannot answer it).
async fn probe(options: &ReproduceOptions) -> anyhow::Result<Option<(f64, u32)>> {
    if options.probes == 0 || options.agents.replay {
        return Ok(None);
    }
    let scratch = std::env::temp_dir().join(format!("d2a-probe-{}", std::process::id()));
    let evaluator = evaluation::Evaluator::new(&options.agents, &scratch).context("setting up the probe calls")?;
    let filler = "Alice is at the party in the park, where friends talk, eat and play games. ".repeat(40);
    let mut total = 0.0;
    for n in 0..options.probes {
        let nonce = format!("{:?} {n}", std::time::SystemTime::now());
        let messages = vec![
            llm::ChatMessage::system(format!("{filler}\n(probe {nonce})")),
            llm::ChatMessage::user("In one short sentence: what does Alice do next?".to_owned()),
        ];
        let started = Instant::now();
        evaluator
            .client(u64::from(n))
            .text(llm::Purpose::Summarize, messages, 32)
            .await
            .with_context(|| format!("a probe call to {} failed", options.agents.label()))?;
        total += started.elapsed().as_secs_f64();
    }
    let _ = std::fs::remove_dir_all(&scratch);
    Ok(Some((total / f64::from(options.probes), options.probes)))
}

/// The judge's options for one experiment: the paper's protocol (rewrite by the agents' model, plain
/// actions), the reproduction's judge model and K.
fn judge_args(options: &ReproduceOptions, dir: PathBuf) -> crate::evaluate::JudgeArgs {
    crate::evaluate::JudgeArgs {
        dirs: vec![dir],
        k: options.k,
        seed: 0,
        out: None,
        mark_failed: false,
        judges: Vec::new(),
        export_human: None,
        human_pairs: 19,
        import_human: Vec::new(),
        rewrite: evaluation::model::RewriteArgs {
            no_rewrite: false,
            rewrite: false,
            rewrite_llm: None,
            rewrite_base_url: None,
            rewrite_model: None,
            rewrite_temperature: None,
        },
        model: options.judge.clone(),
    }
}
