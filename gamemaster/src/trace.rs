//! The run's trace: one JSON object per participant per step (`trace.jsonl`), appended at every step
//! boundary. It is derived from the GM's journal, which is synced: every start of the GM rewrites it from
//! the journal, so its lines need no sync of their own until the run ends.

use crate::error::GmError;
use bus_schema::{DesireReport, PurposeUsage, Reasoning, ValueUpdateRecord};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Language-model use of one record, summed over purposes and per purpose.
#[derive(Debug, Clone, Default, Serialize)]
pub struct UsageSummary {
    /// Calls made.
    pub calls: u64,
    /// Prompt tokens (or characters).
    pub prompt_tokens: u64,
    /// Completion tokens (or characters).
    pub completion_tokens: u64,
    /// Milliseconds waiting for the model.
    pub millis: u64,
    /// Answers asked for.
    pub asks: u64,
    /// Answers re-asked because the first was unusable.
    pub reasked: u64,
    /// Answers still unusable after the re-ask (the caller fell back).
    pub fell_back: u64,
    /// The same, per purpose.
    pub by_purpose: BTreeMap<String, PurposeUsage>,
}

impl UsageSummary {
    /// Sums per-purpose usage. The sums saturate: counters come from other processes, and an absurd one
    /// must not crash the GM (it would crash again on every replay of the journaled step).
    pub fn from_usage(usage: &[PurposeUsage]) -> Self {
        let mut total = PurposeUsage::default();
        let mut by_purpose = BTreeMap::new();
        for u in usage {
            total.add(u);
            by_purpose.insert(u.purpose.clone(), u.clone());
        }
        let PurposeUsage { calls, prompt_tokens, completion_tokens, millis, asks, reasked, fell_back, .. } = total;
        Self { calls, prompt_tokens, completion_tokens, millis, asks, reasked, fell_back, by_purpose }
    }
}

/// One line of `trace.jsonl`.
#[derive(Debug, Clone, Serialize)]
pub struct TraceRecord {
    /// The run id.
    pub run: String,
    /// The step, 1-based.
    pub step: u32,
    /// The participant.
    pub agent: String,
    /// `d2a` or `npc`.
    pub kind: String,
    /// Simulated start, e.g. `09:00 AM`.
    pub start: String,
    /// Simulated end.
    pub end: String,
    /// What the participant did.
    pub action: String,
    /// The GM's resolution.
    pub outcome: String,
    /// The action could not be carried out.
    pub failed: bool,
    /// The participant missed the step.
    pub absent: bool,
    /// What the participant perceived of the others at the start of the step.
    pub perceived: Vec<String>,
    /// Desire values after the step's outcome was settled (desire-driven agents).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub desires: Option<BTreeMap<String, i32>>,
    /// Expected desire values.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expected: Option<BTreeMap<String, f64>>,
    /// The paper's dissatisfaction of `desires`: sum of shortfalls, each in its bad direction.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dissatisfaction: Option<f64>,
    /// Shortfall per dimension.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dissatisfaction_by_dimension: Option<BTreeMap<String, f64>>,
    /// Desire values the action was chosen on (after the step's decay).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub desires_before: Option<BTreeMap<String, i32>>,
    /// The descriptions the action was chosen on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub descriptions: Option<BTreeMap<String, String>>,
    /// Step 1 only: the initial desire values, before any decay (the paper's delta^0 is their shortfall).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_desires: Option<BTreeMap<String, i32>>,
    /// Step 1 only: the dissatisfaction of the initial values (delta^0).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_dissatisfaction: Option<f64>,
    /// The activities the planner proposed, what it imagined after each, and which it chose.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub candidates: Option<Vec<CandidateTrace>>,
    /// How each desire was rated after this step's outcome: every rating, its reason, the check's answer
    /// and the reflection when the check said no.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub value_updates: Option<Vec<ValueUpdateRecord>>,
    /// Language-model use of this participant for this step.
    pub llm: UsageSummary,
    /// The GM's language-model use resolving this participant's action (its re-asks and fallbacks say
    /// whether the outcome is the model's or the GM's stock "goes ahead").
    pub gm: UsageSummary,
}

/// One proposed activity as the trace shows it.
#[derive(Debug, Clone, Serialize)]
pub struct CandidateTrace {
    /// The activity.
    pub activity: String,
    /// The imagined feeling per desire dimension after it (empty when nothing was imagined).
    pub imagined: BTreeMap<String, String>,
    /// Whether the planner chose it.
    pub chosen: bool,
}

impl TraceRecord {
    /// Fills the step-1 fields from the initial state the agent reported.
    pub fn set_initial(&mut self, initial: Option<&DesireReport>) {
        if let Some(r) = initial {
            self.initial_desires = Some(r.readings.iter().map(|d| (d.dimension.clone(), d.value)).collect());
            self.initial_dissatisfaction = Some(r.dissatisfaction);
        }
    }

