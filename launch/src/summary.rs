//! What a run says when it ends (steps, participants, restarts, absences, model calls, wall time, the trace
//! and the commands that come next), and `d2a runs`: the runs under an output directory with their status.

use crate::supervise::RestartRecord;
use bus_schema::RunId;
use evaluation::trace::Record;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A run that has just finished, as the launcher saw it.
pub struct RunEnd<'a> {
    /// The run.
    pub run: &'a RunId,
    /// Its directory.
    pub run_dir: &'a Path,
    /// Its trace.
    pub trace: &'a Path,
    /// The restarts of its child processes.
    pub restarts: &'a [RestartRecord],
    /// From the first child's start to the end.
    pub wall: Duration,
}

/// The end-of-run summary, one line each; a trace that cannot be read is said instead of its numbers.
pub fn lines(end: &RunEnd<'_>) -> Vec<String> {
    let mut out = vec![format!("run {} finished in {}", end.run, wall_time(end.wall))];
    let records = evaluation::trace::read(end.trace);
    match &records {
        Ok(records) => out.extend(trace_lines(records)),
        Err(e) => out.push(format!("  (its trace could not be read for a summary: {e})")),
    }
    out.push(format!("  restarts: {}", restarts_line(end.restarts)));
    if let Ok(records) = &records {
        let served = crate::served::ServedCounts::from_records(records).lines();
        if !served.is_empty() {
            out.push("  how the model served it:".to_owned());
            out.extend(served.into_iter().map(|l| format!("    {l}")));
        }
    }
    out.push(format!("  trace: {}", end.trace.display()));
    let dir = end.run_dir.display();
    out.push(format!("  next: d2a report {dir}   (figures and tables in {dir}/report.html)"));
    out.push(format!("        d2a watch --run-dir {dir}   (the run step by step in a browser)"));
    out
}

/// The lines a trace gives: steps, participants, absences and model calls per participant.
pub fn trace_lines(records: &[Record]) -> Vec<String> {
    let steps = records.iter().map(|r| r.step).max().unwrap_or(0);
    let mut participants: BTreeMap<&str, (&str, u64, Vec<u32>)> = BTreeMap::new();
    for r in records {
        let p = participants.entry(r.agent.as_str()).or_insert((r.kind.as_str(), 0, Vec::new()));
        p.1 += r.llm.by_purpose.values().map(|u| u.calls).sum::<u64>();
        if r.absent {
            p.2.push(r.step);
        }
    }
    let names: Vec<String> = participants.iter().map(|(name, (kind, _, _))| format!("{name} ({kind})")).collect();
    let calls: u64 = participants.values().map(|p| p.1).sum();
    let per: Vec<String> = participants.iter().map(|(name, p)| format!("{name} {}", p.1)).collect();
    let absent: Vec<String> = participants
        .iter()
        .filter(|(_, p)| !p.2.is_empty())
        .map(|(name, p)| format!("{name} at step {}", join_steps(&p.2)))
        .collect();
    vec![
        format!("  steps: {steps}; participants: {}", names.join(", ")),
        format!("  absences: {}", if absent.is_empty() { "none".to_owned() } else { absent.join("; ") }),
        format!("  model calls: {calls} ({})", per.join(", ")),
    ]
}

fn restarts_line(restarts: &[RestartRecord]) -> String {
    if restarts.is_empty() {
        return "none".to_owned();
    }
    let mut by: BTreeMap<&str, u32> = BTreeMap::new();
    for r in restarts {
        *by.entry(r.participant.as_str()).or_default() += 1;
    }
    let each: Vec<String> = by.iter().map(|(who, n)| format!("{who} {n}")).collect();
    format!("{} ({})", restarts.len(), each.join(", "))
}

fn join_steps(steps: &[u32]) -> String {
    steps.iter().map(u32::to_string).collect::<Vec<_>>().join(", ")
}

/// `1 h 02 min 05 s`, `3 min 20 s` or `12.4 s`.
pub fn wall_time(d: Duration) -> String {
    let secs = d.as_secs();
    match secs {
        0..=59 => format!("{:.1} s", d.as_secs_f64()),
        60..=3599 => format!("{} min {:02} s", secs / 60, secs % 60),
        _ => format!("{} h {:02} min {:02} s", secs / 3600, secs / 60 % 60, secs % 60),
    }
}

/// One run found under an output directory.
#[derive(Debug, Clone, PartialEq)]
pub struct Listed {
    /// Its directory.
    pub dir: PathBuf,
    /// The run id.
    pub run: String,
    /// `running`, `finished`, `interrupted` or `failed`, as its meta.json says.
    pub status: String,
    /// Steps done (as far as is known) and the run's step count.
    pub steps: (Option<u32>, u32),
    /// The scenario's name.
    pub scenario: String,
    /// When it started (seconds since the epoch).
    pub started_unix: u64,
}

