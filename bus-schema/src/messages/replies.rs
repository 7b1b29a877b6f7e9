//! Replies of the GM's queryables (`gm/status`, `gm/turn/<agent>`, `gm/history/<agent>`) and the join
//! handshake.

use super::broadcast::AgentState;
use super::common::Outcome;
use super::to_agent::Turn;
use super::to_gm::Action;
use crate::ids::{InstanceId, ParticipantName};
use serde::{Deserialize, Serialize};

/// One roster member as the GM sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MemberStatus {
    /// The participant.
    pub name: ParticipantName,
    /// Whether a liveliness token of it is present.
    pub alive: bool,
    /// Whether its action for the current step is in.
    pub acted: bool,
}

/// Where the run stands (`gm/status`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusReply {
    /// The step in progress (0 before the first turn).
    pub step: u32,
    /// How many steps the run has.
    pub total_steps: u32,
    /// True once the last step is resolved and settled.
    pub finished: bool,
    /// Every roster member.
    pub members: Vec<MemberStatus>,
    /// The GM incarnation that answers (the instance of its liveliness token): a reader believes a reply
    /// only from a GM whose token is live, so a stale or buggy process cannot answer for it.
    pub gm: InstanceId,
}

/// One step of one participant's history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistoryEntry {
    /// The turn the GM sent.
    pub turn: Turn,
    /// The action the participant answered with (with the desires it settled and acted on), if any.
    pub action: Option<Action>,
    /// The GM's resolution of that action, once resolved.
    pub outcome: Option<Outcome>,
}

/// The turn the GM is waiting on a participant for (`gm/turn/<agent>`), so the participant answers only a turn
/// the live GM issued: a turn from a stale or buggy process, of the GM's step or another, differs from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TurnReply {
    /// The participant asked about.
    pub agent: ParticipantName,
    /// The turn the GM issued it for the step it is collecting now; None between collections (while the GM
    /// resolves a step, once the run is finished) or when the participant has no turn in this step.
    pub issued: Option<Turn>,
    /// The GM incarnation that answers (see [`StatusReply::gm`]).
    pub gm: InstanceId,
}

/// A participant's whole history (`gm/history/<agent>`), so a restarted process can rebuild itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistoryReply {
    /// The participant.
    pub agent: ParticipantName,
    /// Every step so far, oldest first.
    pub entries: Vec<HistoryEntry>,
    /// The participant's last published telemetry.
    pub last_state: Option<AgentState>,
    /// The GM incarnation that answers (see [`StatusReply::gm`]).
    pub gm: InstanceId,
}

/// The in-character description of an NPC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NpcProfile {
    /// What the NPC wants.
    pub goal: String,
    /// Who the NPC is.
    pub profile: String,
    /// Dated memories that shape the NPC.
    pub backstory: Vec<String>,
}

/// A new NPC process asking to enter a running party.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JoinRequest {
    /// The newcomer's name; must not be on the roster already.
    pub name: ParticipantName,
    /// The incarnation asking.
    pub instance: InstanceId,
    /// The newcomer's character.
    pub profile: NpcProfile,
}

/// The GM's answer to a [`JoinRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JoinReply {
    /// Whether the newcomer is on the roster.
    pub accepted: bool,
    /// Why not, when refused.
    pub reason: String,
    /// The first step the newcomer takes part in.
    pub first_step: u32,
    /// The scenario file's text, so a newcomer on another host needs only its own NPC file.
    pub scenario_toml: String,
    /// The run seed, from which the newcomer derives its random draws.
    pub seed: u64,
    /// The GM incarnation that answers (see [`StatusReply::gm`]).
    pub gm: InstanceId,
}
