//! Language-model cost per purpose: calls, tokens and time, summed from the trace records' `llm` fields.

use crate::trace::Record;
use bus_schema::PurposeUsage;
use std::collections::BTreeMap;

/// Sums per purpose over `records` (saturating: counters come from other processes).
pub fn by_purpose<'a>(records: impl IntoIterator<Item = &'a Record>) -> BTreeMap<String, PurposeUsage> {
    let mut out: BTreeMap<String, PurposeUsage> = BTreeMap::new();
    for r in records {
        for (purpose, u) in &r.llm.by_purpose {
            out.entry(purpose.clone())
                .or_insert_with(|| PurposeUsage { purpose: purpose.clone(), ..Default::default() })
                .add(u);
        }
    }
    out
}

/// The sum of every purpose.
pub fn total(usage: &BTreeMap<String, PurposeUsage>) -> PurposeUsage {
    let mut t = PurposeUsage { purpose: "all".into(), ..Default::default() };
    for u in usage.values() {
        t.add(u);
    }
    t
}
