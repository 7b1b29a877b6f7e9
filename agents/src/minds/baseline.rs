//! The paper's baseline agents (section 6.1): ReAct, BabyAGI and LLMob, each its own procedure in our own
//! prompts, under the same turn protocol as D2A.
//!
//! A baseline in a desire-driven role carries the D2A value system hidden (section 6.3.2): the
//! [`ValueTracker`] decays and rates its desires from its actions' outcomes with its own model calls, and the
//! answer reports them like D2A's, so the trace carries desires and dissatisfaction; nothing of the tracker
//! (no value, no description) reaches the baseline's own prompts.
//!
//! Each kind is framed as the reference frames it (its system message, [`Frame`]): the place, and the plain
//! goal of the scenario (`plain_goal`), never D2A's "satisfy your desires in every dimension" nor D2A's gloss of
//! the traits as what sets how much each desire matters. ReAct gets no traits; BabyAGI gets a habits profile
//! written by the model from its traits and no goal; LLMob gets the bare trait lines.

use super::{babyagi, llmob, react};
use crate::error::AgentError;
use crate::memory::{observe, Memory};
use crate::prompts::render;
use crate::snapshot::MindState;
use crate::tracker::ValueTracker;
use crate::Decision;
use bus_schema::Turn;
use llm::{ChatMessage, LlmClient};
use minijinja::context;
use scenario::{AgentKind, Participant, Scenario};
use std::sync::Arc;

/// What every baseline procedure works with.
#[derive(Clone)]
pub struct BaselineCore {
    /// Who it plays.
    pub name: String,
    /// The world.
    pub scenario: Arc<Scenario>,
    /// The model of its own calls.
    pub llm: LlmClient,
    /// What it did and observed (recent lines within the budget; older ones let go).
    pub memory: Memory,
    /// The hidden value system; it also keeps the traits and who is present.
    pub tracker: ValueTracker,
}

/// What a baseline's system message shows besides the place, the facilities and who is present: the
/// reference gives each kind its own.
#[derive(Debug, Clone, Copy, Default)]
pub struct Frame<'a> {
    /// One line per trait ("Alice is extremely sociable"), bare, without D2A's gloss.
    pub traits: bool,
    /// The scenario's plain goal.
    pub goal: bool,
    /// A habits profile the model wrote (BabyAGI's, in place of the traits).
    pub habits: Option<&'a str>,
}

impl BaselineCore {
    /// The context of a prompt that remembers the day: the time and what it remembers.
    pub fn observed(&self, turn: &Turn) -> minijinja::Value {
        let recent: Vec<&String> = self.memory.recent().collect();
        context! { name => self.name, start => turn.start, end => turn.end, minutes => turn.step_minutes,
        memory => recent, summary => self.memory.summary() }
    }

    /// The system message `frame` calls for and one user message.
    pub fn ask(&self, frame: Frame<'_>, user: String) -> Result<Vec<ChatMessage>, AgentError> {
        let traits = if frame.traits { self.tracker.trait_lines() } else { Vec::new() };
        let goal = frame.goal.then(|| self.scenario.plain_goal_of(&self.name));
        let system = render(
            "baseline_system",
            context! { name => self.name, environment => self.scenario.environment, habits => frame.habits,
            traits => traits, goal => goal, facilities => self.scenario.facilities, roster => self.tracker.roster() },
        )?;
        Ok(vec![ChatMessage::system(system), ChatMessage::user(user)])
    }
}

/// What the participant observed in the step just ended: the outcome of its own action, then what it
/// perceived of the others (on the first turn, where it is).
pub fn situation(turn: &Turn) -> Vec<String> {
    let mut seen: Vec<String> = turn.last_outcome.iter().map(|o| o.text.clone()).collect();
    seen.extend(turn.perceptions.iter().cloned());
    seen
}

/// Which procedure, with its own state.
#[derive(Clone)]
pub enum Procedure {
    /// Reason, then act; `remembers` the day only in the `react-memory` variant.
    React {
        /// Whether its prompt holds the day's memory (not the reference's form).
        remembers: bool,
    },
    /// A prioritised task list.
    BabyAgi(babyagi::Tasks),
    /// Habits, a motivation and a daily plan.
    Llmob(llmob::Planner),
}

