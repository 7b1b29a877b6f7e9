//! A persistent completion cache keyed by content, so reruns are free and restarted processes re-derive
//! the same decisions.
//!
//! Each process appends its entries to a log file of its own in the cache directory
//! (`entries-<pid>-<random>.log`, one line an entry: its key, a space, the completion as JSON), so several
//! processes share a directory without ever sharing a file. When a process first uses the cache it reads
//! where every entry of the logs there is (its key and place, not the completion: the default directory
//! gathers every run's entries), and reads an entry's completion when a call asks for it. Entries another
//! process writes later are not seen by it (each participant's calls are its own; a call two live processes
//! both make is made twice and kept twice, harmlessly). What the process wrote or read it keeps in memory.
//! Caches written before 2026-12-19, one file per entry under two-character directories, are still read.
//!
//! Entries are written before the answer is used, but not synced to the disk: a killed process loses none
//! (the kernel has the file). A crash of the whole host can lose the entries of up to about the last half
//! minute (the kernel's write-back delay), and leave a log's last line cut; they read as misses, so the
//! calls are made again (at a temperature above 0 they may answer otherwise, and `--replay` of that run
//! fails on them). The cache is not the run's record: what a participant said and did is in its journal,
//! synced before it is sent. Syncing each entry cost two disk syncs per call, on the step's critical path
//! (half the orchestration time of an instant step, measured); a file created and renamed per entry cost
//! 104-142 µs a call, an appended line 9-42 µs.

use crate::backend::RawCompletion;
use crate::request::ChatRequest;
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::fs::File;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A directory of cached completions. Clones share one view of it, and one log to write.
#[derive(Debug, Clone)]
pub struct CompletionCache {
    dir: PathBuf,
    state: Arc<Mutex<Option<View>>>,
}

/// What a process knows of the directory, and its own log once it has written one.
#[derive(Debug, Default)]
struct View {
    /// The logs there when the process first used the cache.
    logs: Vec<PathBuf>,
    /// Where each of their entries is, by key (the first of two logs holding a key, in name order).
    places: HashMap<[u8; 32], Place>,
    /// Entries this process wrote or has read, whole.
    known: HashMap<String, RawCompletion>,
    /// Whether the directory holds entries in the older one-file-per-entry layout, looked up on a miss.
    legacy: bool,
    /// This process's log, opened at its first entry.
    log: Option<File>,
}

/// Where an entry's completion is: which log, and the byte range of its JSON.
#[derive(Debug, Clone, Copy)]
struct Place {
    log: usize,
    offset: u64,
    len: usize,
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

/// How a log's name starts and ends, so that nothing else in the directory is read as one.
const LOG_PREFIX: &str = "entries-";
const LOG_SUFFIX: &str = ".log";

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
        // The hash is an `io::Write` (sha2's std feature): the JSON goes into it as it is written.
        let mut hash = Sha256::new();
        serde_json::to_writer(&mut hash, &material).expect("a request serializes");
        hex::encode(hash.finalize())
    }

    /// The cached completion, if any. An unreadable entry counts as a miss (and is logged), never trusted.
    pub fn get(&self, key: &str) -> Option<RawCompletion> {
        let mut state = self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let view = state.get_or_insert_with(|| View::load(&self.dir));
        if let Some(hit) = view.known.get(key) {
            return Some(hit.clone());
        }
        let place = key_bytes(key.as_bytes()).and_then(|k| view.places.get(&k).copied());
        let hit = match place {
            Some(place) => read_entry(&view.logs[place.log], place)?,
            None if view.legacy => legacy_entry(&self.dir, key)?,
            None => return None,
        };
        view.known.insert(key.to_owned(), hit.clone());
        Some(hit)
    }

    /// Stores a completion; failure to write is logged, not fatal (the answer is still used, and this
    /// process still finds it).
    pub fn put(&self, key: &str, completion: &RawCompletion) {
        let mut state = self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        let view = state.get_or_insert_with(|| View::load(&self.dir));
        if let Err(e) = append(&self.dir, &mut view.log, key, completion) {
            tracing::warn!(dir = %self.dir.display(), error = %e, "could not write to the completion cache");
        }
        view.known.insert(key.to_owned(), completion.clone());
    }
}