/// The runs directly under `out` and one level further (an experiment's trials), oldest first; a directory
/// without a readable meta.json is no run and is skipped.
pub fn list_runs(out: &Path) -> std::io::Result<Vec<Listed>> {
    let mut found = Vec::new();
    let visit = |dir: &Path, depth: u32, found: &mut Vec<Listed>| -> std::io::Result<Vec<PathBuf>> {
        let mut deeper = Vec::new();
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)?.filter_map(Result::ok).map(|e| e.path()).collect();
        entries.sort();
        for path in entries.into_iter().filter(|p| p.is_dir()) {
            match listed(&path) {
                Some(run) => found.push(run),
                None if depth == 0 => deeper.push(path),
                None => {}
            }
        }
        Ok(deeper)
    };
    for dir in visit(out, 0, &mut found)? {
        let _ = visit(&dir, 1, &mut found);
    }
    found.sort_by(|a, b| (a.started_unix, &a.dir).cmp(&(b.started_unix, &b.dir)));
    Ok(found)
}

fn listed(dir: &Path) -> Option<Listed> {
    let text = std::fs::read_to_string(dir.join("meta.json")).ok()?;
    let meta: serde_json::Value = serde_json::from_str(&text).ok()?;
    let total = meta["steps"].as_u64()? as u32;
    let status = meta["status"].as_str()?.to_owned();
    let done = match status.as_str() {
        "finished" => Some(total),
        _ => meta["step_reached"].as_u64().map(|s| s as u32).or_else(|| steps_in_trace(dir)),
    };
    Some(Listed {
        dir: dir.to_owned(),
        run: meta["run"].as_str()?.to_owned(),
        status,
        steps: (done, total),
        scenario: meta["scenario"].as_str().unwrap_or("?").to_owned(),
        started_unix: meta["started_unix"].as_u64().unwrap_or(0),
    })
}

/// The last step a run's trace holds (a running run's progress), if it has one.
fn steps_in_trace(dir: &Path) -> Option<u32> {
    let text = std::fs::read_to_string(dir.join("trace.jsonl")).ok()?;
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()?["step"].as_u64())
        .max()
        .map(|s| s as u32)
}

/// The table `d2a runs` prints.
pub fn table(runs: &[Listed]) -> Vec<String> {
    let rows: Vec<[String; 4]> = runs
        .iter()
        .map(|r| {
            let done = r.steps.0.map_or("?".to_owned(), |d| d.to_string());
            [r.dir.display().to_string(), r.status.clone(), format!("{done}/{}", r.steps.1), r.scenario.clone()]
        })
        .collect();
    let header = ["RUN", "STATUS", "STEPS", "SCENARIO"].map(String::from);
    let mut widths = header.clone().map(|h| h.len());
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.len());
        }
    }
    std::iter::once(header)
        .chain(rows)
        .map(|row| {
            let cells: Vec<String> = row.iter().zip(widths).map(|(c, w)| format!("{c:w$}")).collect();
            cells.join("  ").trim_end().to_owned()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wall_times_read_as_a_person_says_them() {
        assert_eq!(wall_time(Duration::from_millis(12_400)), "12.4 s");
        assert_eq!(wall_time(Duration::from_secs(200)), "3 min 20 s");
        assert_eq!(wall_time(Duration::from_secs(3725)), "1 h 02 min 05 s");
    }

    #[test]
    fn runs_are_listed_with_status_steps_and_scenario_and_other_directories_skipped() {
        let out = tempfile::tempdir().unwrap();
        let write = |dir: &Path, meta: serde_json::Value| {
            std::fs::create_dir_all(dir).unwrap();
            std::fs::write(dir.join("meta.json"), meta.to_string()).unwrap();
        };
        write(
            &out.path().join("a"),
            serde_json::json!({"run": "a", "status": "finished", "steps": 3, "scenario": "party", "started_unix": 1}),
        );
        write(
            &out.path().join("b"),
            serde_json::json!({"run": "b", "status": "interrupted", "steps": 10, "scenario": "party",
                               "started_unix": 2, "step_reached": 4}),
        );
        write(
            &out.path().join("exp/trial-1"),
            serde_json::json!({"run": "trial-1", "status": "running", "steps": 8, "scenario": "party", "started_unix": 3}),
        );
        std::fs::create_dir_all(out.path().join("cache")).unwrap();
        let runs = list_runs(out.path()).unwrap();
        let got: Vec<_> = runs.iter().map(|r| (r.run.as_str(), r.status.as_str(), r.steps)).collect();
        assert_eq!(
            got,
            [("a", "finished", (Some(3), 3)), ("b", "interrupted", (Some(4), 10)), ("trial-1", "running", (None, 8))]
        );
        let table = table(&runs);
        assert!(table[0].starts_with("RUN") && table[2].contains("interrupted  4/10   party"), "{table:?}");
    }
}
