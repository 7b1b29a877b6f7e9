//! Per-purpose accounting of model use.

use bus_schema::PurposeUsage;
use std::collections::BTreeMap;
use std::sync::Mutex;

/// Running totals per purpose, shared by every call of one client.
#[derive(Debug, Default)]
pub struct Accounting {
    totals: Mutex<BTreeMap<&'static str, PurposeUsage>>,
}

impl Accounting {
    /// Adds one call.
    pub fn record(&self, purpose: &'static str, prompt: u64, completion: u64, millis: u64) {
        let mut totals = self.totals.lock().unwrap_or_else(|e| e.into_inner());
        let entry =
            totals.entry(purpose).or_insert_with(|| PurposeUsage { purpose: purpose.into(), ..Default::default() });
        entry.calls += 1;
        entry.prompt_tokens += prompt;
        entry.completion_tokens += completion;
        entry.millis += millis;
    }

    /// Totals since the client was made, one entry per purpose used.
    pub fn snapshot(&self) -> Vec<PurposeUsage> {
        self.totals.lock().unwrap_or_else(|e| e.into_inner()).values().cloned().collect()
    }
}

/// What was used between two snapshots (purposes with no new calls are left out).
pub fn usage_delta(before: &[PurposeUsage], after: &[PurposeUsage]) -> Vec<PurposeUsage> {
    after
        .iter()
        .filter_map(|a| {
            let b = before.iter().find(|b| b.purpose == a.purpose);
            let d = PurposeUsage {
                purpose: a.purpose.clone(),
                calls: a.calls - b.map_or(0, |b| b.calls),
                prompt_tokens: a.prompt_tokens - b.map_or(0, |b| b.prompt_tokens),
                completion_tokens: a.completion_tokens - b.map_or(0, |b| b.completion_tokens),
                millis: a.millis - b.map_or(0, |b| b.millis),
            };
            (d.calls > 0).then_some(d)
        })
        .collect()
}
