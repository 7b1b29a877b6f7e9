//! Published for anyone: the public event log (`d2a/<run>/event`) and live telemetry (`d2a/<run>/state/<agent>`).

use super::common::{DesireReport, PurposeUsage};
use crate::ids::ParticipantName;
use serde::{Deserialize, Serialize};

/// What one participant did in a step, as the GM resolved it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventEntry {
    /// Who acted.
    pub agent: ParticipantName,
    /// The action as stated; empty when absent.
    pub action: String,
    /// The GM's narration of the result.
    pub outcome: String,
    /// True when the action could not be carried out.
    pub failed: bool,
    /// True when the participant was down past its grace period and missed the step.
    pub absent: bool,
}

/// The resolved events of one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepEvents {
    /// The step, 1-based.
    pub step: u32,
    /// How many steps the run has.
    pub total_steps: u32,
    /// Simulated start of the step.
    pub start: String,
    /// Simulated end of the step.
    pub end: String,
    /// One entry per roster member.
    pub entries: Vec<EventEntry>,
    /// True on the GM's last publication of the run: the trace is complete.
    pub finished: bool,
}

/// A participant's live telemetry, published whenever it changes phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentState {
    /// Who reports.
    pub agent: ParticipantName,
    /// The step being worked on.
    pub step: u32,
    /// What the participant is doing right now: [`AgentState::IDLE`], [`AgentState::THINKING`], or
    /// `thinking: <what>` while it works on its turn ("thinking: value update 4/10", "thinking: proposing").
    pub phase: String,
    /// Current desires, for desire-driven agents.
    pub desires: Option<DesireReport>,
    /// Language-model use since the process started, per purpose.
    pub usage: Vec<PurposeUsage>,
}

impl AgentState {
    /// The phase while a participant works on its turn: the GM does not re-send that turn to it.
    pub const THINKING: &'static str = "thinking";
    /// The phase between turns.
    pub const IDLE: &'static str = "idle";

    /// Whether this report says the participant has the turn of `step` and is working on it.
    pub fn is_working_on(&self, step: u32) -> bool {
        self.step == step && self.phase.starts_with(Self::THINKING)
    }
}
