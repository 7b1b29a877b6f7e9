//! The activity sequence in the paper's form (appendix examples): one line per step,
//! `[09:00 AM - 09:20 AM]: what the participant did`.

use crate::trace::Record;

/// What a failed action's line says of its failure.
pub const FAILED_MARK: &str = " (could not be done)";

/// One participant's sequence, one line per step in order, as the report shows it (failures marked).
pub fn sequence(records: &[&Record]) -> Vec<String> {
    records.iter().map(|r| line(r)).collect()
}

/// The sequence as the judge is shown it: the paper's sequences are the action texts alone, so a failed
/// action is marked only when `mark_failed` asks (otherwise the judge would penalise agents that name
/// things the place lacks, which the paper's judge never saw).
pub fn judged_sequence(records: &[&Record], mark_failed: bool) -> Vec<String> {
    records.iter().map(|r| judged_line(r, mark_failed)).collect()
}

/// One step's line: the time window, then the action (`(absent)` for a missed step; a failed action keeps
/// its text and says it could not be done).
pub fn line(r: &Record) -> String {
    judged_line(r, true)
}

/// One step's line, a failed action marked as such only with `mark_failed`.
pub fn judged_line(r: &Record, mark_failed: bool) -> String {
    let what = if r.absent {
        "(absent)".to_owned()
    } else if r.failed && mark_failed {
        format!("{}{FAILED_MARK}", one_line(&r.action))
    } else {
        one_line(&r.action)
    };
    format!("[{} - {}]: {}", r.start, r.end, what)
}

fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_follow_the_papers_form() {
        let r: Record = serde_json::from_value(serde_json::json!({
            "run": "r", "step": 1, "agent": "Alice", "kind": "d2a", "start": "09:00 AM", "end": "09:20 AM",
            "action": "Alice eats breakfast\nin the kitchen.", "llm": {}}))
        .unwrap();
        assert_eq!(line(&r), "[09:00 AM - 09:20 AM]: Alice eats breakfast in the kitchen.");
        let absent = Record { absent: true, ..r.clone() };
        assert_eq!(line(&absent), "[09:00 AM - 09:20 AM]: (absent)");
        let failed = Record { failed: true, ..r.clone() };
        assert_eq!(judged_line(&failed, false), line(&r), "the paper's form: the action text alone");
        assert_eq!(line(&failed), "[09:00 AM - 09:20 AM]: Alice eats breakfast in the kitchen. (could not be done)");
    }
}
