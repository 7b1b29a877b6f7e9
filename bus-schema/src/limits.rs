//! Length limits of every text field and range checks of every number a participant sends, and the one
//! place that applies them. Without `--secure` these guard against mistakes and buggy participants: an
//! oversized action would overflow the GM's resolution prompt, a NaN or out-of-range desire would corrupt
//! the trace, a list of thousands of entries would slow every later step.

use crate::messages::{Action, AgentState, DesireReport, JoinRequest, PurposeUsage, Reasoning};

/// Longest action text, in characters: a longer one is truncated (and the GM's log says so). Long enough
/// for any sentence a model writes for a 20-minute activity, short enough to keep a resolution prompt small.
pub const MAX_ACTION_CHARS: usize = 1_000;

/// Longest free text of any other field (an outcome, a perception, a description, a reason, a reflection).
pub const MAX_TEXT_CHARS: usize = 4_000;

/// Longest label (a desire dimension, a purpose, a phase).
pub const MAX_LABEL_CHARS: usize = 100;

/// Most entries of any list a participant sends (desire readings, candidates, usage purposes).
pub const MAX_ITEMS: usize = 64;

/// The range of every desire value (the paper's 0..=10 scale).
pub const DESIRE_VALUES: std::ops::RangeInclusive<i32> = 0..=10;

/// Cuts `text` to at most `max` characters (on a character boundary); true when it was cut.
pub fn truncate_chars(text: &mut String, max: usize) -> bool {
    match text.char_indices().nth(max) {
        Some((at, _)) => {
            text.truncate(at);
            true
        }
        None => false,
    }
}

/// Why a desire report cannot be trusted (a value off the scale, a NaN or infinite number, too many
/// readings), or None when it is sound.
pub fn desire_problem(report: &DesireReport) -> Option<String> {
    if report.readings.len() > MAX_ITEMS {
        return Some(format!("{} readings (at most {MAX_ITEMS})", report.readings.len()));
    }
    if !report.dissatisfaction.is_finite() || report.dissatisfaction < 0.0 {
        return Some(format!("dissatisfaction {} is not a finite number >= 0", report.dissatisfaction));
    }
    for r in &report.readings {
        if !DESIRE_VALUES.contains(&r.value) {
            return Some(format!("{} = {} is outside {DESIRE_VALUES:?}", r.dimension, r.value));
        }
        if !r.expected.is_finite() || !(0.0..=10.0).contains(&r.expected) {
            return Some(format!("{} expects {}, not a number in 0..=10", r.dimension, r.expected));
        }
        if r.dimension.chars().count() > MAX_LABEL_CHARS || r.description.chars().count() > MAX_TEXT_CHARS {
            return Some(format!(
                "a reading of {} has an oversized text",
                r.dimension.chars().take(40).collect::<String>()
            ));
        }
    }
    None
}

fn contain_usage(usage: &mut Vec<PurposeUsage>) -> bool {
    let mut cut = usage.len() > MAX_ITEMS;
    usage.truncate(MAX_ITEMS);
    for u in usage.iter_mut() {
        cut |= truncate_chars(&mut u.purpose, MAX_LABEL_CHARS);
    }
    cut
}

fn contain_reasoning(reasoning: &mut Reasoning) -> bool {
    let mut cut = reasoning.updates.len() > MAX_ITEMS;
    reasoning.updates.truncate(MAX_ITEMS);
    if let Some(plan) = &mut reasoning.plan {
        cut |= plan.candidates.len() > MAX_ITEMS;
        plan.candidates.truncate(MAX_ITEMS);
        for c in &mut plan.candidates {
            cut |= truncate_chars(&mut c.activity, MAX_ACTION_CHARS);
            cut |= c.imagined.len() > MAX_ITEMS;
            c.imagined.truncate(MAX_ITEMS);
            for (dimension, feeling) in &mut c.imagined {
                cut |= truncate_chars(dimension, MAX_LABEL_CHARS) | truncate_chars(feeling, MAX_TEXT_CHARS);
            }
        }
    }
    for u in &mut reasoning.updates {
        cut |= truncate_chars(&mut u.dimension, MAX_LABEL_CHARS);
        cut |= u.attempts.len() > MAX_ITEMS;
        u.attempts.truncate(MAX_ITEMS);
        for a in &mut u.attempts {
            cut |= truncate_chars(&mut a.reason, MAX_TEXT_CHARS);
            if let Some(r) = &mut a.reflection {
                cut |= truncate_chars(r, MAX_TEXT_CHARS);
            }
        }
    }
    cut
}