    /// Fills the reasoning fields: this step's plan, and the value updates made when its outcome was settled.
    pub fn set_reasoning(&mut self, this_step: Option<&Reasoning>, settled_by: Option<&Reasoning>) {
        if let Some(plan) = this_step.and_then(|r| r.plan.as_ref()) {
            let chosen = plan.choice.map_or(0, |c| c as usize);
            self.candidates = Some(
                plan.candidates
                    .iter()
                    .enumerate()
                    .map(|(i, c)| CandidateTrace {
                        activity: c.activity.clone(),
                        imagined: c.imagined.iter().cloned().collect(),
                        chosen: plan.candidates.len() == 1 || i + 1 == chosen,
                    })
                    .collect(),
            );
        }
        if let Some(r) = settled_by.filter(|r| !r.updates.is_empty()) {
            self.value_updates = Some(r.updates.clone());
        }
    }

    /// Fills the desire fields from the state after settling (`settled`) and the one acted on.
    pub fn set_desires(&mut self, settled: Option<&DesireReport>, acted_on: Option<&DesireReport>) {
        if let Some(r) = settled {
            self.desires = Some(r.readings.iter().map(|d| (d.dimension.clone(), d.value)).collect());
            self.expected = Some(r.readings.iter().map(|d| (d.dimension.clone(), d.expected)).collect());
            self.dissatisfaction = Some(r.dissatisfaction);
            self.dissatisfaction_by_dimension = Some(
                r.readings
                    .iter()
                    .map(|d| {
                        let v = f64::from(d.value);
                        let gap = if d.lower_is_better { v - d.expected } else { d.expected - v };
                        (d.dimension.clone(), gap.max(0.0))
                    })
                    .collect(),
            );
        }
        if let Some(r) = acted_on {
            self.desires_before = Some(r.readings.iter().map(|d| (d.dimension.clone(), d.value)).collect());
            self.descriptions = Some(r.readings.iter().map(|d| (d.dimension.clone(), d.description.clone())).collect());
        }
    }
}

/// Appends records to `trace.jsonl`.
pub struct TraceWriter {
    path: PathBuf,
    file: File,
}

impl TraceWriter {
    /// Starts `dir/trace.jsonl` over with `records` (what the journal says is complete), replacing any file
    /// there atomically, and opens it for appending. The journal, not the trace, is the source of truth.
    pub fn open(dir: &Path, records: &[TraceRecord]) -> Result<Self, GmError> {
        let path = dir.join("trace.jsonl");
        let io = |source| GmError::Io { path: path.clone(), source };
        std::fs::create_dir_all(dir).map_err(io)?;
        let tmp = dir.join("trace.jsonl.tmp");
        let mut fresh = File::create(&tmp).map_err(io)?;
        fresh.write_all(&lines(records)).map_err(io)?;
        fresh.sync_all().map_err(io)?;
        std::fs::rename(&tmp, &path).map_err(io)?;
        // The rename is durable only once the directory is synced.
        journal::sync_dir(dir).map_err(io)?;
        let file = OpenOptions::new().append(true).open(&path).map_err(io)?;
        Ok(Self { path, file })
    }

    /// Where the trace is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the records of one step, without waiting for the disk: they are already in the synced
    /// journal, and every start of the GM rebuilds the trace from it ([`TraceWriter::open`]), so a sync
    /// here would only lengthen each step. [`TraceWriter::finish`] syncs the finished trace.
    pub fn append(&mut self, records: &[TraceRecord]) -> Result<(), GmError> {
        let io = |source| GmError::Io { path: self.path.clone(), source };
        self.file.write_all(&lines(records)).map_err(io)
    }

    /// Syncs the trace to disk at the end of the run: from then on it is what readers (reports, judges,
    /// comparisons) use, and no GM may start again on the run to rewrite it.
    pub fn finish(&mut self) -> Result<(), GmError> {
        self.file.sync_data().map_err(|source| GmError::Io { path: self.path.clone(), source })
    }
}

fn lines(records: &[TraceRecord]) -> Vec<u8> {
    let mut buf = Vec::new();
    for r in records {
        serde_json::to_writer(&mut buf, r).expect("trace records always serialise");
        buf.push(b'\n');
    }
    buf
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn usage_sums_saturate_instead_of_overflowing() {
        let huge = |purpose: &str| PurposeUsage {
            purpose: purpose.into(),
            calls: u64::MAX,
            prompt_tokens: u64::MAX,
            completion_tokens: u64::MAX,
            millis: u64::MAX,
            asks: u64::MAX,
            reasked: u64::MAX,
            fell_back: u64::MAX,
        };
        let s = UsageSummary::from_usage(&[huge("a"), huge("b")]);
        assert_eq!((s.calls, s.prompt_tokens, s.completion_tokens, s.millis), (u64::MAX, u64::MAX, u64::MAX, u64::MAX));
    }
}
