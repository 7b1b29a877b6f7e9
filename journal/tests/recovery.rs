//! Crash recovery of a journal file: torn tails and corrupt records are cut off, intact ones kept, and the
//! journal is appendable again afterwards.

use journal::Journal;
use proptest::prelude::*;
use serde::{Deserialize, Serialize};
use std::io::Write;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Step {
    step: u32,
    text: String,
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
fn a_flipped_byte_cuts_that_record_and_everything_after() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("j");
    let len = write(&path, 3);
    let mut bytes = std::fs::read(&path).unwrap();
    let second = bytes.len() / 3 + 14; // inside the second record's payload
    bytes[second] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let (_, records, recovery) = Journal::<Step>::open(&path).unwrap();
    assert_eq!(records, vec![step(0)]);
    assert!(recovery.reason.as_deref().unwrap().contains("checksum"), "{recovery:?}");
    assert_eq!(std::fs::metadata(&path).unwrap().len(), len - recovery.cut_bytes);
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
