//! `d2a report`, `d2a judge` and `d2a watch`: the commands over the evaluation crate (which holds the
//! logic); here only where files go, what is printed, and finding the run for the live page.

use crate::locate::Target;
use anyhow::Context;
use evaluation::judge::{JudgeOptions, JUDGE_FILE};
use evaluation::{Evaluator, EvaluatorArgs};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Writes `DIR/report.html` and `DIR/report.md`; prints the page's path.
pub async fn report(dir: &Path, no_categories: bool, model: &EvaluatorArgs) -> anyhow::Result<()> {
    let evaluator = if no_categories {
        None
    } else {
        Some(Evaluator::new(model, &dir.join("cache")).context("setting up the evaluator's model")?)
    };
    let files = evaluation::report::report(dir, evaluator.as_ref()).await?;
    crate::say!("report: {} figures; the same numbers in {}", files.figures, files.md.display());
    crate::out!("{}", files.html.display());
    Ok(())
}

/// What `d2a judge` was asked.
#[derive(Debug, Clone)]
pub struct JudgeCommand {
    /// Run or experiment directories.
    pub dirs: Vec<PathBuf>,
    /// Comparisons per pair.
    pub k: usize,
    /// Rewrite every sequence into one style first.
    pub rewrite: bool,
    /// Seed of the draws and of the judge's sampling.
    pub seed: u64,
    /// Where judge.json goes (default: the first directory).
    pub out: Option<PathBuf>,
}

/// Runs the pairwise judge and writes judge.json (which `d2a report` draws as a heatmap).
pub async fn judge(command: JudgeCommand, model: &EvaluatorArgs) -> anyhow::Result<()> {
    let first = command.dirs.first().context("d2a judge needs at least one run or experiment directory")?;
    anyhow::ensure!(command.k >= 1, "-k must be at least 1");
    let players = evaluation::judge::players(&command.dirs)?;
    let evaluator = Evaluator::new(model, &first.join("cache")).context("setting up the judge's model")?;
    let options = JudgeOptions { k: command.k, rewrite: command.rewrite, seed: command.seed };
    let results = evaluation::judge::judge(players, &evaluator, &options).await?;
    let out = command.out.unwrap_or_else(|| first.join(JUDGE_FILE));
    std::fs::write(&out, serde_json::to_vec_pretty(&results)?).with_context(|| format!("writing {}", out.display()))?;
    for p in &results.pairs {
        let setting = if p.setting.is_empty() { String::new() } else { format!("{}: ", p.setting) };
        match p.rates() {
            None => crate::say!("judge: {setting}{} vs {}: no comparison made, so no rates", p.a, p.b),
            Some([a_wins, ties, b_wins]) => crate::say!(
                "judge: {setting}{} vs {}: {} wins, {} ties, {} losses of {} ({:.0}% / {:.0}% / {:.0}%)",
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
                "judge: {setting}{} vs {}: {} of {} comparisons left out, the judge's answer out of format after its \
                 re-ask (not cached: a rerun asks them again)",
                p.a,
                p.b,
                p.unusable,
                p.comparisons + p.unusable
            );
        }
    }
    if out.parent() == Some(first.as_path()) {
        crate::say!("judge: `d2a report {}` draws the heatmap", first.display());
    }
    crate::out!("{}", out.display());
    Ok(())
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
