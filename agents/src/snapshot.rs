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
