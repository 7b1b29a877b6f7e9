#![no_main]
//! The journal reader, on a real file: whatever the file holds, opening it returns records and cuts only a
//! torn tail, or refuses with the file left byte-identical; a reopened journal has nothing more to cut.
//!
//! The first input byte picks how the rest becomes a file: bit 0 clear, the bytes as they are; set, a list
//! of payloads (u16 LE length, then the bytes) wrapped in intact frames (bit 1: of another format version),
//! so the record decoder is reached; bit 2 then flips a byte in the middle, bit 3 cuts the last byte.
use bus_schema::{Action, Outcome, ParticipantName};
use journal::{Journal, Record};
use std::path::PathBuf;

/// Shaped like the GM's journal records (strings, numbers, enums, options, nested bus messages).
#[derive(Debug, serde::Serialize, serde::Deserialize)]
enum Rec {
    Started { run: String, steps: u32, seed: u64, scenario_sha256: String },
    Collected { step: u32, actions: Vec<Action>, absent: Vec<ParticipantName> },
    Left { name: ParticipantName, from_step: u32 },
    Resolved { step: u32, outcomes: Vec<Outcome>, notes: Vec<(String, Option<f64>)> },
}

impl Record for Rec {
    const FORMAT: u16 = 2;
}

fn file() -> PathBuf {
    std::env::temp_dir().join(format!("d2a-fuzz-journal-{}", std::process::id())).join("j.journal")
}

fn build(data: &[u8]) -> Vec<u8> {
    let Some((&mode, rest)) = data.split_first() else { return Vec::new() };
    if mode & 1 == 0 {
        return rest.to_vec();
    }
    let format = if mode & 2 == 0 { Rec::FORMAT } else { u16::from(mode) };
    let mut out = Vec::new();
    let mut at = rest;
    while at.len() >= 2 {
        let len = usize::from(u16::from_le_bytes([at[0], at[1]])).min(at.len() - 2);
        out.extend(d2a_fuzz::journal_frame(format, &at[2..2 + len]));
        at = &at[2 + len..];
    }
    if mode & 4 != 0 && !out.is_empty() {
        let middle = out.len() / 2;
        out[middle] ^= 0x55;
    }
    if mode & 8 != 0 {
        out.pop();
    }
    out
}

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let path = file();
    let bytes = build(data);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(&path, &bytes).unwrap();
    let first = journal::read_first::<Rec>(&path);
    match Journal::<Rec>::open(&path) {
        Ok((journal, records, recovery)) => {
            drop(journal);
            let now = std::fs::read(&path).unwrap();
            assert_eq!(now.len() as u64 + recovery.cut_bytes, bytes.len() as u64, "only a tail is cut");
            assert_eq!(now[..], bytes[..now.len()], "the kept part is unchanged");
            if let Some(record) = records.first() {
                assert!(first.is_ok(), "read_first refuses what open reads: {record:?}");
            }
            let (_, again, recovery) = Journal::<Rec>::open(&path).expect("a recovered journal reopens");
            assert_eq!((again.len(), recovery.cut_bytes), (records.len(), 0), "recovery is done once");
        }
        Err(_) => assert_eq!(std::fs::read(&path).unwrap(), bytes, "a refused journal is left untouched"),
    }
    let _ = std::fs::remove_file(&path);
});
