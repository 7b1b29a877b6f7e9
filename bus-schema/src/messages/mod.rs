//! Message types, one module per direction of travel. Every field is documented because the wire is the
//! contract between processes that may be built from different commits.

mod broadcast;
mod common;
mod reasoning;
mod replies;
mod to_agent;
mod to_gm;

pub use broadcast::{AgentState, EventEntry, StepEvents};
pub use common::{DesireReading, DesireReport, Outcome, PurposeUsage};
pub use reasoning::{CandidateRecord, PlanRecord, RatingAttempt, Reasoning, ValueUpdateRecord};
pub use replies::{
    HistoryEntry, HistoryReply, JoinReply, JoinRequest, MemberStatus, NpcProfile, StatusReply, TurnReply,
};
pub use to_agent::Turn;
pub use to_gm::{Action, Departure};
