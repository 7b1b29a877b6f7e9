//! The participant processes: the desire-driven agent (D2A), the NPC agent, the paper's baselines (ReAct,
//! BabyAGI, LLMob, and a ReAct that remembers the day) and a human player, and the bus loop that carries their turns and actions.
//!
//! A participant is a [`Mind`] (what it thinks) inside the [`runner`] (how it talks to the GM). The runner
//! is the same for every kind of participant, so adding a kind means adding a module under [`minds`] and
//! one line in [`Mind::new`].

mod error;
pub mod gm_presence;
pub mod join;
pub mod memory;
pub mod minds;
pub mod phase;
pub mod prompts;
pub mod proposal;
pub mod random;
pub mod runner;
pub mod schemas;
pub mod snapshot;
pub mod tracker;
pub mod values;

pub use minds::{d2a, npc};

pub use error::AgentError;
pub use runner::{run, AgentConfig};

use bus_schema::{DesireReport, Reasoning, Turn};

/// Where a desire-driven agent's initial values come from (the paper's Random-8 and Fixed-12 settings).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InitialValues {
    /// As the scenario file says (dimensions it leaves out are drawn from the seed).
    Scenario,
    /// Every dimension drawn from the seed in 0..=10.
    Random,
    /// Every dimension at this value.
    Fixed(i32),
}

impl std::str::FromStr for InitialValues {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "scenario" => Ok(Self::Scenario),
            "random" => Ok(Self::Random),
            _ => s
                .strip_prefix("fixed:")
                .and_then(|v| v.parse().ok())
                .filter(|v| (0..=10).contains(v))
                .map(Self::Fixed)
                .ok_or_else(|| format!("{s:?}: expected scenario, random or fixed:V with V in 0..=10")),
        }
    }
}

impl InitialValues {
    /// The participant with its initial values set accordingly.
    pub fn apply(self, mut me: scenario::Participant, dimensions: &[String]) -> scenario::Participant {
        match self {
            Self::Scenario => {}
            Self::Random => me.initial.clear(),
            Self::Fixed(v) => me.initial = dimensions.iter().map(|d| (d.clone(), v)).collect(),
        }
        me
    }
}

/// What a participant decided for one turn.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The action text; empty for the closing turn.
    pub text: String,
    /// Desires after settling the previous outcome (desire-driven agents only).
    pub settled: Option<DesireReport>,
    /// Desires the decision was made on (desire-driven agents only).
    pub acted_on: Option<DesireReport>,
    /// How the decision was reached (desire-driven agents only).
    pub reasoning: Option<Reasoning>,
}

/// The thinking part of a participant.
pub enum Mind {
    /// A desire-driven agent.
    D2a(Box<d2a::D2aMind>),
    /// A background agent in character.
    Npc(Box<npc::NpcMind>),
    /// One of the paper's baselines, with its hidden desire tracker.
    Baseline(Box<minds::baseline::Baseline>),
    /// A person at a terminal, with the desire tracker showing them their desires.
    Human(Box<minds::human::HumanMind>),
}

impl Mind {
    /// The mind `me.kind` calls for. `draws` seeds the traits and values the scenario leaves open.
    pub fn new(
        scenario: std::sync::Arc<scenario::Scenario>,
        me: &scenario::Participant,
        llm: llm::LlmClient,
        seed: u64,
        draws: u64,
        human: &minds::human::HumanOptions,
        phase: phase::PhaseReporter,
    ) -> Self {
        use scenario::AgentKind;
        let mut mind = match me.kind {
            AgentKind::D2a => Mind::D2a(Box::new(d2a::D2aMind::new(scenario, me, llm, seed, draws))),
            AgentKind::Npc => Mind::Npc(Box::new(npc::NpcMind::new(scenario, me.clone(), llm, seed))),
            AgentKind::React | AgentKind::ReactMemory | AgentKind::Babyagi | AgentKind::Llmob => {
                Mind::Baseline(Box::new(minds::baseline::Baseline::new(me.kind, scenario, me, llm, seed, draws)))
            }
            AgentKind::Human => {
                Mind::Human(Box::new(minds::human::HumanMind::new(scenario, me, llm, seed, draws, human)))
            }
        };
        mind.report_phases_to(phase);
        mind
    }

    /// Where the mind reports what it is doing within a turn.
    fn report_phases_to(&mut self, phase: phase::PhaseReporter) {
        match self {
            Mind::D2a(m) => m.report_phases_to(phase),
            Mind::Npc(_) => {}
            Mind::Baseline(m) => m.report_phases_to(phase),
            Mind::Human(m) => m.report_phases_to(phase),
        }
    }

    /// Answers a turn: settles the last outcome, then (unless closing) decides the next action.
    pub async fn answer(&mut self, turn: &Turn) -> Result<Decision, AgentError> {
        match self {
            Mind::D2a(m) => m.answer(turn).await,
            Mind::Npc(m) => m.answer(turn).await,
            Mind::Baseline(m) => m.answer(turn).await,
            Mind::Human(m) => m.answer(turn).await,
        }
    }

    /// A copy to think a turn through before it is known to be real (the runner confirms a turn with the GM
    /// while the copy thinks, and keeps the copy only if the GM confirms it): None for a person at a
    /// terminal, who must never be asked about a turn that may be forged.
    pub fn draft(&self) -> Option<Mind> {
        match self {
            Mind::D2a(m) => Some(Mind::D2a(m.clone())),
            Mind::Npc(m) => Some(Mind::Npc(m.clone())),
            Mind::Baseline(m) => Some(Mind::Baseline(m.clone())),
            Mind::Human(_) => None,
        }
    }

    /// Replays a turn answered in an earlier life, from the GM's history.
    pub fn catch_up(&mut self, turn: &Turn, action: Option<&bus_schema::Action>) {
        match self {
            Mind::D2a(m) => m.catch_up(turn, action),
            Mind::Npc(m) => m.catch_up(turn, action),
            Mind::Baseline(m) => m.catch_up(turn, action),
            Mind::Human(m) => m.catch_up(turn, action),
        }
    }

    /// What the mind needs to resume after a restart.
    pub fn state(&self) -> snapshot::MindState {
        match self {
            Mind::D2a(m) => m.state(),
            Mind::Npc(m) => m.state(),
            Mind::Baseline(m) => m.state(),
            Mind::Human(m) => m.state(),
        }
    }

    /// Resumes from a saved state.
    pub fn restore(&mut self, state: &snapshot::MindState) {
        match self {
            Mind::D2a(m) => m.restore(state),
            Mind::Npc(m) => m.restore(state),
            Mind::Baseline(m) => m.restore(state),
            Mind::Human(m) => m.restore(state),
        }
    }

    /// Current desires, for telemetry.
    pub fn desires(&self) -> Option<DesireReport> {
        match self {
            Mind::D2a(m) => Some(m.report()),
            Mind::Npc(_) => None,
            Mind::Baseline(m) => Some(m.desires()),
            Mind::Human(m) => Some(m.desires()),
        }
    }
}
