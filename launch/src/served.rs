//! How well the model served a run, from its trace: per purpose, how many answers were asked for, how many
//! had to be re-asked and how many stayed unusable (the caller fell back on a stock answer). `d2a run`
//! prints it at the end ("GM: 9 of 9 resolutions fell back") and keeps it in meta.json, so every user
//! sees whether the outcomes are the model's or the fallbacks', whatever the model.

use bus_schema::PurposeUsage;
use evaluation::trace::Record;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::Path;

/// The served counts of one run: the GM's, and each participant's (in the trace's order).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ServedCounts {
    /// The GM's use, per purpose (summed over every resolution).
    pub gm: BTreeMap<String, PurposeUsage>,
    /// Each participant's own use, per purpose.
    pub agents: Vec<(String, BTreeMap<String, PurposeUsage>)>,
}

impl ServedCounts {
    /// Sums the trace's records.
    pub fn from_records(records: &[Record]) -> Self {
        let mut out = Self::default();
        for r in records {
            add_all(&mut out.gm, &r.gm.by_purpose);
            let at = match out.agents.iter().position(|(name, _)| *name == r.agent) {
                Some(at) => at,
                None => {
                    out.agents.push((r.agent.clone(), BTreeMap::new()));
                    out.agents.len() - 1
                }
            };
            add_all(&mut out.agents[at].1, &r.llm.by_purpose);
        }
        out
    }

    /// One line for the GM's resolutions, then one per participant's purpose that had a re-ask or a
    /// fallback (a clean participant gets none).
    pub fn lines(&self) -> Vec<String> {
        let mut lines = Vec::new();
        if let Some(r) = self.gm.get("resolve").filter(|r| r.asks > 0) {
            lines.push(format!("GM: {} of {} resolutions fell back ({} re-asked)", r.fell_back, r.asks, r.reasked));
        }
        for (purpose, u) in self.gm.iter().filter(|(p, u)| p.as_str() != "resolve" && troubled(u)) {
            lines.push(format!("GM: {}", counts(purpose, u)));
        }
        let before = lines.len();
        for (agent, usage) in &self.agents {
            for (purpose, u) in usage.iter().filter(|(_, u)| troubled(u)) {
                lines.push(format!("{agent}: {}", counts(purpose, u)));
            }
        }
        if lines.len() == before && self.agents.iter().any(|(_, u)| !u.is_empty()) {
            lines.push("participants: every answer usable at the first ask".into());
        }
        lines
    }

    /// The counts as meta.json keeps them: `{"gm": {purpose: counts}, "participants": {name: {purpose:
    /// counts}}}`, each counts `{"asks", "reasked", "fell_back"}`.
    pub fn to_json(&self) -> Value {
        let table = |usage: &BTreeMap<String, PurposeUsage>| -> Value {
            usage
                .iter()
                .filter(|(_, u)| u.asks > 0 || u.fell_back > 0)
                .map(|(p, u)| (p.clone(), json!({"asks": u.asks, "reasked": u.reasked, "fell_back": u.fell_back})))
                .collect::<serde_json::Map<_, _>>()
                .into()
        };
        let participants: serde_json::Map<String, Value> =
            self.agents.iter().map(|(name, usage)| (name.clone(), table(usage))).collect();
        json!({"gm": table(&self.gm), "participants": participants})
    }
}

fn add_all(into: &mut BTreeMap<String, PurposeUsage>, from: &BTreeMap<String, PurposeUsage>) {
    for (purpose, u) in from {
        into.entry(purpose.clone())
            .or_insert_with(|| PurposeUsage { purpose: purpose.clone(), ..Default::default() })
            .add(u);
    }
}

fn troubled(u: &PurposeUsage) -> bool {
    u.reasked > 0 || u.fell_back > 0
}

fn counts(purpose: &str, u: &PurposeUsage) -> String {
    format!("{purpose} {} of {} re-asked, {} fell back", u.reasked, u.asks, u.fell_back)
}

/// At the end of a run: adds the trace's served counts to the run's metadata as `served`, and prints their
/// lines on stderr when `print`. A trace that cannot be read adds nothing (the run's own end says why).
pub fn report(trace: &Path, mut meta: Value, print: bool) -> Value {
    match evaluation::trace::read(trace) {
        Ok(records) => {
            let counts = ServedCounts::from_records(&records);
            if print {
                crate::say!("how the model served this run:");
                for line in counts.lines() {
                    crate::say!("  {line}");
                }
            }
            meta["served"] = counts.to_json();
        }
        Err(e) => tracing::warn!(error = %e, "no served counts: the trace cannot be read"),
    }
    meta
}

#[cfg(test)]
mod tests {
    use super::*;

    fn records(text: &str) -> Vec<Record> {
        evaluation::trace::parse(Path::new("trace.jsonl"), text).unwrap()
    }

    fn line(agent: &str, llm: &str, gm: &str) -> String {
        format!(
            r#"{{"run":"r","step":1,"agent":"{agent}","kind":"d2a","start":"09:00 AM","end":"09:20 AM","action":"a","llm":{{"by_purpose":{llm}}},"gm":{{"by_purpose":{gm}}}}}"#
        )
    }

    #[test]
    fn counts_sum_over_steps_and_name_only_troubled_purposes() {
        let resolve = |reasked, fell| {
            format!(
                r#"{{"resolve":{{"purpose":"resolve","calls":2,"prompt_tokens":1,"completion_tokens":1,"millis":1,"asks":1,"reasked":{reasked},"fell_back":{fell}}}}}"#
            )
        };
        let proposal = |reasked| {
            format!(
                r#"{{"proposal":{{"purpose":"proposal","calls":1,"prompt_tokens":1,"completion_tokens":1,"millis":1,"asks":1,"reasked":{reasked},"fell_back":0}},"select":{{"purpose":"select","calls":1,"prompt_tokens":1,"completion_tokens":1,"millis":1,"asks":1}}}}"#
            )
        };
        let text = [
            line("Alice", &proposal(1), &resolve(1, 1)),
            line("Bob", "{}", &resolve(1, 0)),
            line("Alice", &proposal(0), &resolve(0, 0)),
        ]
        .join("\n");
        let c = ServedCounts::from_records(&records(&text));
        assert_eq!(
            c.lines(),
            ["GM: 1 of 3 resolutions fell back (2 re-asked)", "Alice: proposal 1 of 2 re-asked, 0 fell back"]
        );
        let j = c.to_json();
        assert_eq!(j["gm"]["resolve"], json!({"asks": 3, "reasked": 2, "fell_back": 1}));
        assert_eq!(j["participants"]["Alice"]["select"], json!({"asks": 2, "reasked": 0, "fell_back": 0}));
        assert_eq!(j["participants"]["Bob"], json!({}));
    }

    #[test]
    fn a_trace_of_an_older_build_reads_with_no_counts() {
        let old = r#"{"run":"r","step":1,"agent":"Bob","kind":"npc","start":"09:00 AM","end":"09:20 AM","action":"a","llm":{"by_purpose":{"npc-act":{"purpose":"npc-act","calls":1,"prompt_tokens":1,"completion_tokens":1,"millis":1}}}}"#;
        let c = ServedCounts::from_records(&records(old));
        assert_eq!(c.agents[0].1["npc-act"].calls, 1);
        assert!(c.gm.is_empty());
        assert_eq!(c.to_json()["participants"]["Bob"], json!({}));
    }
}