/// Brings an action received off the bus within the limits: the text is truncated to [`MAX_ACTION_CHARS`],
/// other texts and lists to theirs, and a desire report that fails [`desire_problem`] is dropped. Returns one
/// note per change, for the log (empty when the action was within the limits).
pub fn contain_action(action: &mut Action) -> Vec<String> {
    let mut notes = Vec::new();
    let chars = action.text.chars().count();
    if truncate_chars(&mut action.text, MAX_ACTION_CHARS) {
        notes.push(format!("action of {chars} characters truncated to {MAX_ACTION_CHARS}"));
    }
    for (label, report) in [("settled", &mut action.settled), ("acted-on", &mut action.acted_on)] {
        if let Some(problem) = report.as_ref().and_then(desire_problem) {
            notes.push(format!("{label} desires refused: {problem}"));
            *report = None;
        }
    }
    if contain_usage(&mut action.usage) {
        notes.push("usage list truncated".into());
    }
    if action.reasoning.as_mut().is_some_and(contain_reasoning) {
        notes.push("reasoning truncated".into());
    }
    notes
}

/// Why a join request cannot be admitted (an NPC's goal, profile or backstory over the limits: they go
/// into every prompt of the newcomer and of the GM), or None when it is sound.
pub fn join_problem(request: &JoinRequest) -> Option<String> {
    let p = &request.profile;
    if p.goal.chars().count() > MAX_TEXT_CHARS || p.profile.chars().count() > MAX_TEXT_CHARS {
        return Some(format!("goal and profile may have at most {MAX_TEXT_CHARS} characters each"));
    }
    if p.backstory.len() > MAX_ITEMS || p.backstory.iter().any(|b| b.chars().count() > MAX_TEXT_CHARS) {
        return Some(format!("the backstory may have at most {MAX_ITEMS} entries of {MAX_TEXT_CHARS} characters"));
    }
    None
}

/// Why a telemetry report cannot be kept (unsound desires, oversized fields), or None when it is sound.
pub fn state_problem(state: &AgentState) -> Option<String> {
    if state.phase.chars().count() > MAX_LABEL_CHARS || state.usage.len() > MAX_ITEMS {
        return Some("oversized phase or usage list".into());
    }
    state.desires.as_ref().and_then(desire_problem)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::DesireReading;

    fn report(value: i32, dissatisfaction: f64) -> DesireReport {
        DesireReport {
            readings: vec![DesireReading {
                dimension: "hunger".into(),
                value,
                expected: 2.0,
                lower_is_better: true,
                description: String::new(),
            }],
            dissatisfaction,
        }
    }

    #[test]
    fn truncation_counts_characters_not_bytes() {
        let mut s = "ééééé".to_string();
        assert!(truncate_chars(&mut s, 3));
        assert_eq!(s, "ééé");
        assert!(!truncate_chars(&mut s, 3));
    }

    #[test]
    fn nan_and_off_scale_desires_are_refused() {
        assert_eq!(desire_problem(&report(5, 1.0)), None);
        assert!(desire_problem(&report(11, 1.0)).is_some());
        assert!(desire_problem(&report(-1, 1.0)).is_some());
        assert!(desire_problem(&report(5, f64::NAN)).is_some());
        assert!(desire_problem(&report(5, f64::INFINITY)).is_some());
    }
}
