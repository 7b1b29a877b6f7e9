//! What a run directory already holds, read before `d2a run --run-id ID` starts anything: the GM journal's
//! start record (its seed, step count and scenario hash). A resume with another seed, scenario or step
//! count is refused with the directory untouched; a resume without `--seed` takes the journal's.
//!
//! The launcher links no GM logic, so it reads the record through a mirror of the GM's first record
//! variant (`gamemaster::state::GmRecord::Started`, always variant 0 of format 3); the resume tests fail if
//! the two drift apart.

use bus_schema::RunId;
use serde::Deserialize;
use std::path::Path;

/// The start of a run as its GM journaled it.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct RunStart {
    /// The run.
    pub run: RunId,
    /// Steps to simulate.
    pub steps: u32,
    /// The run seed.
    pub seed: u64,
    /// SHA-256 of the scenario file's text.
    pub scenario_sha256: String,
}

/// The GM journal's first record, as far as the launcher needs it.
#[derive(Debug, Deserialize)]
enum FirstRecord {
    Started(RunStart),
}

// Deserialising a struct variant from bincode reads its fields in order, as a newtype of a struct does.
impl serde::Serialize for FirstRecord {
    fn serialize<S: serde::Serializer>(&self, _: S) -> Result<S::Ok, S::Error> {
        Err(serde::ser::Error::custom("the launcher never writes the GM journal"))
    }
}

impl journal::Record for FirstRecord {
    const FORMAT: u16 = 3;
}

/// Why a run directory cannot be resumed as asked.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    /// The journal cannot be read (another build's format, damage, an I/O error).
    #[error(transparent)]
    Journal(#[from] journal::JournalError),
    /// The run exists with other parameters.
    #[error("run {run} exists with {what}; resuming it so would mix two runs (use another --run-id)")]
    Mismatch {
        /// The run.
        run: RunId,
        /// What differs.
        what: String,
    },
}

/// The start record of the GM journal in `run_dir`, if the run has begun.
pub fn existing_start(run_dir: &Path) -> Result<Option<RunStart>, ResumeError> {
    let path = run_dir.join("gm.journal");
    Ok(journal::read_first::<FirstRecord>(&path)?.map(|FirstRecord::Started(s)| s))
}

/// Checks a resume against the journal's start: the seed to use (the journal's when `seed` is None), or a
/// refusal naming what differs.
pub fn check_resume(start: &RunStart, seed: Option<u64>, steps: u32, scenario_text: &str) -> Result<u64, ResumeError> {
    let mismatch = |what: String| Err(ResumeError::Mismatch { run: start.run.clone(), what });
    if let Some(seed) = seed.filter(|s| *s != start.seed) {
        return mismatch(format!("seed {}, not {seed}", start.seed));
    }
    if steps != start.steps {
        return mismatch(format!("{} steps, not {steps} (pass --steps {})", start.steps, start.steps));
    }
    let hash = scenario::text_sha256(scenario_text);
    if hash != start.scenario_sha256 {
        return mismatch("another scenario (its text differs from this file's)".into());
    }
    Ok(start.seed)
}
