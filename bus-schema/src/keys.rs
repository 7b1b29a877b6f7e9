//! Key expressions of one run. Built only here, from validated ids, so every process agrees on them.

use crate::ids::{InstanceId, ParticipantName, Role, RunId};

/// Root of every key this project publishes.
pub const ROOT: &str = "d2a";

/// The key expressions of one run (`d2a/<run>/...`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunKeys {
    run: RunId,
}

impl RunKeys {
    /// Keys for the given run.
    pub fn new(run: RunId) -> Self {
        Self { run }
    }

    /// The run these keys belong to.
    pub fn run(&self) -> &RunId {
        &self.run
    }

    fn key(&self, rest: &str) -> String {
        format!("{ROOT}/{}/{rest}", self.run)
    }

    /// GM -> agent: the turn of one participant.
    pub fn turn(&self, agent: &ParticipantName) -> String {
        self.key(&format!("turn/{agent}"))
    }

    /// Every participant's turn (for taps and the launcher's progress display).
    pub fn turn_all(&self) -> String {
        self.key("turn/*")
    }

    /// Agent -> GM: one participant's action.
    pub fn act(&self, agent: &ParticipantName) -> String {
        self.key(&format!("act/{agent}"))
    }

    /// Every participant's actions, as the GM subscribes to them.
    pub fn act_all(&self) -> String {
        self.key("act/*")
    }

    /// Agent -> GM: a participant leaving on purpose.
    pub fn leave(&self, agent: &ParticipantName) -> String {
        self.key(&format!("leave/{agent}"))
    }

    /// Every participant's departures, as the GM subscribes to them.
    pub fn leave_all(&self) -> String {
        self.key("leave/*")
    }

    /// GM -> everyone: the resolved events of each step.
    pub fn event(&self) -> String {
        self.key("event")
    }

    /// Agent -> anyone: live telemetry of one participant.
    pub fn state(&self, agent: &ParticipantName) -> String {
        self.key(&format!("state/{agent}"))
    }

    /// Every participant's telemetry.
    pub fn state_all(&self) -> String {
        self.key("state/*")
    }

    /// Liveliness token of one process incarnation.
    pub fn alive(&self, role: Role, name: &str, instance: &InstanceId) -> String {
        self.key(&format!("alive/{}/{name}/{instance}", role.as_str()))
    }

    /// Every liveliness token of a role.
    pub fn alive_role(&self, role: Role) -> String {
        self.key(&format!("alive/{}/**", role.as_str()))
    }

    /// Queryable served by the GM: where the run stands.
    pub fn gm_status(&self) -> String {
        self.key("gm/status")
    }

    /// Queryable served by the GM: the turn it waits on from one participant.
    pub fn gm_turn(&self, agent: &ParticipantName) -> String {
        self.key(&format!("gm/turn/{agent}"))
    }

    /// Every participant's turn key, as the GM serves them (one queryable for all).
    pub fn gm_turn_all(&self) -> String {
        self.key("gm/turn/*")
    }

    /// Queryable served by the GM: one participant's turns and actions so far.
    pub fn gm_history(&self, agent: &ParticipantName) -> String {
        self.key(&format!("gm/history/{agent}"))
    }

    /// Every history key, as the GM serves them.
    pub fn gm_history_all(&self) -> String {
        self.key("gm/history/*")
    }

    /// Queryable served by the GM: a new NPC process asks to enter the party (payload: a `JoinRequest`).
    pub fn gm_join(&self) -> String {
        self.key("gm/join")
    }

    /// Everything of this run, for taps.
    pub fn all(&self) -> String {
        self.key("**")
    }

    /// Parses `d2a/<run>/alive/<role>/<name>/<instance>` back into its parts.
    pub fn parse_alive(key: &str) -> Option<(RunId, Role, ParticipantName, InstanceId)> {
        let mut parts = key.split('/');
        if parts.next()? != ROOT {
            return None;
        }
        let run = RunId::new(parts.next()?).ok()?;
        if parts.next()? != "alive" {
            return None;
        }
        let role = match parts.next()? {
            "gm" => Role::Gm,
            "agent" => Role::Agent,
            _ => return None,
        };
        let name = ParticipantName::new(parts.next()?).ok()?;
        let instance = InstanceId::new(parts.next()?).ok()?;
        if parts.next().is_some() {
            return None;
        }
        Some((run, role, name, instance))
    }

    /// The last chunk of a key, e.g. the participant of `d2a/<run>/act/<agent>`.
    pub fn last_chunk(key: &str) -> Option<ParticipantName> {
        ParticipantName::new(key.rsplit('/').next()?).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alive_keys_round_trip() {
        let keys = RunKeys::new(RunId::new("r1").unwrap());
        let k = keys.alive(Role::Agent, "Alice", &InstanceId::new("i9").unwrap());
        assert_eq!(k, "d2a/r1/alive/agent/Alice/i9");
        let (run, role, name, inst) = RunKeys::parse_alive(&k).unwrap();
        assert_eq!((run.as_str(), role, name.as_str(), inst.as_str()), ("r1", Role::Agent, "Alice", "i9"));
        assert!(RunKeys::parse_alive("d2a/r1/alive/agent/Alice").is_none());
        assert!(RunKeys::parse_alive("d2a/r1/alive/cat/Alice/i").is_none());
    }
}
