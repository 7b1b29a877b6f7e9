//! A persistent completion cache keyed by content, so reruns are free and restarted processes re-derive
//! the same decisions.
//!
//! Each process appends its entries, one JSON line each, to a log file of its own in the cache directory
//! (`entries-<pid>-<random>.jsonl`), so several processes share a directory without ever sharing a file.
//! A process reads every log there when it first uses the cache, and answers from memory after that:
//! entries another process writes later are not seen by it (each participant's calls are its own; a call
//! two live processes both make is made twice and kept twice, harmlessly). Caches written before
//! 2026-12-19, one file per entry under two-character directories, are still read.
//!
//! Entries are written before the answer is used, but not synced to the disk: a killed process loses none
//! (the kernel has the file). A crash of the whole host can lose the entries of up to about the last half
//! minute (the kernel's write-back delay), and leave a log's last line cut; they read as misses, so the
//! calls are made again (at a temperature above 0 they may answer otherwise, and `--replay` of that run
//! fails on them). The cache is not the run's record: what a participant said and did is in its journal,
//! synced before it is sent. Syncing each entry cost two disk syncs per call, on the step's critical path
//! (half the orchestration time of an instant step, measured); a file created and renamed per entry cost
//! 90-120 µs a call, an appended line a few.

use crate::backend::RawCompletion;
use crate::request::ChatRequest;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A directory of cached completions. Clones share one view of it, and one log to write.
#[derive(Debug, Clone)]
pub struct CompletionCache {
    dir: PathBuf,
    state: Arc<Mutex<Option<Loaded>>>,
}

/// What a process has read of the directory, and its own log once it has written one.
#[derive(Debug)]
struct Loaded {
    entries: HashMap<String, RawCompletion>,
    /// Whether the directory holds entries in the older one-file-per-entry layout, looked up on a miss.
    legacy: bool,
    /// This process's log, opened at its first entry.
    log: Option<File>,
}

/// One line of a log.
#[derive(Serialize, Deserialize)]
struct Entry<'a> {
    key: std::borrow::Cow<'a, str>,
    completion: std::borrow::Cow<'a, RawCompletion>,
}

/// What a key is the hash of, in the order earlier versions wrote it.
#[derive(Serialize)]
struct KeyMaterial<'a> {
    backend: &'a str,
    messages: &'a [crate::request::ChatMessage],
    schema: &'a Option<crate::request::Schema>,
    max_tokens: u32,
    temperature: f64,
    seed: Option<u64>,
}

/// Feeds serialized bytes into a hash.
struct HashWriter(Sha256);

