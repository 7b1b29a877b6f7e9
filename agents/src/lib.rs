//! The participant processes: the desire-driven agent (D2A) and the NPC agent, and the bus loop that
//! carries their turns and actions.
//!
//! A participant is a [`Mind`] (what it thinks) inside the [`runner`] (how it talks to the GM). The runner
//! is the same for every kind of participant, so adding a baseline agent means adding a mind.

pub mod d2a;
mod error;
pub mod memory;
pub mod npc;
pub mod prompts;
pub mod random;
pub mod runner;
pub mod schemas;
pub mod values;

pub use error::AgentError;
pub use runner::{run, AgentConfig};

use bus_schema::{DesireReport, Turn};

/// What a participant decided for one turn.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The action text; empty for the closing turn.
    pub text: String,
    /// Desires after settling the previous outcome (desire-driven agents only).
    pub settled: Option<DesireReport>,
    /// Desires the decision was made on (desire-driven agents only).
    pub acted_on: Option<DesireReport>,
}

/// The thinking part of a participant.
pub enum Mind {
    /// A desire-driven agent.
    D2a(Box<d2a::D2aMind>),
    /// A background agent in character.
    Npc(Box<npc::NpcMind>),
}

impl Mind {
    /// Answers a turn: settles the last outcome, then (unless closing) decides the next action.
    pub async fn answer(&mut self, turn: &Turn) -> Result<Decision, AgentError> {
        match self {
            Mind::D2a(m) => m.answer(turn).await,
            Mind::Npc(m) => m.answer(turn).await,
        }
    }

    /// Current desires, for telemetry.
    pub fn desires(&self) -> Option<DesireReport> {
        match self {
            Mind::D2a(m) => Some(m.report()),
            Mind::Npc(_) => None,
        }
    }
}
