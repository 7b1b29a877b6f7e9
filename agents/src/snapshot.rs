//! A participant's state on disk, so a restarted process resumes where it was: its memory, its desire
//! values and descriptions, its plan, and its last answer (repeated, not re-thought, if the GM asks again).
//!
//! Written after every answer, atomically (temporary file, fsync, rename), so a crash leaves either the old
//! or the new snapshot, never a torn one. An unreadable snapshot is set aside and reported, never trusted.

use crate::error::AgentError;
use bus_schema::Action;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// What a mind needs to resume.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MindState {
    /// Memories, oldest first.
    pub memory: Vec<String>,
    /// Desire values by dimension (desire-driven agents).
    pub values: BTreeMap<String, i32>,
    /// The descriptions last shown to the planner, in dimension order.
    pub descriptions: Vec<String>,
    /// Cached descriptions, as (dimension, value, text).
    pub description_cache: Vec<(String, i32, String)>,
    /// The hourly plan (planning ablation).
    pub plan: String,
}

/// Everything saved for one participant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// The last answer sent.
    pub answered: Option<Action>,
    /// The mind's state after producing it.
    pub mind: MindState,
}

/// Where one participant's snapshot lives.
#[derive(Debug, Clone)]
pub struct SnapshotFile {
    path: PathBuf,
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> AgentError + '_ {
    move |e| AgentError::Config(format!("snapshot {}: {e}", path.display()))
}

impl SnapshotFile {
    /// `dir/<name>.json`.
    pub fn new(dir: &Path, name: &str) -> Self {
        Self { path: dir.join(format!("{name}.json")) }
    }

    /// The saved snapshot, if any; a corrupt one is renamed `*.corrupt` and reported as absent.
    pub fn load(&self) -> Option<Snapshot> {
        let bytes = std::fs::read(&self.path).ok()?;
        match serde_json::from_slice(&bytes) {
            Ok(s) => Some(s),
            Err(e) => {
                let aside = self.path.with_extension("json.corrupt");
                tracing::error!(path = %self.path.display(), error = %e, aside = %aside.display(),
                                "snapshot unreadable; starting fresh and keeping it aside");
                let _ = std::fs::rename(&self.path, aside);
                None
            }
        }
    }

    /// Saves atomically.
    pub fn save(&self, snapshot: &Snapshot) -> Result<(), AgentError> {
        let dir = self.path.parent().expect("snapshot paths have a directory");
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let tmp = self.path.with_extension("json.tmp");
        let mut file = std::fs::File::create(&tmp).map_err(io(&tmp))?;
        file.write_all(&serde_json::to_vec(snapshot).expect("snapshots serialise")).map_err(io(&tmp))?;
        file.sync_all().map_err(io(&tmp))?;
        std::fs::rename(&tmp, &self.path).map_err(io(&self.path))
    }
}
