//! The activity sequence in the paper's form (appendix examples): one line per step,
//! `[09:00 AM - 09:20 AM]: what the participant did`.

use crate::trace::Record;

/// One participant's sequence, one line per step in order.
pub fn sequence(records: &[&Record]) -> Vec<String> {
    records.iter().map(|r| line(r)).collect()
}

/// One step's line: the time window, then the action (`(absent)` for a missed step; a failed action keeps
/// its text and says it could not be done).
pub fn line(r: &Record) -> String {
    let what = if r.absent {
        "(absent)".to_owned()
    } else if r.failed {
        format!("{} (could not be done)", one_line(&r.action))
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
    }
}
