//! `d2a report`, `d2a judge` and `d2a watch`: the commands over the evaluation crate (which holds the
//! logic); here only where files go, what is printed, and finding the run for the live page.

use crate::locate::Target;
use anyhow::Context;
use evaluation::judge::{JudgeOptions, JudgeResults, NamedJudge, JUDGE_FILE};
use evaluation::{Evaluator, EvaluatorArgs};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Writes `DIR/report.html` and `DIR/report.md`; prints the page's path.
pub async fn report(
    dir: &Path,
    no_categories: bool,
    options: &evaluation::report::ReportOptions,
    model: &EvaluatorArgs,
) -> anyhow::Result<()> {
    let html = write_report(dir, no_categories, options, model).await?;
    crate::out!("{}", html.display());
    Ok(())
}

/// [`report`] without printing the page's path: returns it.
pub async fn write_report(
    dir: &Path,
    no_categories: bool,
    options: &evaluation::report::ReportOptions,
    model: &EvaluatorArgs,
) -> anyhow::Result<PathBuf> {
    let evaluator = if no_categories {
        None
    } else {
        Some(Evaluator::new(model, &dir.join("cache")).context("setting up the evaluator's model")?)
    };
    let files = evaluation::report::report(dir, evaluator.as_ref(), options).await?;
    crate::say!("report: {} figures; the same numbers in {}", files.figures, files.md.display());
    Ok(files.html)
}

/// What `d2a judge` is asked.
#[derive(Debug, Clone, clap::Args)]
pub struct JudgeArgs {
    /// Run or experiment directories.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Comparisons per pair of kinds (positions swapped in half of them).
    #[arg(short = 'k', long, default_value_t = 100)]
    pub k: usize,
    /// Seed of the draws and of the judge's sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where to write the results (default: DIR/judge.json of the first directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Show the judge failed actions marked "(could not be done)"; the paper's sequences are the action
    /// texts alone, which is the default.
    #[arg(long)]
    pub mark_failed: bool,
    /// A further judge over the same comparisons, e.g. `llm=embedded` or
    /// `llm=openai,model=NAME,base-url=http://HOST/v1,name=big` (repeatable); their agreement is measured.
    #[arg(long = "judge", value_name = "SPEC")]
    pub judges: Vec<evaluation::model::ModelChoice>,
    /// Also write a questionnaire for people (questionnaire.html, answers-template.csv) into this directory.
    #[arg(long, value_name = "DIR")]
    pub export_human: Option<PathBuf>,
    /// Pairs in the questionnaire (the paper: 19).
    #[arg(long, default_value_t = 19)]
    pub human_pairs: usize,
    /// Read people's answers (CSV) and compare them with the judge.json already written; judges nothing.
    #[arg(long, value_name = "CSV", num_args = 1..)]
    pub import_human: Vec<PathBuf>,
    #[command(flatten)]
    pub rewrite: evaluation::model::RewriteArgs,
    #[command(flatten)]
    pub model: EvaluatorArgs,
}

/// Runs the pairwise judge and writes judge.json (which `d2a report` draws as a heatmap); or, with
/// `--import-human`, compares people's answers with the judge.json there. Prints the file written.
pub async fn judge(args: JudgeArgs) -> anyhow::Result<()> {
    let written = write_judgement(args).await?;
    crate::out!("{}", written.display());
    Ok(())
}