/// A baseline agent.
#[derive(Clone)]
pub struct Baseline {
    core: BaselineCore,
    procedure: Procedure,
}

impl Baseline {
    /// A baseline of `kind` playing `me`.
    pub fn new(
        kind: AgentKind,
        scenario: Arc<Scenario>,
        me: &Participant,
        llm: LlmClient,
        seed: u64,
        draws: u64,
    ) -> Self {
        let procedure = match kind {
            AgentKind::Babyagi => Procedure::BabyAgi(babyagi::Tasks::default()),
            AgentKind::Llmob => Procedure::Llmob(llmob::Planner::default()),
            AgentKind::ReactMemory => Procedure::React { remembers: true },
            _ => Procedure::React { remembers: false },
        };
        let tracker = ValueTracker::new(scenario.clone(), me, llm.clone(), seed, draws);
        let memory = Memory::new(scenario.d2a.memory_chars);
        Self { core: BaselineCore { name: me.name.to_string(), scenario, llm, memory, tracker }, procedure }
    }

    /// Where the baseline reports what it is doing within a turn.
    pub fn report_phases_to(&mut self, phase: crate::phase::PhaseReporter) {
        self.core.tracker.report_phases_to(phase);
    }

    /// Answers one turn: the hidden tracker settles the last outcome, then the procedure decides.
    pub async fn answer(&mut self, turn: &Turn) -> Result<Decision, AgentError> {
        let core = &mut self.core;
        let (reasoning, settled) = core.tracker.begin_turn(turn).await?;
        let settled = Some(settled);
        observe(&mut core.memory, &core.scenario, turn);
        core.memory.forget_overflow();
        if turn.closing {
            return Ok(Decision { text: String::new(), settled, acted_on: None, reasoning: Some(reasoning) });
        }
        core.tracker.decay(turn.step);
        let acted_on = Some(core.tracker.bare_report());
        core.tracker.phase().set("deciding");
        let text = match &mut self.procedure {
            Procedure::React { remembers } => react::decide(core, turn, *remembers).await?,
            Procedure::BabyAgi(tasks) => tasks.decide(core, turn).await?,
            Procedure::Llmob(planner) => planner.decide(core, turn).await?,
        };
        let text = text.trim().to_owned();
        core.memory.remember(format!("[{}] {} chose to: {}", turn.start, core.name, text));
        Ok(Decision { text, settled, acted_on, reasoning: Some(reasoning) })
    }

    /// Replays a turn answered in an earlier life (from the GM's history), without model calls.
    pub fn catch_up(&mut self, turn: &Turn, action: Option<&bus_schema::Action>) {
        let core = &mut self.core;
        core.tracker.set_roster(turn.roster.iter().map(|n| n.to_string()).collect());
        observe(&mut core.memory, &core.scenario, turn);
        let Some(action) = action else { return };
        if let Some(report) = action.acted_on.as_ref().or(action.settled.as_ref()) {
            core.tracker.adopt(report, false);
        }
        if !turn.closing && !action.text.is_empty() {
            core.memory.remember(format!("[{}] {} chose to: {}", turn.start, core.name, action.text));
        }
        core.memory.forget_overflow();
    }

    /// What it needs to resume after a restart: memory, the tracker, and the procedure's state.
    pub fn state(&self) -> MindState {
        let mut state =
            MindState { tracker: Some(self.core.tracker.state()), ..MindState::of_memory(&self.core.memory) };
        match &self.procedure {
            Procedure::React { .. } => {}
            Procedure::BabyAgi(tasks) => tasks.save(&mut state),
            Procedure::Llmob(planner) => planner.save(&mut state),
        }
        state
    }

    /// Resumes from a saved state.
    pub fn restore(&mut self, state: &MindState) {
        state.restore_memory(&mut self.core.memory);
        if let Some(t) = &state.tracker {
            self.core.tracker.restore(t);
        }
        match &mut self.procedure {
            Procedure::React { .. } => {}
            Procedure::BabyAgi(tasks) => tasks.load(state),
            Procedure::Llmob(planner) => planner.load(state),
        }
    }

    /// Current desires as the hidden tracker keeps them.
    pub fn desires(&self) -> bus_schema::DesireReport {
        self.core.tracker.bare_report()
    }
}
