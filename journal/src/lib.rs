//! Append-only journals of checksummed, versioned records.
//!
//! A process that must survive `SIGKILL` writes what it needs here at each step boundary and replays it on
//! start. Each record is one frame: the magic `D2J2`, the record format version (u16 LE, the record type's
//! [`Record::FORMAT`]), the payload length (u32 LE), the CRC-32 of version and payload (u32 LE), then the
//! payload (bincode 2 through serde). Frames of the first layout (`D2J1`, no version field) are read as
//! format 1. Every append is fsynced before it returns, so a record that was acknowledged survives a crash.
//!
//! On open, damage that no intact frame follows is a torn tail (a crash mid-write): it is cut off and
//! reported, never trusted. Anything else is refused with the file left untouched: an intact record of
//! another format version (a journal of another build), an intact record that does not decode, or damage
//! followed by intact records (corruption in the middle, which cutting would turn into silent data loss).

use serde::{de::DeserializeOwned, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 4] = b"D2J2";
const HEADER: usize = 14;
const LEGACY_MAGIC: &[u8; 4] = b"D2J1";
const LEGACY_HEADER: usize = 12;

/// Largest record accepted; a length field above it marks a corrupt frame.
pub const MAX_RECORD_BYTES: usize = 64 << 20;

/// A type that can be journaled. Its format version is written into every frame, so a build whose record
/// type changed shape refuses an old journal with a clear error instead of misreading (or cutting) it.
pub trait Record: Serialize + DeserializeOwned {
    /// The record format version: bump it whenever the type changes shape (1 for types first journaled in
    /// the unversioned layout).
    const FORMAT: u16;
}

/// Syncs a directory, so that a file created or renamed in it survives a crash (on Linux the new entry
/// is durable only once its directory is synced).
pub fn sync_dir(dir: &Path) -> std::io::Result<()> {
    File::open(dir)?.sync_all()
}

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
    /// An intact record is of another format version than this build reads: the journal was written by
    /// another build. The file is left as it is.
    #[error(
        "journal {path}: the record at byte {offset} is of format {found}, this build reads format {expected}; \
             use the build that wrote it, or start a new run"
    )]
    Format {
        /// The journal file.
        path: PathBuf,
        /// Where the record starts.
        offset: usize,
        /// The format version in the frame.
        found: u16,
        /// The format version this build reads.
        expected: u16,
    },
    /// A record in the journal is damaged or does not decode, and is not a torn tail (intact records follow
    /// it, or its checksum is right): cutting it would lose data, so the journal is refused, untouched.
    #[error("journal {path}: {reason}; the file was left untouched")]
    Corrupt {
        /// The journal file.
        path: PathBuf,
        /// What is wrong, with the byte offset.
        reason: String,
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

impl<T: Record> Journal<T> {
    /// Opens (or creates) the journal at `path` and returns every intact record, oldest first.
    /// A torn tail is truncated away and described in the [`Recovery`]; any other damage, and a record of
    /// another format, is an error with the file untouched.
    pub fn open(path: impl AsRef<Path>) -> Result<(Self, Vec<T>, Recovery), JournalError> {
        let path = path.as_ref().to_owned();
        let io = |source| JournalError::Io { path: path.clone(), source };
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).map(Path::to_owned);
        if let Some(dir) = &dir {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let existed = path.exists();
        let mut file = OpenOptions::new().read(true).append(true).create(true).open(&path).map_err(io)?;
        if !existed {
            if let Some(dir) = &dir {
                sync_dir(dir).map_err(io)?;
            }
        }
        // Held until this journal is dropped or the process dies, whatever way it dies.
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => return Err(JournalError::Busy { path }),
            Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
        }
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(io)?;
        let (records, good, reason) = scan::<T>(&bytes).map_err(|e| e.into_error(&path))?;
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

/// Reads the first record of the journal at `path` without locking or changing the file (for a launcher
/// that checks what run a directory holds before starting anything). None when the file is absent or empty.
pub fn read_first<T: Record>(path: &Path) -> Result<Option<T>, JournalError> {
    let io = |source| JournalError::Io { path: path.to_owned(), source };
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io(e)),
    };
    match next_frame(&bytes, 0) {
        Frame::End => Ok(None),
        Frame::Intact { format, payload, .. } => {
            decode_record::<T>(format, payload, 0).map(Some).map_err(|e| e.into_error(path))
        }
        Frame::Damaged(reason) => Err(JournalError::Corrupt { path: path.to_owned(), reason }),
    }
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
}