/// [`judge`] without printing the file written: returns it.
pub async fn write_judgement(args: JudgeArgs) -> anyhow::Result<PathBuf> {
    let first = args.dirs.first().context("d2a judge needs at least one run or experiment directory")?.clone();
    let out = args.out.clone().unwrap_or_else(|| first.join(JUDGE_FILE));
    if !args.import_human.is_empty() {
        return import_human(&out, &args.import_human);
    }
    anyhow::ensure!(args.k >= 1, "-k must be at least 1");
    let players = evaluation::judge::players(&args.dirs, args.mark_failed)?;
    let cache = first.join("cache");
    let mut judges = vec![NamedJudge {
        name: args.model.label(),
        evaluator: Evaluator::new(&args.model, &cache).context("setting up the judge's model")?,
    }];
    for spec in &args.judges {
        let options = args.model.with_model(spec);
        let mut name = spec.name.clone().unwrap_or_else(|| options.label());
        while judges.iter().any(|j| j.name == name) {
            name.push('\'');
        }
        let evaluator = Evaluator::new(&options, &cache).with_context(|| format!("setting up the judge {name}"))?;
        judges.push(NamedJudge { name, evaluator });
    }
    let rewriter = if args.rewrite.no_rewrite {
        None
    } else {
        let choice = match args.rewrite.named() {
            Some(named) => Some(named),
            None => evaluation::model::agents_model(&args.dirs)?,
        };
        match choice {
            Some(choice) => {
                let options = args.model.with_model(&choice);
                crate::say!(
                    "judge: the style rewrite by {} (the agents' model unless --rewrite-llm says)",
                    options.label()
                );
                Some(Evaluator::new(&options, &cache).context("setting up the rewrite's model")?)
            }
            None => {
                crate::say!(
                    "judge: no run's meta.json says which model the agents used; the style rewrite by the judge's \
                     model ({}); --rewrite-llm names another, --no-rewrite turns it off",
                    judges[0].name
                );
                Some(Evaluator::new(&args.model, &cache).context("setting up the rewrite's model")?)
            }
        }
    };
    let options = JudgeOptions { k: args.k, seed: args.seed, mark_failed: args.mark_failed };
    let results = evaluation::judge::judge(players, &judges, rewriter.as_ref(), &options).await?;
    std::fs::write(&out, serde_json::to_vec_pretty(&results)?).with_context(|| format!("writing {}", out.display()))?;
    for run in &results.judges {
        let who = if results.judges.len() > 1 { format!("judge {}: ", run.name) } else { "judge: ".to_owned() };
        print_pairs(&who, &run.pairs);
    }
    if let Some(agreement) = &results.agreement {
        for p in &agreement.pairs {
            crate::say!(
                "judge: {} and {} agree on {} of {} comparisons; Cohen's kappa {}",
                p.a,
                p.b,
                p.observed.map_or("-".into(), |o| format!("{:.0}%", o * 100.0)),
                p.common,
                p.kappa.map_or("- (no common comparison)".into(), |k| format!("{k:.2}"))
            );
        }
        crate::say!(
            "judge: Krippendorff's alpha over all judges {}",
            agreement.alpha.map_or("- (nothing pairable)".into(), |a| format!("{a:.2}"))
        );
    }
    if let Some(dir) = &args.export_human {
        let q = evaluation::human_judges::export(&results, dir, args.human_pairs, args.seed)?;
        crate::say!(
            "judge: a questionnaire of {} pairs for people: {} (saves a CSV), or fill in {}; then `d2a judge {} \
             --import-human ANSWERS.csv...`",
            q.items,
            q.html.display(),
            q.template.display(),
            first.display()
        );
    }
    if out.parent() == Some(first.as_path()) {
        crate::say!("judge: `d2a report {}` draws the heatmap", first.display());
    }
    Ok(out)
}

/// The win, tie and loss counts of each pair, and what was left out.
fn print_pairs(who: &str, pairs: &[evaluation::judge::PairResult]) {
    for p in pairs {
        let setting = if p.setting.is_empty() { String::new() } else { format!("{}: ", p.setting) };
        match p.rates() {
            None => crate::say!("{who}{setting}{} vs {}: no comparison made, so no rates", p.a, p.b),
            Some([a_wins, ties, b_wins]) => crate::say!(
                "{who}{setting}{} vs {}: {} wins, {} ties, {} losses of {} ({:.0}% / {:.0}% / {:.0}%)",
                p.a,
                p.b,
                p.a_wins,
                p.ties,
                p.b_wins,
                p.comparisons,
                a_wins * 100.0,
                ties * 100.0,
                b_wins * 100.0
            ),
        }
        if p.unusable > 0 {
            crate::say!(
                "{who}{setting}{} vs {}: {} of {} comparisons left out, the judge's answer out of format after its \
                 re-ask (not cached: a rerun asks them again)",
                p.a,
                p.b,
                p.unusable,
                p.comparisons + p.unusable
            );
        }
    }
}

