//! A persistent completion cache keyed by content, so reruns are free and restarted processes re-derive
//! the same decisions. One file per entry, written atomically, so several processes can share a directory.
//!
//! Entries are written before the answer is used, but not synced to the disk: a killed process loses none
//! (the kernel has the file). A crash of the whole host can lose the entries of up to about the last half
//! minute (the kernel's write-back delay); they read as misses, so the calls are made again (at a
//! temperature above 0 they may answer otherwise, and `--replay` of that run fails on them). The cache is
//! not the run's record: what a participant said and did is in its journal, synced before it is sent.
//! Syncing each entry cost two disk syncs per call, on the step's critical path (half the orchestration
//! time of an instant step, measured).

use crate::backend::RawCompletion;
use crate::request::ChatRequest;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// A directory of cached completions.
#[derive(Debug, Clone)]
pub struct CompletionCache {
    dir: PathBuf,
}

impl CompletionCache {
    /// A cache rooted at `dir` (created on first write).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// The key of a request to a backend: backend id, messages, schema, sampling parameters and seed.
    pub fn key(backend_id: &str, request: &ChatRequest) -> String {
        let material = serde_json::json!({
            "backend": backend_id,
            "messages": request.messages,
            "schema": request.schema,
            "max_tokens": request.max_tokens,
            "temperature": request.temperature,
            "seed": request.seed,
        });
        hex::encode(Sha256::digest(material.to_string().as_bytes()))
    }

    fn path(&self, key: &str) -> PathBuf {
        self.dir.join(&key[..2]).join(format!("{key}.json"))
    }

    /// The cached completion, if any. An unreadable entry counts as a miss (and is logged), never trusted.
    pub fn get(&self, key: &str) -> Option<RawCompletion> {
        let path = self.path(key);
        let bytes = std::fs::read(&path).ok()?;
        match serde_json::from_slice(&bytes) {
            Ok(c) => Some(c),
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "ignoring a corrupt cache entry");
                None
            }
        }
    }

    /// Stores a completion; failure to write is logged, not fatal (the answer is still used).
    pub fn put(&self, key: &str, completion: &RawCompletion) {
        if let Err(e) = write_atomically(&self.path(key), &serde_json::to_vec(completion).unwrap_or_default()) {
            tracing::warn!(dir = %self.dir.display(), error = %e, "could not write to the completion cache");
        }
    }
}

fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().expect("cache paths have a parent");
    // Named by process and a random number, so writers sharing the directory never share a file. The
    // directory is made only when missing: checking it before every write cost two system calls a call.
    static PROCESS: std::sync::OnceLock<u32> = std::sync::OnceLock::new();
    let tmp = dir.join(format!(".{}.{}.tmp", PROCESS.get_or_init(std::process::id), rand::random::<u64>()));
    let mut file = match std::fs::File::create(&tmp) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            std::fs::create_dir_all(dir)?;
            std::fs::File::create(&tmp)?
        }
        other => other?,
    };
    std::io::Write::write_all(&mut file, bytes)?;
    drop(file);
    // Readers see the whole entry or none; after a host crash an entry may be empty or cut, and reads as
    // a miss (see the module's note on why entries are not synced).
    std::fs::rename(&tmp, path)
}
