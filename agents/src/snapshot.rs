//! A participant's state on disk, so a restarted process resumes where it was: its memory, its desire
//! values and descriptions, its plan (and a baseline's habits, tasks and analyses), and its last answer (repeated, not re-thought, if the GM asks again).
//!
//! Kept in an append-only journal (`<state-dir>/<name>.journal`): one checksummed record per answer, synced
//! before the answer is sent. A torn last record (a crash mid-write) is cut off on open and the one before it
//! is used; nothing damaged is trusted.

use crate::error::AgentError;
use crate::memory::Memory;
use crate::tracker::TrackerState;
use bus_schema::Action;
use journal::Journal;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What a mind needs to resume.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MindState {
    /// The verbatim memories, oldest first.
    pub memory: Vec<String>,
    /// The summary of older memories.
    pub summary: String,
    /// The desire values and their descriptions (desire-driven agents, and baselines' hidden tracker).
    pub tracker: Option<TrackerState>,
    /// A plan: D2A's hourly plan (planning ablation), LLMob's daily schedule.
    pub plan: String,
    /// BabyAGI's task list, highest priority first.
    pub tasks: Vec<String>,
    /// The habits a baseline's model wrote (what it would likely do): LLMob's and BabyAGI's.
    pub habits: String,
    /// LLMob's motivation.
    pub motivation: String,
    /// BabyAGI's earlier actions, each with the analysis of why it did or did not succeed.
    pub analyses: Vec<String>,
}

impl MindState {
    /// A state holding just `memory`.
    pub fn of_memory(memory: &Memory) -> Self {
        Self { memory: memory.recent().cloned().collect(), summary: memory.summary().to_owned(), ..Self::default() }
    }

    /// Puts the saved memory back.
    pub fn restore_memory(&self, memory: &mut Memory) {
        memory.restore(&self.memory, &self.summary);
    }
}

/// Everything saved for one participant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// The last answer sent.
    pub answered: Option<Action>,
    /// The mind's state after producing it.
    pub mind: MindState,
}

impl journal::Record for Snapshot {
    // 1: the unversioned journal layout. 2: BabyAGI's analyses, its habits, and LLMob's plan as lines of a
    // rest-of-day plan (a journal of format 1 is refused with an error naming both formats).
    const FORMAT: u16 = 2;
}

/// One participant's journal of snapshots.
pub struct SnapshotFile {
    journal: Journal<Snapshot>,
    last: Option<Snapshot>,
}

impl SnapshotFile {
    /// Opens (or creates) `dir/<name>.journal`; its last intact snapshot is [`SnapshotFile::last`].
    pub fn open(dir: &Path, name: &str) -> Result<Self, AgentError> {
        let (journal, mut records, recovery) = Journal::open(dir.join(format!("{name}.journal")))?;
        if let Some(reason) = recovery.reason {
            tracing::error!(cut = recovery.cut_bytes, %reason, "the snapshot journal had a damaged tail; it was cut off");
        }
        Ok(Self { journal, last: records.pop() })
    }

    /// The most recent snapshot, if any.
    pub fn last(&self) -> Option<&Snapshot> {
        self.last.as_ref()
    }

    /// Appends a snapshot, synced to disk before returning (a full disk is an error, not a silent loss).
    pub fn save(&mut self, snapshot: &Snapshot) -> Result<(), AgentError> {
        self.journal.append(snapshot)?;
        self.last = Some(snapshot.clone());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A snapshot of the first format (before BabyAGI's analyses), as an older build journaled it.
    #[derive(Serialize, Deserialize)]
    struct FirstFormat {
        answered: Option<Action>,
        memory: Vec<String>,
        summary: String,
        tracker: Option<TrackerState>,
        plan: String,
        tasks: Vec<String>,
        habits: String,
        motivation: String,
    }

    impl journal::Record for FirstFormat {
        const FORMAT: u16 = 1;
    }

    #[test]
    fn a_journal_of_the_first_format_is_refused_and_left_as_it_was() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("Alice.journal");
        {
            let (mut old, _, _) = Journal::<FirstFormat>::open(&path).unwrap();
            let plan = r#"{"from_step":1,"activities":["Swim"]}"#.to_owned();
            old.append(&FirstFormat {
                answered: None,
                memory: vec!["[09:00 AM] Alice chose to: swim".into()],
                summary: String::new(),
                tracker: None,
                plan,
                tasks: Vec::new(),
                habits: "h".into(),
                motivation: "m".into(),
            })
            .unwrap();
        }
        let before = std::fs::read(&path).unwrap();
        match SnapshotFile::open(dir.path(), "Alice") {
            Err(AgentError::Journal(journal::JournalError::Format { found: 1, expected: 2, .. })) => {}
            Err(e) => panic!("refused for another reason: {e}"),
            Ok(_) => panic!("a journal of format 1 was read as format 2"),
        }
        assert_eq!(std::fs::read(&path).unwrap(), before, "the journal is left as it was");
    }

    #[test]
    fn a_snapshot_with_analyses_comes_back_whole() {
        let dir = tempfile::tempdir().unwrap();
        let mind = MindState {
            habits: "Alice is likely to greet people first.".into(),
            analyses: vec!["Action: swim. Analysis: there is no pool.".into()],
            plan: "[09:00 - 10:00] Rest\n[10:00 - 11:00] Dance".into(),
            ..MindState::default()
        };
        SnapshotFile::open(dir.path(), "Alice")
            .unwrap()
            .save(&Snapshot { answered: None, mind: mind.clone() })
            .unwrap();
        assert_eq!(SnapshotFile::open(dir.path(), "Alice").unwrap().last().map(|s| &s.mind), Some(&mind));
    }
}
