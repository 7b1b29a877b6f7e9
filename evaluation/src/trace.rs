//! Reading `trace.jsonl`: the fields evaluation needs from the GM's records, read strictly enough that a
//! malformed line is an error naming its file and line, loosely enough that new fields do not break it.

use crate::error::EvalError;
use bus_schema::PurposeUsage;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// One line of `trace.jsonl` (one participant, one step), as written by the GM.
#[derive(Debug, Clone, Deserialize)]
pub struct Record {
    /// The run id.
    pub run: String,
    /// The step, 1-based.
    pub step: u32,
    /// The participant.
    pub agent: String,
    /// Its kind (`d2a`, `npc`, `react`, ...).
    pub kind: String,
    /// Simulated start, e.g. `09:00 AM`.
    pub start: String,
    /// Simulated end.
    pub end: String,
    /// What the participant did.
    pub action: String,
    /// The GM's resolution.
    #[serde(default)]
    pub outcome: String,
    /// The action could not be carried out.
    #[serde(default)]
    pub failed: bool,
    /// The participant missed the step.
    #[serde(default)]
    pub absent: bool,
    /// Desire values after the step (desire-driven roles).
    #[serde(default)]
    pub desires: Option<BTreeMap<String, i32>>,
    /// Expected desire values.
    #[serde(default)]
    pub expected: Option<BTreeMap<String, f64>>,
    /// Dissatisfaction after the step.
    #[serde(default)]
    pub dissatisfaction: Option<f64>,
    /// Shortfall per dimension after the step.
    #[serde(default)]
    pub dissatisfaction_by_dimension: Option<BTreeMap<String, f64>>,
    /// Step 1 only: the initial values.
    #[serde(default)]
    pub initial_desires: Option<BTreeMap<String, i32>>,
    /// Step 1 only: delta^0.
    #[serde(default)]
    pub initial_dissatisfaction: Option<f64>,
    /// Language-model use of this participant in this step.
    #[serde(default)]
    pub llm: Usage,
    /// The GM's language-model use resolving this participant's action (absent in traces of older builds).
    #[serde(default)]
    pub gm: Usage,
}

/// The `llm` field of a record.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct Usage {
    /// Per purpose.
    #[serde(default)]
    pub by_purpose: BTreeMap<String, PurposeUsage>,
}

/// Reads a whole trace; the first malformed line is an error naming `path` and the line.
pub fn read(path: &Path) -> Result<Vec<Record>, EvalError> {
    let text = std::fs::read_to_string(path).map_err(EvalError::io(path))?;
    parse(path, &text)
}

/// Parses trace text (`path` only names it in errors). Blank lines are skipped.
pub fn parse(path: &Path, text: &str) -> Result<Vec<Record>, EvalError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| EvalError::TraceLine {
                path: path.to_owned(),
                line: i + 1,
                message: e.to_string(),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_malformed_line_names_file_and_line() {
        let good = r#"{"run":"r","step":1,"agent":"Alice","kind":"d2a","start":"09:00 AM","end":"09:20 AM","action":"eat","llm":{}}"#;
        let text = format!("{good}\n{{\"run\": 3}}\n");
        let err = parse(Path::new("runs/x/trace.jsonl"), &text).unwrap_err().to_string();
        assert!(err.starts_with("runs/x/trace.jsonl:2: not a trace record"), "{err}");
        assert_eq!(parse(Path::new("t"), &format!("{good}\n\n{good}\n")).unwrap().len(), 2);
    }
}