impl View {
    /// Finds every entry of the logs in `dir` (none if it does not exist yet). A line without a key (a log
    /// cut by a crash of the host, or not one of ours) is logged and skipped; the lines after it still count.
    fn load(dir: &Path) -> Self {
        let mut view = Self::default();
        let Ok(listing) = std::fs::read_dir(dir) else { return view };
        for item in listing.flatten() {
            let name = item.file_name();
            let name = name.to_string_lossy();
            let is_dir = item.file_type().is_ok_and(|t| t.is_dir());
            if is_dir && name.len() == 2 && name.bytes().all(|b| b.is_ascii_hexdigit()) {
                view.legacy = true;
            } else if !is_dir && name.starts_with(LOG_PREFIX) && name.ends_with(LOG_SUFFIX) {
                view.logs.push(item.path());
            }
        }
        // In a fixed order, so that a key two logs hold answers the same way in every process.
        view.logs.sort();
        for (log, path) in view.logs.iter().enumerate() {
            let bytes = match std::fs::read(path) {
                Ok(bytes) => bytes,
                Err(e) => {
                    tracing::warn!(path = %path.display(), error = %e, "could not read a completion cache log");
                    continue;
                }
            };
            let mut start = 0;
            for end in memchr::memchr_iter(b'\n', &bytes) {
                let line = &bytes[start..end];
                let key = memchr::memchr(b' ', line).and_then(|space| Some((key_bytes(&line[..space])?, space)));
                match key {
                    Some((key, space)) => {
                        let place = Place { log, offset: (start + space + 1) as u64, len: line.len() - space - 1 };
                        view.places.entry(key).or_insert(place);
                    }
                    None => tracing::warn!(path = %path.display(), offset = start,
                                           "ignoring a completion cache line without a key"),
                }
                start = end + 1;
            }
            if start < bytes.len() {
                tracing::warn!(path = %path.display(), offset = start, "ignoring a cut last line of a completion cache log");
            }
        }
        view
    }
}

/// A key as the 32 bytes its 64 hex digits spell, or None for anything else.
fn key_bytes(hex_digits: &[u8]) -> Option<[u8; 32]> {
    let mut key = [0u8; 32];
    hex::decode_to_slice(hex_digits, &mut key).ok()?;
    Some(key)
}

/// Reads one entry's completion from its log.
fn read_entry(path: &Path, place: Place) -> Option<RawCompletion> {
    let read = || -> std::io::Result<Vec<u8>> {
        let mut file = File::open(path)?;
        file.seek(std::io::SeekFrom::Start(place.offset))?;
        let mut bytes = vec![0; place.len];
        file.read_exact(&mut bytes)?;
        Ok(bytes)
    };
    match read() {
        Ok(bytes) => parse_entry(path, &bytes),
        Err(error) => {
            tracing::warn!(path = %path.display(), offset = place.offset, %error, "could not read a cache entry");
            None
        }
    }
}

/// An entry's completion from its JSON; a corrupt one is logged and counts as a miss, never trusted.
fn parse_entry(path: &Path, bytes: &[u8]) -> Option<RawCompletion> {
    serde_json::from_slice(bytes)
        .map_err(|error| tracing::warn!(path = %path.display(), %error, "ignoring a corrupt cache entry"))
        .ok()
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
    // JSON escapes every newline, so an entry is one line.
    let mut line = Vec::with_capacity(key.len() + 128 + completion.text.len());
    line.extend_from_slice(key.as_bytes());
    line.push(b' ');
    serde_json::to_writer(&mut line, completion).map_err(std::io::Error::other)?;
    line.push(b'\n');
    // One write of the whole line (the log is opened for appending): a reader sees it whole or, after a
    // crash of the host, cut, and skips it.
    file.write_all(&line)
}