/// Compares people's answers with the model's in `judge_file`, writes human.json beside it and prints the
/// paper's consistency table.
fn import_human(judge_file: &Path, answers: &[PathBuf]) -> anyhow::Result<PathBuf> {
    let results = JudgeResults::read(judge_file).with_context(|| {
        format!("--import-human compares the answers with {}: run `d2a judge` first", judge_file.display())
    })?;
    let answers = evaluation::human_judges::read_answers(answers)?;
    let consistency = evaluation::human_judges::consistency(&results, &answers);
    let out = judge_file.with_file_name("human.json");
    std::fs::write(&out, serde_json::to_vec_pretty(&consistency)?)
        .with_context(|| format!("writing {}", out.display()))?;
    let pct = |x: Option<f64>| x.map_or("-".to_owned(), |v| format!("{:.0}%", v * 100.0));
    for a in &consistency.annotators {
        crate::say!(
            "human {}: {} pairs; agrees with the model on naturalness {}, coherence {}, plausibility {}, overall {}",
            a.annotator,
            a.items,
            pct(a.agreement[0]),
            pct(a.agreement[1]),
            pct(a.agreement[2]),
            pct(a.agreement[3])
        );
    }
    for g in &consistency.groups {
        crate::say!(
            "human consensus {}: {} pairs, the model consistent on {}",
            g.consensus,
            g.items,
            pct(g.model_consistency)
        );
    }
    if !consistency.unknown_items.is_empty() {
        crate::say!(
            "human: {} answered pairs are not in {} and were left out: {}",
            consistency.unknown_items.len(),
            judge_file.display(),
            consistency.unknown_items.join(", ")
        );
    }
    Ok(out)
}

/// Serves the live page of a run until `shutdown`: from the bus while the run goes on (after what its
/// trace already holds, when the run directory is known), from the trace once it is finished.
pub async fn watch(
    run_dir: Option<PathBuf>,
    target: Target,
    port: u16,
    wait: Duration,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    let run = target.run.clone().context("d2a watch needs --run ID or --run-dir DIR")?;
    // `d2a run` keeps runs under runs/<id> unless told otherwise.
    let run_dir =
        run_dir.or_else(|| Some(PathBuf::from("runs").join(run.as_str())).filter(|d| d.join("meta.json").is_file()));
    let meta = match (&target.meta, &run_dir) {
        (Some(m), _) => Some(m.clone()),
        (None, Some(d)) => crate::locate::RunMeta::read(d).ok(),
        (None, None) => None,
    };
    let finished = meta.as_ref().is_some_and(|m| m.finished());
    let mut facts = run_dir.as_deref().map(run_facts).unwrap_or_default();
    let trace = run_dir.map(|d| d.join("trace.jsonl")).filter(|t| t.is_file());
    let hub = evaluation::watch::Hub::new();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let (addr, server) = evaluation::watch::serve(hub.clone(), port, async {
        let _ = stopped.await;
    })
    .await?;
    let server = tokio::spawn(server);
    crate::out!("http://{addr}/");
    if finished {
        let trace = trace.context("the run is finished but its directory holds no trace.jsonl")?;
        evaluation::watch::feed_from_trace(&hub, &trace, true, &facts)?;
        crate::say!("watch: run {run} is finished; showing it from {} (Ctrl-C stops the page)", trace.display());
        shutdown.await;
    } else {
        let session = crate::locate::connect(&target.endpoint, &target.security, wait, "watch").await?;
        // As `d2a tap`: a run id that no GM answers to (a typo, a run that never started) is an error
        // within --wait-secs, not a page that stays empty.
        let status = crate::locate::gm_status(&session, &run, &target.endpoint, wait, "watch").await?;
        facts.total_steps = Some(status.total_steps);
        crate::say!(
            "watch: run {run} at {}, step {} of {} (Ctrl-C stops the page)",
            target.endpoint,
            status.step,
            status.total_steps
        );
        evaluation::watch::feed_from_bus(hub, session, run, trace.as_deref(), facts, shutdown).await?;
    }
    let _ = stop.send(());
    // Open event streams would hold a graceful stop forever; a moment is enough for the rest.
    let _ = tokio::time::timeout(Duration::from_secs(1), server).await;
    Ok(())
}

/// What the run directory tells the page: the run's step count (meta.json) and which way each desire is
/// good (the scenario meta.json names). What cannot be read is left for the bus to tell.
fn run_facts(run_dir: &Path) -> evaluation::watch::RunFacts {
    let meta: Option<serde_json::Value> =
        std::fs::read(run_dir.join("meta.json")).ok().and_then(|b| serde_json::from_slice(&b).ok());
    let total_steps = meta.as_ref().and_then(|m| m["steps"].as_u64()).map(|s| s as u32);
    let scenario =
        meta.as_ref().and_then(|m| m["scenario_file"].as_str()).and_then(|f| scenario::load(Path::new(f)).ok());
    let lower_is_better = scenario
        .map(|s| s.dimensions.iter().map(|d| (d.name.clone(), d.lower_is_better)).collect())
        .unwrap_or_default();
    evaluation::watch::RunFacts { total_steps, lower_is_better }
}
