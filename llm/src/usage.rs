//! Per-purpose accounting of model use.

use bus_schema::PurposeUsage;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

/// Running totals per purpose, shared by every call of one client (and, for a scoped accounting, added to
/// its parent's too).
#[derive(Debug, Default)]
pub struct Accounting {
    totals: Mutex<BTreeMap<&'static str, PurposeUsage>>,
    parent: Option<Arc<Accounting>>,
}

/// How the answer a caller asked for was served, beyond the calls it took.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Served {
    /// A new answer was asked for.
    Asked,
    /// The first answer was unusable and was asked again.
    Reasked,
    /// The answer stayed unusable: the caller falls back.
    FellBack,
}

impl Accounting {
    /// A fresh accounting whose counts also go to `parent` (for a caller that needs the use of one task of
    /// its own while the process's totals stay whole).
    pub fn child_of(parent: Arc<Accounting>) -> Self {
        Self { totals: Mutex::default(), parent: Some(parent) }
    }

    fn with_entry(&self, purpose: &'static str, f: impl Fn(&mut PurposeUsage)) {
        {
            let mut totals = self.totals.lock().unwrap_or_else(|e| e.into_inner());
            let entry =
                totals.entry(purpose).or_insert_with(|| PurposeUsage { purpose: purpose.into(), ..Default::default() });
            f(entry);
        }
        if let Some(parent) = &self.parent {
            parent.with_entry(purpose, f);
        }
    }

    /// Adds one call.
    pub fn record(&self, purpose: &'static str, prompt: u64, completion: u64, millis: u64) {
        self.with_entry(purpose, |entry| {
            entry.calls += 1;
            entry.prompt_tokens += prompt;
            entry.completion_tokens += completion;
            entry.millis += millis;
        });
    }

    /// Counts how an answer was served: asked for, re-asked, or given up on.
    pub fn served(&self, purpose: &'static str, how: Served) {
        self.with_entry(purpose, |entry| match how {
            Served::Asked => entry.asks += 1,
            Served::Reasked => entry.reasked += 1,
            Served::FellBack => entry.fell_back += 1,
        });
    }

    /// Totals since the accounting was made, one entry per purpose used.
    pub fn snapshot(&self) -> Vec<PurposeUsage> {
        self.totals.lock().unwrap_or_else(|e| e.into_inner()).values().cloned().collect()
    }
}

/// What was used between two snapshots (purposes with no new calls or asks are left out).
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
                asks: a.asks - b.map_or(0, |b| b.asks),
                reasked: a.reasked - b.map_or(0, |b| b.reasked),
                fell_back: a.fell_back - b.map_or(0, |b| b.fell_back),
            };
            (d.calls > 0 || d.asks > 0 || d.fell_back > 0).then_some(d)
        })
        .collect()
}
