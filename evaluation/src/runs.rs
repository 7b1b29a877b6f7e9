//! Finding the traces below a run or an experiment directory and grouping them as the paper compares
//! them: per setting, per desire-driven participant and agent kind, the trials.

use crate::error::EvalError;
use crate::trace::{self, Record};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One trial: one run's trace.
#[derive(Debug, Clone)]
pub struct Trial {
    /// The run directory.
    pub dir: PathBuf,
    /// Its name relative to the directory reported on (`trial-1`, `random-8/d2a/trial-2`), or the run
    /// directory's own name when the report is of one run.
    pub label: String,
    /// Every record of the trace.
    pub records: Vec<Record>,
    /// The kind's directory of a spec experiment (`<setting>/<arm>/trial-<k>`): the kind itself, or a
    /// variant of it named `<kind>-<word>` (`d2a-w1`).
    pub arm: Option<String>,
}

/// What a curve is drawn for: one desire-driven participant played as one kind, in one setting.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct GroupKey {
    /// The experiment setting (`random-8`, `fixed-12`; `paper/random-8` below a directory of several
    /// experiments), empty for plain runs.
    pub setting: String,
    /// The participant.
    pub agent: String,
    /// The kind it was played as, or the variant of it (`d2a-w1`) for a spec experiment's variant.
    pub kind: String,
}

impl GroupKey {
    /// How figures and tables name the group: the kind, with the participant when it is not the only one.
    pub fn label(&self, many_agents: bool) -> String {
        if many_agents {
            format!("{} ({})", self.kind, self.agent)
        } else {
            self.kind.clone()
        }
    }
}

/// Every trace below one directory.
#[derive(Debug, Clone)]
pub struct Collection {
    /// The directory reported on.
    pub dir: PathBuf,
    /// The trials, by setting.
    pub trials: BTreeMap<String, Vec<Trial>>,
}

impl Collection {
    /// Finds every `trace.jsonl` at or below `dir` (a run directory, an experiment of trials, or a spec
    /// experiment `<setting>/<kind>/trial-<k>`) and reads them.
    pub fn load(dir: &Path) -> Result<Self, EvalError> {
        let mut found = Vec::new();
        find_traces(dir, &mut found)?;
        found.sort();
        if found.is_empty() {
            return Err(EvalError::NoTraces { dir: dir.to_owned() });
        }
        let mut trials: BTreeMap<String, Vec<Trial>> = BTreeMap::new();
        for path in found {
            let run_dir = path.parent().unwrap_or(dir).to_owned();
            let rel = run_dir.strip_prefix(dir).unwrap_or(&run_dir);
            let parts: Vec<String> = rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
            // `<setting>/<kind>/trial-k` is how `d2a experiment SPEC` lays trials out; below a directory of
            // several experiments (`d2a reproduce`) the setting keeps the experiment's name
            // (`outdoor/random-8`), so that the same setting of two experiments is never one curve.
            let setting = if parts.len() >= 3 { parts[..parts.len() - 2].join("/") } else { String::new() };
            let arm = (parts.len() >= 3).then(|| parts[parts.len() - 2].clone());
            let label = if parts.is_empty() {
                dir.file_name().map_or(".".to_owned(), |n| n.to_string_lossy().into_owned())
            } else {
                parts.join("/")
            };
            let records = trace::read(&path)?;
            trials.entry(setting).or_default().push(Trial { dir: run_dir, label, records, arm });
        }
        Ok(Self { dir: dir.to_owned(), trials })
    }

