//! Agent -> GM (`d2a/<run>/act/<agent>`, `d2a/<run>/leave/<agent>`).

use super::common::{DesireReport, PurposeUsage};
use super::reasoning::Reasoning;
use crate::ids::{ActionId, InstanceId, ParticipantName};
use serde::{Deserialize, Serialize};

/// A participant's answer to its turn. The GM keys it by `id`, so a re-sent action is a no-op.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Action {
    /// Run, participant and step this answers.
    pub id: ActionId,
    /// Which process incarnation sent it (diagnostics after restarts).
    pub instance: InstanceId,
    /// What the participant does for the step; empty for the closing turn.
    pub text: String,
    /// Desire state after settling the previous step's outcome: the record of step `id.step - 1`.
    /// On step 1 the initial state (the paper's delta^0). None for participants without desires.
    pub settled: Option<DesireReport>,
    /// Desire state the participant acted on in this step (after decay). None without desires.
    pub acted_on: Option<DesireReport>,
    /// Language-model use spent producing this answer, per purpose.
    pub usage: Vec<PurposeUsage>,
    /// Why the participant did it (desire-driven agents): this step's candidates and choice, and the
    /// value updates that settled the previous step's outcome. None for participants that do not say.
    pub reasoning: Option<Reasoning>,
}

/// A participant leaving the party on purpose (Ctrl-C, `d2a join` stopped): the GM drops it from the roster
/// at once instead of waiting out the grace period, and the others perceive the departure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Departure {
    /// Who leaves.
    pub agent: ParticipantName,
    /// The incarnation leaving; a departure of an older incarnation is ignored.
    pub instance: InstanceId,
    /// The last step the participant answered (0 if none).
    pub last_step: u32,
}
