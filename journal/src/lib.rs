//! Append-only journals of checksummed records.
//!
//! A process that must survive `SIGKILL` writes what it needs here at each step boundary and replays it on
//! start. Each record is one frame: the magic `D2J1`, the payload length (u32 LE), the CRC-32 of the payload
//! (u32 LE), then the payload (bincode 2 through serde). Every append is fsynced before it returns, so a record
//! that was acknowledged survives a crash. On open, frames are read until the first one that is incomplete
//! (a torn write) or fails its check (corruption); that frame and everything after it are cut off and
//! reported, never trusted.

use serde::{de::DeserializeOwned, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 4] = b"D2J1";
const HEADER: usize = 12;

/// Largest record accepted; a length field above it marks a corrupt frame.
pub const MAX_RECORD_BYTES: usize = 64 << 20;

/// What can go wrong with a journal.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    /// The file could not be read, written or synced (a full disk shows up here).
    #[error("journal {path}: {source}")]
    Io {
        /// The journal file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Another process has the journal open: two writers would interleave their records, so the second is
    /// refused (a second GM on the same run directory, or an agent started twice on one state directory).
    #[error("journal {path} is in use by another process (is this participant already running?); stop it first")]
    Busy {
        /// The journal file.
        path: PathBuf,
    },
    /// A record could not be encoded, or is too big to frame.
    #[error("journal {path}: cannot write a record: {reason}")]
    Encode {
        /// The journal file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// What opening found beyond the intact records.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recovery {
    /// Bytes cut off the end (0 when the file was intact).
    pub cut_bytes: u64,
    /// Why they were cut: a torn frame or a failed check, with the byte offset.
    pub reason: Option<String>,
}

/// An open journal of records of type `T`, positioned for appending.
pub struct Journal<T> {
    path: PathBuf,
    file: File,
    _records: PhantomData<fn(T)>,
}

impl<T: Serialize + DeserializeOwned> Journal<T> {
    /// Opens (or creates) the journal at `path` and returns every intact record, oldest first.
    /// A torn or corrupt tail is truncated away and described in the [`Recovery`].
    pub fn open(path: impl AsRef<Path>) -> Result<(Self, Vec<T>, Recovery), JournalError> {
        let path = path.as_ref().to_owned();
        let io = |source| JournalError::Io { path: path.clone(), source };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut file = OpenOptions::new().read(true).append(true).create(true).open(&path).map_err(io)?;
        // Held until this journal is dropped or the process dies, whatever way it dies.
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => return Err(JournalError::Busy { path }),
            Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
        }
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(io)?;
        let (records, good, reason) = scan::<T>(&bytes);
        let recovery = Recovery { cut_bytes: (bytes.len() - good) as u64, reason };
        if recovery.cut_bytes > 0 {
            tracing::warn!(path = %path.display(), cut = recovery.cut_bytes, reason = ?recovery.reason,
                           kept = records.len(), "cutting off the journal's damaged tail");
            file.set_len(good as u64).map_err(io)?;
            file.sync_all().map_err(io)?;
        }
        Ok((Self { path, file, _records: PhantomData }, records, recovery))
    }

    /// Appends one record and syncs it to disk before returning.
    pub fn append(&mut self, record: &T) -> Result<(), JournalError> {
        let frame = frame(record).map_err(|reason| JournalError::Encode { path: self.path.clone(), reason })?;
        let io = |source| JournalError::Io { path: self.path.clone(), source };
        self.file.write_all(&frame).map_err(io)?;
        self.file.sync_data().map_err(io)
    }

    /// The journal's file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
}

/// Encodes one record as a frame.
fn frame<T: Serialize>(record: &T) -> Result<Vec<u8>, String> {
    let payload = bincode::serde::encode_to_vec(record, config()).map_err(|e| e.to_string())?;
    if payload.len() > MAX_RECORD_BYTES {
        return Err(format!("{} bytes is over the {MAX_RECORD_BYTES}-byte limit", payload.len()));
    }
    let mut out = Vec::with_capacity(HEADER + payload.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    out.extend_from_slice(&payload);
    Ok(out)
}

/// Reads frames until the end or the first bad one: (records, bytes that are good, why the rest is not).
fn scan<T: DeserializeOwned>(bytes: &[u8]) -> (Vec<T>, usize, Option<String>) {
    let mut records = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        let rest = &bytes[at..];
        if rest.len() < HEADER {
            return (records, at, Some(format!("torn frame header at byte {at}")));
        }
        if &rest[..4] != MAGIC {
            return (records, at, Some(format!("no frame marker at byte {at}")));
        }
        let len = u32::from_le_bytes(rest[4..8].try_into().expect("4 bytes")) as usize;
        let crc = u32::from_le_bytes(rest[8..12].try_into().expect("4 bytes"));
        if len > MAX_RECORD_BYTES {
            return (records, at, Some(format!("impossible record length {len} at byte {at}")));
        }
        let Some(payload) = rest.get(HEADER..HEADER + len) else {
            return (records, at, Some(format!("torn record at byte {at}: {len} bytes announced")));
        };
        if crc32fast::hash(payload) != crc {
            return (records, at, Some(format!("checksum mismatch at byte {at}")));
        }
        match bincode::serde::decode_from_slice::<T, _>(payload, config()) {
            Ok((record, used)) if used == len => records.push(record),
            Ok(_) => return (records, at, Some(format!("record at byte {at} has trailing bytes"))),
            Err(e) => return (records, at, Some(format!("record at byte {at} does not decode: {e}"))),
        }
        at += HEADER + len;
    }
    (records, at, None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_through_scan() {
        let mut bytes = frame(&"one".to_string()).unwrap();
        bytes.extend(frame(&"two".to_string()).unwrap());
        let (records, good, reason) = scan::<String>(&bytes);
        assert_eq!((records, good, reason), (vec!["one".to_string(), "two".to_string()], bytes.len(), None));
    }
}