/// The decoding side of [`config`], bounded by [`MAX_RECORD_BYTES`]: without a limit bincode allocates
/// whatever length a record's string or list claims before reading it, so one intact frame claiming a
/// terabyte aborted the process (found by fuzzing); with it such a claim is an error.
fn decode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_RECORD_BYTES>()
}

/// Encodes one record as a frame.
fn frame<T: Record>(record: &T) -> Result<Vec<u8>, String> {
    let payload = bincode::serde::encode_to_vec(record, config()).map_err(|e| e.to_string())?;
    if payload.len() > MAX_RECORD_BYTES {
        return Err(format!("{} bytes is over the {MAX_RECORD_BYTES}-byte limit", payload.len()));
    }
    let mut out = Vec::with_capacity(HEADER + payload.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&T::FORMAT.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&checksum(T::FORMAT, &payload).to_le_bytes());
    out.extend_from_slice(&payload);
    Ok(out)
}

fn checksum(format: u16, payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&format.to_le_bytes());
    h.update(payload);
    h.finalize()
}

/// One frame read at an offset.
enum Frame<'a> {
    /// No bytes left.
    End,
    /// A frame whose marker, length and checksum are right.
    Intact { format: u16, payload: &'a [u8], len: usize },
    /// Not an intact frame: why.
    Damaged(String),
}

fn next_frame(bytes: &[u8], at: usize) -> Frame<'_> {
    let rest = &bytes[at..];
    if rest.is_empty() {
        return Frame::End;
    }
    let (legacy, header) = match rest.get(..4) {
        Some(m) if m == MAGIC => (false, HEADER),
        Some(m) if m == LEGACY_MAGIC => (true, LEGACY_HEADER),
        Some(_) => return Frame::Damaged(format!("no frame marker at byte {at}")),
        None => return Frame::Damaged(format!("torn frame header at byte {at}")),
    };
    if rest.len() < header {
        return Frame::Damaged(format!("torn frame header at byte {at}"));
    }
    let word = |i: usize| u32::from_le_bytes(rest[i..i + 4].try_into().expect("4 bytes"));
    let (format, len, crc) = if legacy {
        (1, word(4) as usize, word(8))
    } else {
        (u16::from_le_bytes([rest[4], rest[5]]), word(6) as usize, word(10))
    };
    if len > MAX_RECORD_BYTES {
        return Frame::Damaged(format!("impossible record length {len} at byte {at}"));
    }
    let Some(payload) = rest.get(header..header + len) else {
        return Frame::Damaged(format!("torn record at byte {at}: {len} bytes announced"));
    };
    let sound = if legacy { crc32fast::hash(payload) == crc } else { checksum(format, payload) == crc };
    if !sound {
        return Frame::Damaged(format!("checksum mismatch at byte {at}"));
    }
    Frame::Intact { format, payload, len: header + len }
}

/// Why scanning stopped with a refusal (the path is added by the caller).
enum ScanError {
    Format { offset: usize, found: u16, expected: u16 },
    Corrupt(String),
}

impl ScanError {
    fn into_error(self, path: &Path) -> JournalError {
        match self {
            Self::Format { offset, found, expected } => {
                JournalError::Format { path: path.to_owned(), offset, found, expected }
            }
            Self::Corrupt(reason) => JournalError::Corrupt { path: path.to_owned(), reason },
        }
    }
}

