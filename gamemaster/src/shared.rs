//! What the GM's driver and its queryables (`gm/status`, `gm/turn/*`, `gm/history/*`, `gm/join`) share: the
//! run state, its journal, and what liveliness says about each member.

use crate::error::GmError;
use crate::state::{GmRecord, Phase, RunState};
use bus_schema::{AgentState, InstanceId, MemberStatus, ParticipantName, StatusReply};
use journal::Journal;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex, MutexGuard};

/// The GM's state behind one lock; held only for short, non-async sections.
pub struct Shared {
    /// The run as derived from the journal.
    pub state: RunState,
    journal: Journal<GmRecord>,
    /// Live incarnations of each participant, by liveliness token.
    pub alive: BTreeMap<ParticipantName, BTreeSet<InstanceId>>,
    /// Every incarnation seen alive by this GM (only those may announce a departure).
    pub incarnations: BTreeSet<(ParticipantName, InstanceId)>,
    /// Whose action for the current step is in.
    pub acted: BTreeSet<ParticipantName>,
    /// Each participant's last published telemetry.
    pub last_state: BTreeMap<ParticipantName, AgentState>,
    /// This GM's incarnation (the instance of its liveliness token), named in every reply it gives.
    pub gm: InstanceId,
}

/// A handle on [`Shared`].
pub type SharedRef = Arc<Mutex<Shared>>;

impl Shared {
    /// Wraps a replayed state and its journal.
    pub fn new(state: RunState, journal: Journal<GmRecord>, gm: InstanceId) -> SharedRef {
        Arc::new(Mutex::new(Self {
            state,
            journal,
            alive: BTreeMap::new(),
            incarnations: BTreeSet::new(),
            acted: BTreeSet::new(),
            last_state: BTreeMap::new(),
            gm,
        }))
    }

    /// Journals a record (synced to disk), then applies it: nothing is acted on that a restart would forget.
    pub fn commit(&mut self, record: GmRecord) -> Result<(), GmError> {
        self.journal.append(&record)?;
        self.state.apply(&record).map_err(|e| GmError::Journal(e.to_string()))
    }

    /// Whether this GM has seen any incarnation of `name` alive.
    pub fn was_seen(&self, name: &ParticipantName) -> bool {
        self.incarnations.iter().any(|(n, _)| n == name)
    }

    /// Whether a live liveliness token of `name` exists.
    pub fn is_alive(&self, name: &ParticipantName) -> bool {
        self.alive.get(name).is_some_and(|s| !s.is_empty())
    }

    /// Where the run stands, for `gm/status`.
    pub fn status(&self) -> StatusReply {
        let step = self.state.current_step();
        let roster = self.state.roster_at(step.max(1));
        StatusReply {
            step,
            total_steps: self.state.total_steps(),
            finished: self.state.phase() == Phase::Done,
            gm: self.gm.clone(),
            members: roster
                .iter()
                .map(|n| MemberStatus { name: n.clone(), alive: self.is_alive(n), acted: self.acted.contains(n) })
                .collect(),
        }
    }
}

/// Locks the shared state (a panic elsewhere never makes it unusable).
pub fn lock(shared: &SharedRef) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|e| e.into_inner())
}
