//! GM -> agent (`d2a/<run>/turn/<agent>`).

use super::common::Outcome;
use crate::ids::ParticipantName;
use serde::{Deserialize, Serialize};

/// A participant's turn: it is now step `step`, here is what you perceive, act.
///
/// The GM re-publishes a turn until it has the action, so an agent must treat a repeated turn as a request
/// to repeat its action, not to think again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Turn {
    /// The step to act in, 1-based. With `closing`, one past the last step.
    pub step: u32,
    /// How many steps the run has.
    pub total_steps: u32,
    /// Simulated time the step starts, e.g. `09:00 AM`.
    pub start: String,
    /// Simulated time the step ends, e.g. `09:20 AM`.
    pub end: String,
    /// Minutes a step lasts.
    pub step_minutes: u32,
    /// True after the last step: only settle the last outcome (update desires), do not act.
    pub closing: bool,
    /// The result of this participant's own action in the previous step.
    pub last_outcome: Option<Outcome>,
    /// What this participant perceived of the others during the previous step, and arrivals/departures.
    pub perceptions: Vec<String>,
    /// Everyone taking part in this step.
    pub roster: Vec<ParticipantName>,
}