/// An entry in the one-file-per-entry layout of earlier versions.
fn legacy_entry(dir: &Path, key: &str) -> Option<RawCompletion> {
    let path = dir.join(key.get(..2)?).join(format!("{key}.json"));
    parse_entry(&path, &std::fs::read(&path).ok()?)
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

    /// A key as the client makes them: 64 hex digits.
    fn key(n: u8) -> String {
        hex::encode([n; 32])
    }

    #[test]
    fn an_entry_is_found_by_the_process_that_wrote_it_and_by_a_later_one() {
        let dir = tempfile::tempdir().unwrap();
        let cache = CompletionCache::new(dir.path().join("cache"));
        assert_eq!(cache.get(&key(1)), None, "an empty (missing) directory is all misses");
        cache.put(&key(1), &completion("one\nwith a newline"));
        assert_eq!(cache.get(&key(1)), Some(completion("one\nwith a newline")));
        let later = CompletionCache::new(dir.path().join("cache"));
        assert_eq!(later.get(&key(1)), Some(completion("one\nwith a newline")), "read back from the log");
        assert_eq!(later.get(&key(2)), None);
        later.put(&key(2), &completion("two"));
        later.put(&key(3), &completion("three"));
        let logs = std::fs::read_dir(dir.path().join("cache")).unwrap().count();
        assert_eq!(logs, 2, "each process writes a log of its own");
        let third = CompletionCache::new(dir.path().join("cache"));
        for (n, text) in [(3, "three"), (1, "one\nwith a newline"), (2, "two"), (3, "three")] {
            assert_eq!(third.get(&key(n)), Some(completion(text)), "entry {n} from the logs");
        }
    }

    #[test]
    fn a_cut_or_foreign_line_is_skipped_and_the_rest_of_the_log_still_answers() {
        let dir = tempfile::tempdir().unwrap();
        let line = |n: u8, json: &str| format!("{} {json}\n", key(n));
        let good = serde_json::to_string(&completion("a")).unwrap();
        let log = [
            line(1, &good),
            "not an entry at all\n".to_owned(),
            line(2, "{\"text\": 3}"),
            format!("{} {good}\n", &key(4)[..10]),
            line(5, &good),
            line(6, &good)[..70].to_owned(),
        ]
        .concat();
        std::fs::write(dir.path().join("entries-1-0.log"), log).unwrap();
        std::fs::write(dir.path().join("notes.txt"), line(7, &good)).unwrap();
        let cache = CompletionCache::new(dir.path());
        assert_eq!(cache.get(&key(1)), Some(completion("a")));
        assert_eq!(cache.get(&key(2)), None, "an entry whose completion does not parse is a miss");
        assert_eq!(cache.get(&key(4)), None, "a line whose key is cut");
        assert_eq!(cache.get(&key(5)), Some(completion("a")), "the lines after bad ones still count");
        assert_eq!(cache.get(&key(6)), None, "a last line cut by a crash");
        assert_eq!(cache.get(&key(7)), None, "only the logs are read");
    }

    #[test]
    fn only_the_entries_asked_for_are_read_whole() {
        let dir = tempfile::tempdir().unwrap();
        let writer = CompletionCache::new(dir.path());
        for n in 0..50 {
            writer.put(&key(n), &completion(&"x".repeat(1000)));
        }
        let reader = CompletionCache::new(dir.path());
        assert!(reader.get(&key(7)).is_some());
        let state = reader.state.lock().unwrap();
        let view = state.as_ref().unwrap();
        assert_eq!((view.places.len(), view.known.len()), (50, 1), "every entry placed, one read");
    }

    #[test]
    fn a_key_in_two_logs_answers_from_the_first_by_name() {
        let dir = tempfile::tempdir().unwrap();
        for (name, text) in [("entries-2-0.log", "second"), ("entries-1-0.log", "first")] {
            let json = serde_json::to_string(&completion(text)).unwrap();
            std::fs::write(dir.path().join(name), format!("{} {json}\n", key(9))).unwrap();
        }
        assert_eq!(CompletionCache::new(dir.path()).get(&key(9)), Some(completion("first")));
    }

    #[test]
    fn entries_in_the_earlier_one_file_per_entry_layout_still_answer() {
        let dir = tempfile::tempdir().unwrap();
        let (old, corrupt) = (key(0xab), format!("ab{}", &key(0x34)[2..]));
        std::fs::create_dir_all(dir.path().join("ab")).unwrap();
        std::fs::write(dir.path().join(format!("ab/{old}.json")), serde_json::to_vec(&completion("old")).unwrap())
            .unwrap();
        std::fs::write(dir.path().join(format!("ab/{corrupt}.json")), "{cut").unwrap();
        let cache = CompletionCache::new(dir.path());
        assert_eq!(cache.get(&old), Some(completion("old")));
        assert_eq!(cache.get(&corrupt), None, "a corrupt entry is a miss");
        assert_eq!(cache.get(&key(0xcd)), None);
    }

    #[test]
    fn a_cache_that_cannot_be_written_still_answers_this_process() {
        let dir = tempfile::tempdir().unwrap();
        let blocked = dir.path().join("a file, not a directory");
        std::fs::write(&blocked, "x").unwrap();
        let cache = CompletionCache::new(&blocked);
        cache.put(&key(1), &completion("kept in memory"));
        assert_eq!(cache.get(&key(1)), Some(completion("kept in memory")));
    }
}
