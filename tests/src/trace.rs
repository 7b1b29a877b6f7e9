//! What whole-system tests compare between a disturbed run and an undisturbed one of the same seed.

use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// (agent, step) -> the fields a disturbance must not change: action, outcome, failure, absence, desire
/// values before and after, and what the participant perceived. A record that appears twice fails the test
/// (a disturbance must not make the GM record a step again).
pub fn essentials(trace: &Path) -> BTreeMap<(String, u64), Value> {
    let text = std::fs::read_to_string(trace).unwrap_or_else(|e| panic!("{}: {e}", trace.display()));
    let mut out = BTreeMap::new();
    for line in text.lines() {
        let r: Value = serde_json::from_str(line).unwrap();
        let key = (r["agent"].as_str().unwrap().to_owned(), r["step"].as_u64().unwrap());
        let fields = serde_json::json!({
            "action": r["action"], "outcome": r["outcome"], "failed": r["failed"], "absent": r["absent"],
            "desires": r.get("desires"), "desires_before": r.get("desires_before"), "perceived": r["perceived"],
        });
        assert!(out.insert(key.clone(), fields).is_none(), "{key:?} appears twice in {}", trace.display());
    }
    out
}