fn decode_record<T: Record>(format: u16, payload: &[u8], at: usize) -> Result<T, ScanError> {
    if format != T::FORMAT {
        return Err(ScanError::Format { offset: at, found: format, expected: T::FORMAT });
    }
    match bincode::serde::decode_from_slice::<T, _>(payload, decode_config()) {
        Ok((record, used)) if used == payload.len() => Ok(record),
        Ok(_) => Err(ScanError::Corrupt(format!("the record at byte {at} has trailing bytes"))),
        Err(e) => Err(ScanError::Corrupt(format!("the record at byte {at} does not decode: {e}"))),
    }
}

/// Whether an intact frame starts anywhere in `bytes` after `from` (then damage before it is not a tail).
fn intact_frame_after(bytes: &[u8], from: usize) -> Option<usize> {
    (from + 1..bytes.len()).find(|&i| {
        (bytes[i..].starts_with(MAGIC) || bytes[i..].starts_with(LEGACY_MAGIC))
            && matches!(next_frame(bytes, i), Frame::Intact { .. })
    })
}

/// Reads every frame: (records, bytes that are good, why the torn tail after them is not), or a refusal.
fn scan<T: Record>(bytes: &[u8]) -> Result<(Vec<T>, usize, Option<String>), ScanError> {
    let mut records = Vec::new();
    let mut at = 0;
    loop {
        match next_frame(bytes, at) {
            Frame::End => return Ok((records, at, None)),
            Frame::Intact { format, payload, len } => {
                records.push(decode_record::<T>(format, payload, at)?);
                at += len;
            }
            Frame::Damaged(reason) => {
                if let Some(next) = intact_frame_after(bytes, at) {
                    return Err(ScanError::Corrupt(format!("{reason}, but an intact record follows at byte {next}")));
                }
                return Ok((records, at, Some(reason)));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct Text(String);
    impl Record for Text {
        const FORMAT: u16 = 3;
    }

    fn text(s: &str) -> Text {
        Text(s.into())
    }

    #[test]
    fn frames_round_trip_through_scan() {
        let mut bytes = frame(&text("one")).unwrap();
        bytes.extend(frame(&text("two")).unwrap());
        let (records, good, reason) = scan::<Text>(&bytes).ok().unwrap();
        assert_eq!((records, good, reason), (vec![text("one"), text("two")], bytes.len(), None));
    }

    /// An intact frame (right checksum) whose record claims a string of about 7 TB: refused as corrupt,
    /// where it used to abort the process trying to allocate it.
    #[test]
    fn a_record_claiming_a_huge_length_is_refused_not_allocated() {
        let mut payload = vec![253]; // bincode varint: a u64 follows
        payload.extend(7_000_000_000_000u64.to_le_bytes());
        payload.extend(b"abc");
        let mut bytes = MAGIC.to_vec();
        bytes.extend(Text::FORMAT.to_le_bytes());
        bytes.extend((payload.len() as u32).to_le_bytes());
        bytes.extend(checksum(Text::FORMAT, &payload).to_le_bytes());
        bytes.extend(&payload);
        assert!(matches!(next_frame(&bytes, 0), Frame::Intact { .. }), "the frame itself is sound");
        match scan::<Text>(&bytes) {
            Err(ScanError::Corrupt(reason)) => assert!(reason.contains("does not decode"), "{reason}"),
            _ => panic!("a record claiming 7 TB must be refused as corrupt"),
        }
    }

    #[test]
    fn legacy_frames_read_as_format_one() {
        #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
        struct Old(String);
        impl Record for Old {
            const FORMAT: u16 = 1;
        }
        let payload = bincode::serde::encode_to_vec(Old("x".into()), config()).unwrap();
        let mut bytes = LEGACY_MAGIC.to_vec();
        bytes.extend((payload.len() as u32).to_le_bytes());
        bytes.extend(crc32fast::hash(&payload).to_le_bytes());
        bytes.extend(&payload);
        let (records, _, _) = scan::<Old>(&bytes).ok().unwrap();
        assert_eq!(records, vec![Old("x".into())]);
        assert!(matches!(scan::<Text>(&bytes), Err(ScanError::Format { found: 1, expected: 3, .. })));
    }
}
