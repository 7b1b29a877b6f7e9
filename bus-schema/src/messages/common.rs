//! Pieces shared by several messages.

use crate::ids::ParticipantName;
use serde::{Deserialize, Serialize};

/// One desire dimension of a desire-driven agent at one moment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesireReading {
    /// Dimension name as in the scenario, e.g. `social connectivity`.
    pub dimension: String,
    /// Current integer value on the 0..=10 scale.
    pub value: i32,
    /// The value this agent's traits make it want.
    pub expected: f64,
    /// True for hunger, thirst, sleepiness: there, lower is better.
    pub lower_is_better: bool,
    /// The qualitative description the agent reasoned with (empty in numbers-only mode).
    pub description: String,
}

/// A desire-driven agent's full desire state and its dissatisfaction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesireReport {
    /// Every dimension, in the scenario's order.
    pub readings: Vec<DesireReading>,
    /// Sum over dimensions of the shortfall from the expected value, each in its bad direction.
    pub dissatisfaction: f64,
}

/// What the GM decided happened when a participant acted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// The step the action was taken in.
    pub step: u32,
    /// Who acted.
    pub agent: ParticipantName,
    /// The action as the participant stated it.
    pub action: String,
    /// The GM's narration of the result.
    pub text: String,
    /// True when the action could not be carried out (e.g. it needed something not in the scenario).
    pub failed: bool,
}

/// Language-model use of one purpose (proposal, imagine, resolve, ...), for accounting.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PurposeUsage {
    /// The purpose label, e.g. `proposal`.
    pub purpose: String,
    /// Calls made (re-asks and retries included).
    pub calls: u64,
    /// Prompt tokens (or characters where the backend reports no tokens).
    pub prompt_tokens: u64,
    /// Completion tokens (or characters where the backend reports no tokens).
    pub completion_tokens: u64,
    /// Wall time spent waiting for the model, in milliseconds.
    pub millis: u64,
    /// Answers the callers asked for (each counted once, however often it was re-asked or retried): what
    /// the re-asks and fallbacks below are out of.
    #[serde(default)]
    pub asks: u64,
    /// Structured answers unusable at the first ask (not the schema, a copied placeholder, ...) and so asked
    /// again once with the reason.
    #[serde(default)]
    pub reasked: u64,
    /// Answers still unusable after the re-ask, or that the caller could not use: the caller fell back on a
    /// default of its own (the GM on "goes ahead as attempted", an agent on a stock answer) or stopped.
    #[serde(default)]
    pub fell_back: u64,
}

impl PurposeUsage {
    /// Adds `other`'s counts, saturating: the counts come from other processes and must not overflow.
    pub fn add(&mut self, other: &PurposeUsage) {
        self.calls = self.calls.saturating_add(other.calls);
        self.prompt_tokens = self.prompt_tokens.saturating_add(other.prompt_tokens);
        self.completion_tokens = self.completion_tokens.saturating_add(other.completion_tokens);
        self.millis = self.millis.saturating_add(other.millis);
        self.asks = self.asks.saturating_add(other.asks);
        self.reasked = self.reasked.saturating_add(other.reasked);
        self.fell_back = self.fell_back.saturating_add(other.fell_back);
    }
}
