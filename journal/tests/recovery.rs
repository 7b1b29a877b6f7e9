//! Crash recovery of a journal file: torn tails are cut off, intact records kept, and the journal is
//! appendable again afterwards; damage in the middle and records of another format are refused with the
//! file untouched.

use journal::{Journal, JournalError, Record};
use proptest::prelude::*;
use serde::{Deserialize, Serialize};
use std::io::Write;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Step {
    step: u32,
    text: String,
}

impl Record for Step {
    const FORMAT: u16 = 1;
}

/// The same shape under another format version: what a later build would have written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct StepV9 {
    step: u32,
    text: String,
}

impl Record for StepV9 {
    const FORMAT: u16 = 9;
}

fn step(n: u32) -> Step {
    Step { step: n, text: format!("record number {n}") }
}

fn write(path: &std::path::Path, n: u32) -> u64 {
    let (mut j, existing, _) = Journal::<Step>::open(path).unwrap();
    assert!(existing.is_empty());
    for i in 0..n {
        j.append(&step(i)).unwrap();
    }
    std::fs::metadata(path).unwrap().len()
}

#[test]
fn intact_journal_replays_everything_and_appends_after_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sub/gm.journal");
    write(&path, 3);
    let (mut j, records, recovery) = Journal::<Step>::open(&path).unwrap();
    assert_eq!(records, vec![step(0), step(1), step(2)]);
    assert_eq!(recovery.cut_bytes, 0);
    j.append(&step(3)).unwrap();
    drop(j);
    let (_, records, _) = Journal::<Step>::open(&path).unwrap();
    assert_eq!(records.len(), 4);
}

#[test]
fn a_journal_open_elsewhere_is_refused_until_it_is_closed() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gm.journal");
    let (mut first, _, _) = Journal::<Step>::open(&path).unwrap();
    first.append(&step(0)).unwrap();
    let err = Journal::<Step>::open(&path).err().expect("a second writer is refused");
    assert!(matches!(err, journal::JournalError::Busy { .. }), "{err}");
    assert!(err.to_string().contains("in use by another process"), "{err}");
    first.append(&step(1)).unwrap();
    drop(first);
    let (_, records, _) = Journal::<Step>::open(&path).unwrap();
    assert_eq!(records, vec![step(0), step(1)], "the refused open wrote nothing");
}

#[test]
fn a_flipped_byte_in_the_middle_is_refused_and_the_file_left_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("j");
    write(&path, 3);
    let mut bytes = std::fs::read(&path).unwrap();
    let second = bytes.len() / 3 + 16; // inside the second record's payload
    bytes[second] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let err = Journal::<Step>::open(&path).err().expect("damage followed by intact records is refused");
    assert!(matches!(err, JournalError::Corrupt { .. }), "{err}");
    assert!(err.to_string().contains("checksum mismatch"), "{err}");
    assert_eq!(std::fs::read(&path).unwrap(), bytes, "nothing was cut");
}

#[test]
fn a_flipped_byte_in_the_last_record_is_a_torn_tail_and_cut() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("j");
    let len = write(&path, 3);
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 2;
    bytes[last] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let (_, records, recovery) = Journal::<Step>::open(&path).unwrap();
    assert_eq!(records, vec![step(0), step(1)]);
    assert!(recovery.reason.as_deref().unwrap().contains("checksum"), "{recovery:?}");
    assert_eq!(std::fs::metadata(&path).unwrap().len(), len - recovery.cut_bytes);
}

#[test]
fn a_record_of_an_unknown_format_version_is_refused_and_the_file_left_untouched() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("j");
    write(&path, 2);
    // A record a later build wrote (format 9), then one of ours after it: the file as an upgrade leaves it.
    let other = dir.path().join("later");
    let (mut later, _, _) = Journal::<StepV9>::open(&other).unwrap();
    later.append(&StepV9 { step: 2, text: "new".into() }).unwrap();
    drop(later);
    let mut bytes = std::fs::read(&path).unwrap();
    bytes.extend(std::fs::read(&other).unwrap());
    std::fs::write(&path, &bytes).unwrap();
    let err = Journal::<Step>::open(&path).err().expect("a record of another format is refused");
    assert!(matches!(err, JournalError::Format { found: 9, expected: 1, .. }), "{err}");
    assert_eq!(std::fs::read(&path).unwrap(), bytes, "the journal is byte-identical");
    let first = journal::read_first::<Step>(&path).unwrap();
    assert_eq!(first, Some(step(0)), "a read-only look at the first record works");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Cutting the file anywhere (a crash mid-write) keeps exactly the records wholly before the cut.
    #[test]
    fn a_torn_tail_keeps_exactly_the_whole_records(n in 1u32..6, cut_at in 0.0f64..1.0, garbage in proptest::collection::vec(any::<u8>(), 0..20)) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j");
        let full = write(&path, n);
        let frame_len = full / u64::from(n);
        let cut = (full as f64 * cut_at) as u64;
        let file = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        file.set_len(cut).unwrap();
        drop(file);
        let mut f = std::fs::OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(&garbage).unwrap();
        drop(f);
        let (mut j, records, _) = Journal::<Step>::open(&path).unwrap();
        let whole = (cut / frame_len) as u32;
        // Garbage after a whole-frame boundary can never pass the marker and checksum.
        prop_assert_eq!(records, (0..whole).map(step).collect::<Vec<_>>());
        j.append(&step(99)).unwrap();
        drop(j);
        let (_, again, recovery) = Journal::<Step>::open(&path).unwrap();
        prop_assert_eq!(again.len() as u32, whole + 1);
        prop_assert_eq!(recovery.cut_bytes, 0);
    }
}