impl Write for HashWriter {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        self.0.update(bytes);
        Ok(bytes.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// How a log's name starts and ends, so that nothing else in the directory is read as one.
const LOG_PREFIX: &str = "entries-";
const LOG_SUFFIX: &str = ".jsonl";

impl CompletionCache {
    /// A cache rooted at `dir` (created on first write).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into(), state: Arc::default() }
    }

    /// The key of a request to a backend: backend id, messages, schema, sampling parameters and seed.
    ///
    /// The SHA-256 of their compact JSON, serialized straight into the hash: the same bytes as the JSON
    /// object built in that order that earlier versions hashed (a unit test holds it to that), so their
    /// caches still answer, without copying the prompt into a JSON value first.
    pub fn key(backend_id: &str, request: &ChatRequest) -> String {
        let material = KeyMaterial {
            backend: backend_id,
            messages: &request.messages,
            schema: &request.schema,
            max_tokens: request.max_tokens,
            // A JSON value keeps a float as f64: this is the number earlier keys hashed.
            temperature: f64::from(request.temperature),
            seed: request.seed,
        };
        let mut hash = HashWriter(Sha256::new());
        serde_json::to_writer(&mut hash, &material).expect("a request serializes");
        hex::encode(hash.0.finalize())
    }

    /// The cached completion, if any. An unreadable entry counts as a miss (and is logged), never trusted.
    pub fn get(&self, key: &str) -> Option<RawCompletion> {
        let mut state = self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let loaded = state.get_or_insert_with(|| load(&self.dir));
        if let Some(hit) = loaded.entries.get(key) {
            return Some(hit.clone());
        }
        if !loaded.legacy {
            return None;
        }
        let hit = legacy_entry(&self.dir, key)?;
        loaded.entries.insert(key.to_owned(), hit.clone());
        Some(hit)
    }

    /// Stores a completion; failure to write is logged, not fatal (the answer is still used, and this
    /// process still finds it).
    pub fn put(&self, key: &str, completion: &RawCompletion) {
        let mut state = self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let loaded = state.get_or_insert_with(|| load(&self.dir));
        if let Err(e) = append(&self.dir, &mut loaded.log, key, completion) {
            tracing::warn!(dir = %self.dir.display(), error = %e, "could not write to the completion cache");
        }
        loaded.entries.insert(key.to_owned(), completion.clone());
    }
}

/// Reads every log in `dir` (none if it does not exist yet). A line that does not parse (a log cut by a
/// crash of the host) is logged and skipped; the lines after it still count.
fn load(dir: &Path) -> Loaded {
    let mut loaded = Loaded { entries: HashMap::new(), legacy: false, log: None };
    let Ok(listing) = std::fs::read_dir(dir) else { return loaded };
    let mut logs = Vec::new();
    for item in listing.flatten() {
        let name = item.file_name();
        let name = name.to_string_lossy();
        let is_dir = item.file_type().is_ok_and(|t| t.is_dir());
        if is_dir && name.len() == 2 && name.bytes().all(|b| b.is_ascii_hexdigit()) {
            loaded.legacy = true;
        } else if !is_dir && name.starts_with(LOG_PREFIX) && name.ends_with(LOG_SUFFIX) {
            logs.push(item.path());
        }
    }
    // In a fixed order, so that a key two logs hold answers the same way in every process.
    logs.sort();
    for path in logs {
        let text = match std::fs::read(&path) {
            Ok(bytes) => String::from_utf8_lossy(&bytes).into_owned(),
            Err(e) => {
                tracing::warn!(path = %path.display(), error = %e, "could not read a completion cache log");
                continue;
            }
        };
        for (number, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            match serde_json::from_str::<Entry>(line) {
                Ok(entry) => {
                    loaded.entries.entry(entry.key.into_owned()).or_insert_with(|| entry.completion.into_owned());
                }
                Err(e) => tracing::warn!(path = %path.display(), line = number + 1, error = %e,
                                         "ignoring an unreadable completion cache entry"),
            }
        }
    }
    loaded
}

/// Appends one entry to this process's log, creating the directory and the log at the first.
fn append(dir: &Path, log: &mut Option<File>, key: &str, completion: &RawCompletion) -> std::io::Result<()> {
    let file = match log {
        Some(file) => file,
        None => {
            std::fs::create_dir_all(dir)?;
            let name = format!("{LOG_PREFIX}{}-{:016x}{LOG_SUFFIX}", std::process::id(), rand::random::<u64>());
            log.insert(std::fs::OpenOptions::new().append(true).create_new(true).open(dir.join(name))?)
        }
    };
    let entry = Entry { key: key.into(), completion: std::borrow::Cow::Borrowed(completion) };
    let mut line = serde_json::to_vec(&entry).map_err(std::io::Error::other)?;
    line.push(b'\n');
    // One write of the whole line (the log is opened for appending): a reader sees it whole or, after a
    // crash of the host, cut, and skips it.
    file.write_all(&line)
}

/// An entry in the one-file-per-entry layout of earlier versions.
fn legacy_entry(dir: &Path, key: &str) -> Option<RawCompletion> {
    let path = dir.join(key.get(..2)?).join(format!("{key}.json"));
    let bytes = std::fs::read(&path).ok()?;
    match serde_json::from_slice(&bytes) {
        Ok(c) => Some(c),
        Err(e) => {
            tracing::warn!(path = %path.display(), error = %e, "ignoring a corrupt cache entry");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn completion(text: &str) -> RawCompletion {
        RawCompletion { text: text.to_owned(), prompt_tokens: Some(3), completion_tokens: None }
    }

    #[test]
    fn keys_are_those_of_the_json_object_earlier_versions_hashed() {
        use crate::request::{ChatMessage, Purpose, Schema};
        let earlier = |backend: &str, r: &ChatRequest| {
            let material = serde_json::json!({
                "backend": backend,
                "messages": r.messages,
                "schema": r.schema,
                "max_tokens": r.max_tokens,
                "temperature": r.temperature,
                "seed": r.seed,
            });
            hex::encode(Sha256::digest(material.to_string().as_bytes()))
        };
        let schema = Schema::new("check", serde_json::json!({"type": "object", "properties": {"b": {}, "a": {}}}));
        for (temperature, seed, schema) in
            [(0.0, None, None), (0.7, Some(3), Some(schema.clone())), (1.3, Some(u64::MAX), Some(schema))]
        {
            let request = ChatRequest {
                purpose: Purpose::Check,
                messages: vec![ChatMessage::system("You are \"Alice\"\n\u{e9}\u{1f600}"), ChatMessage::user("rate it")],
                schema,
                max_tokens: 16,
                temperature,
                seed,
            };
            assert_eq!(
                CompletionCache::key("openai:m@http://h/v1", &request),
                earlier("openai:m@http://h/v1", &request)
            );
        }
    }

    #[test]
    fn an_entry_is_found_by_the_process_that_wrote_it_and_by_a_later_one() {
        let dir = tempfile::tempdir().unwrap();
        let cache = CompletionCache::new(dir.path().join("cache"));
        assert_eq!(cache.get("k1"), None, "an empty (missing) directory is all misses");
        cache.put("k1", &completion("one\nwith a newline"));
        assert_eq!(cache.get("k1"), Some(completion("one\nwith a newline")));
        let later = CompletionCache::new(dir.path().join("cache"));
        assert_eq!(later.get("k1"), Some(completion("one\nwith a newline")), "read back from the log");
        assert_eq!(later.get("k2"), None);
        later.put("k2", &completion("two"));
        let logs = std::fs::read_dir(dir.path().join("cache")).unwrap().count();
        assert_eq!(logs, 2, "each process writes a log of its own");
        assert_eq!(CompletionCache::new(dir.path().join("cache")).get("k2"), Some(completion("two")));
    }

    #[test]
    fn a_cut_or_foreign_line_is_skipped_and_the_rest_of_the_log_still_answers() {
        let dir = tempfile::tempdir().unwrap();
        let good =
            serde_json::to_string(&Entry { key: "k1".into(), completion: std::borrow::Cow::Owned(completion("a")) })
                .unwrap();
        let log = format!("{good}\nnot json at all\n{{\"key\": \"k2\"}}\n{}", &good[..good.len() / 2]);
        std::fs::write(dir.path().join("entries-1-0.jsonl"), log).unwrap();
        std::fs::write(dir.path().join("notes.txt"), "{\"key\": \"k3\"}").unwrap();
        let cache = CompletionCache::new(dir.path());
        assert_eq!(cache.get("k1"), Some(completion("a")));
        assert_eq!(cache.get("k2"), None, "an entry without its completion is a miss");
        assert_eq!(cache.get("k3"), None, "only the logs are read");
    }

    #[test]
    fn entries_in_the_earlier_one_file_per_entry_layout_still_answer() {
        let dir = tempfile::tempdir().unwrap();
        let key = "ab12";
        std::fs::create_dir_all(dir.path().join("ab")).unwrap();
        std::fs::write(dir.path().join("ab/ab12.json"), serde_json::to_vec(&completion("old")).unwrap()).unwrap();
        std::fs::write(dir.path().join("ab/ab34.json"), "{cut").unwrap();
        let cache = CompletionCache::new(dir.path());
        assert_eq!(cache.get(key), Some(completion("old")));
        assert_eq!(cache.get("ab34"), None, "a corrupt entry is a miss");
        assert_eq!(cache.get("cd56"), None);
    }

    #[test]
    fn a_cache_that_cannot_be_written_still_answers_this_process() {
        let dir = tempfile::tempdir().unwrap();
        let blocked = dir.path().join("a file, not a directory");
        std::fs::write(&blocked, "x").unwrap();
        let cache = CompletionCache::new(&blocked);
        cache.put("k1", &completion("kept in memory"));
        assert_eq!(cache.get("k1"), Some(completion("kept in memory")));
    }
}