    /// The trials of each group: every participant with a dissatisfaction in its records.
    pub fn groups(&self) -> BTreeMap<GroupKey, Vec<&Trial>> {
        let mut groups: BTreeMap<GroupKey, Vec<&Trial>> = BTreeMap::new();
        for (setting, trials) in &self.trials {
            for trial in trials {
                let mut seen = std::collections::BTreeSet::new();
                for r in trial.records.iter().filter(|r| r.dissatisfaction.is_some()) {
                    // A variant (`d2a-w1`) is a line of its own beside its kind.
                    let kind = match &trial.arm {
                        Some(arm)
                            if arm.strip_prefix(r.kind.as_str()).is_some_and(|w| w.len() > 1 && w.starts_with('-')) =>
                        {
                            arm.clone()
                        }
                        _ => r.kind.clone(),
                    };
                    let key = GroupKey { setting: setting.clone(), agent: r.agent.clone(), kind };
                    if seen.insert(key.clone()) {
                        groups.entry(key).or_default().push(trial);
                    }
                }
            }
        }
        groups
    }

    /// Whether groups need the participant's name to be told apart (more than one desire-driven participant).
    pub fn many_agents(&self) -> bool {
        let agents: std::collections::BTreeSet<_> = self.groups().into_keys().map(|k| k.agent).collect();
        agents.len() > 1
    }
}

fn find_traces(dir: &Path, found: &mut Vec<PathBuf>) -> Result<(), EvalError> {
    let trace = dir.join("trace.jsonl");
    if trace.is_file() {
        found.push(trace);
    }
    let entries = std::fs::read_dir(dir).map_err(EvalError::io(dir))?;
    for entry in entries {
        let entry = entry.map_err(EvalError::io(dir))?;
        let path = entry.path();
        // The completion cache holds thousands of files and no trace.
        if path.is_dir() && entry.file_name() != "cache" {
            find_traces(&path, found)?;
        }
    }
    Ok(())
}

/// The records of one participant in a trial, in step order.
pub fn records_of<'a>(trial: &'a Trial, agent: &str) -> Vec<&'a Record> {
    let mut rs: Vec<&Record> = trial.records.iter().filter(|r| r.agent == agent).collect();
    rs.sort_by_key(|r| r.step);
    rs
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-record trace of Alice played as `kind`, with a dissatisfaction so it forms a group.
    fn write_trace(dir: &Path, kind: &str) {
        std::fs::create_dir_all(dir).unwrap();
        let record = serde_json::json!({"run": "r", "step": 1, "agent": "Alice", "kind": kind, "start": "09:00 AM",
            "end": "09:20 AM", "action": "Alice reads.", "llm": {}, "dissatisfaction": 3.0});
        std::fs::write(dir.join("trace.jsonl"), format!("{record}\n")).unwrap();
    }

    #[test]
    fn a_variant_of_a_kind_is_a_group_of_its_own_and_other_directories_are_not() {
        let root = tempfile::tempdir().unwrap();
        write_trace(&root.path().join("random-8/d2a/trial-1"), "d2a");
        write_trace(&root.path().join("random-8/d2a-w1/trial-1"), "d2a");
        write_trace(&root.path().join("random-8/d2a-w1/trial-2"), "d2a");
        // A directory that only starts like the kind is no variant of it; nor is a directory of another kind.
        write_trace(&root.path().join("random-8/d2ax/trial-1"), "d2a");
        write_trace(&root.path().join("random-8/react-w1/trial-1"), "d2a");
        let collection = Collection::load(root.path()).unwrap();
        let kinds: Vec<(String, usize)> =
            collection.groups().into_iter().map(|(k, trials)| (k.kind, trials.len())).collect();
        assert_eq!(kinds, vec![("d2a".to_owned(), 3), ("d2a-w1".to_owned(), 2)]);
    }

    #[test]
    fn the_same_setting_of_two_experiments_stays_two_settings() {
        let root = tempfile::tempdir().unwrap();
        write_trace(&root.path().join("paper/random-8/d2a/trial-1"), "d2a");
        write_trace(&root.path().join("outdoor/random-8/d2a/trial-1"), "d2a");
        let all = Collection::load(root.path()).unwrap();
        assert_eq!(all.trials.keys().collect::<Vec<_>>(), ["outdoor/random-8", "paper/random-8"]);
        // One experiment on its own keeps the bare setting.
        let one = Collection::load(&root.path().join("paper")).unwrap();
        assert_eq!(one.trials.keys().collect::<Vec<_>>(), ["random-8"]);
    }
}
