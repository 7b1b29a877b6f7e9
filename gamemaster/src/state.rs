//! The run as the GM knows it, rebuilt from journal records alone.
//!
//! Every change of the run's state is a [`GmRecord`]: the live GM journals a record and then applies it, a
//! restarted GM applies the journal's records in order. Because turns, perceptions and trace records are
//! derived only from the records, a restarted GM issues exactly the turns the dead one would have.

use crate::perceive::perceptions;
use crate::trace::{TraceRecord, UsageSummary};
use crate::world::{World, WorldNote};
use bus_schema::{Action, HistoryEntry, NpcProfile, Outcome, ParticipantName, PurposeUsage, RunId, Turn};
use scenario::{AgentKind, Scenario};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One journaled change of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum GmRecord {
    /// The run began (always the first record, and always variant 0: `d2a run` reads it to check a resume).
    Started {
        /// The run.
        run: RunId,
        /// Steps to simulate.
        steps: u32,
        /// The run seed: a resume with another seed would draw other decisions.
        seed: u64,
        /// [`scenario::text_sha256`] of the scenario file's text: a resume with another scenario is refused.
        scenario_sha256: String,
    },
    /// A participant entered (a new NPC, or a participant that had left and came back).
    Joined {
        /// Who.
        name: ParticipantName,
        /// Its character, for NPCs from their own file; None for scenario participants.
        profile: Option<NpcProfile>,
        /// The first step it takes part in.
        first_step: u32,
    },
    /// A participant left on purpose.
    Left {
        /// Who.
        name: ParticipantName,
        /// The first step it no longer takes part in.
        from_step: u32,
    },
    /// Every expected action of a step is in (or its sender was marked absent).
    Collected {
        /// The step.
        step: u32,
        /// The actions, one per participant that answered.
        actions: Vec<Action>,
        /// Participants that were down past their grace period.
        absent: Vec<ParticipantName>,
    },
    /// A step's actions were resolved, one after another in the step's initiative order.
    Resolved {
        /// The step.
        step: u32,
        /// One outcome per action, in the order they were resolved.
        outcomes: Vec<Outcome>,
        /// What each resolution added to the world record (where the actor is, what it holds, what changed).
        notes: Vec<WorldNote>,
    },
}

impl journal::Record for GmRecord {
    // 2: `Started` holds the seed and the scenario's hash.
    // 3: usage counts re-asks and fallbacks (in actions and in each resolution's note).
    const FORMAT: u16 = 3;
}

/// What the GM must do next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Gather the actions of this step (one past the last: the closing turn).
    Collect(u32),
    /// Resolve the collected actions of this step.
    Resolve(u32),
    /// Everything is settled.
    Done,
}

#[derive(Debug, Clone)]
struct Member {
    first_step: u32,
    left_from: Option<u32>,
    profile: Option<NpcProfile>,
    /// Entered after the start (its arrival is announced at `first_step`).
    joined: bool,
    left_noticed_at: Option<u32>,
}

#[derive(Debug, Clone, Default)]
struct StepData {
    turns: BTreeMap<ParticipantName, Turn>,
    actions: BTreeMap<ParticipantName, Action>,
    absent: Vec<ParticipantName>,
    outcomes: BTreeMap<ParticipantName, Outcome>,
    /// The GM's model use resolving each participant's action.
    resolving: BTreeMap<ParticipantName, Vec<PurposeUsage>>,
}

/// The run, as derived from its records.
#[derive(Debug, Clone)]
pub struct RunState {
    run: RunId,
    scenario: std::sync::Arc<Scenario>,
    total: u32,
    order: Vec<ParticipantName>,
    members: BTreeMap<ParticipantName, Member>,
    steps: BTreeMap<u32, StepData>,
    phase: Phase,
    trace: Vec<TraceRecord>,
    finalized: usize,
    world: World,
    started: Option<(u64, String)>,
}

/// Why a record does not fit the state (a journal of another run, or a bug).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("journal record does not fit the run: {0}")]
pub struct RecordMismatch(pub String);

impl RunState {
    /// A run that has not started; apply [`GmRecord::Started`] first.
    pub fn new(run: RunId, scenario: std::sync::Arc<Scenario>) -> Self {
        let order: Vec<ParticipantName> = scenario.participants.iter().map(|p| p.name.clone()).collect();
        let members = order
            .iter()
            .map(|n| {
                (
                    n.clone(),
                    Member { first_step: 1, left_from: None, profile: None, joined: false, left_noticed_at: None },
                )
            })
            .collect();
        Self {
            run,
            total: 0,
            order,
            members,
            steps: BTreeMap::new(),
            phase: Phase::Collect(0),
            trace: Vec::new(),
            finalized: 0,
            world: World::new(&scenario),
            started: None,
            scenario,
        }
    }

    /// What comes next.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The seed and scenario hash the run started with (None before [`GmRecord::Started`]).
    pub fn started_with(&self) -> Option<(u64, &str)> {
        self.started.as_ref().map(|(seed, hash)| (*seed, hash.as_str()))
    }

    /// Steps in the run.
    pub fn total_steps(&self) -> u32 {
        self.total
    }

    /// The step whose actions are being gathered or resolved (the last one once done).
    pub fn current_step(&self) -> u32 {
        match self.phase {
            Phase::Collect(s) | Phase::Resolve(s) => s.min(self.total),
            Phase::Done => self.total,
        }
    }

    /// Who takes part in `step`, in roster order.
    pub fn roster_at(&self, step: u32) -> Vec<ParticipantName> {
        self.order
            .iter()
            .filter(|n| {
                let m = &self.members[*n];
                m.first_step <= step && m.left_from.is_none_or(|l| step < l)
            })
            .cloned()
            .collect()
    }

    /// Whether `name` is on the roster (now or from the next step) and has not left.
    pub fn is_member(&self, name: &ParticipantName) -> bool {
        self.members.get(name).is_some_and(|m| m.left_from.is_none())
    }

    /// `d2a` or `npc`.
    pub fn kind_of(&self, name: &ParticipantName) -> AgentKind {
        self.scenario.participant(name.as_str()).map_or(AgentKind::Npc, |p| p.kind)
    }

    /// The character of an NPC that joined from its own file.
    pub fn joined_profile(&self, name: &ParticipantName) -> Option<&NpcProfile> {
        self.members.get(name).and_then(|m| m.profile.as_ref())
    }

    /// The turns issued for `step`.
    pub fn turns(&self, step: u32) -> BTreeMap<ParticipantName, Turn> {
        self.steps.get(&step).map(|s| s.turns.clone()).unwrap_or_default()
    }

    /// The turn `agent` was issued for the step being collected now (None while the GM resolves a step, once
    /// the run is done, or when `agent` has no turn in this step): what `gm/turn/<agent>` answers. A member
    /// the GM has since counted absent for the step still gets it (its late action is then not awaited).
    pub fn issued_turn(&self, agent: &ParticipantName) -> Option<Turn> {
        match self.phase {
            Phase::Collect(step) => self.steps.get(&step)?.turns.get(agent).cloned(),
            Phase::Resolve(_) | Phase::Done => None,
        }
    }

    /// The collected actions of `step`.
    pub fn actions(&self, step: u32) -> Vec<Action> {
        self.steps.get(&step).map(|s| s.actions.values().cloned().collect()).unwrap_or_default()
    }

    /// The outcomes of a resolved step, in roster order.
    pub fn outcomes(&self, step: u32) -> Vec<Outcome> {
        self.steps.get(&step).map(|s| s.outcomes.values().cloned().collect()).unwrap_or_default()
    }

    /// Who was absent in `step`.
    pub fn absent(&self, step: u32) -> Vec<ParticipantName> {
        self.steps.get(&step).map(|s| s.absent.clone()).unwrap_or_default()
    }

    /// The world as of the last resolved step.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Every trace record completed so far.
    pub fn trace(&self) -> &[TraceRecord] {
        &self.trace
    }

    /// Trace records completed since the last call (the live GM appends them to the file).
    pub fn take_new_trace(&mut self) -> Vec<TraceRecord> {
        let new = self.trace[self.finalized..].to_vec();
        self.finalized = self.trace.len();
        new
    }

    /// Marks every trace record as written (after a recovery rewrote the file).
    pub fn mark_trace_written(&mut self) {
        self.finalized = self.trace.len();
    }

    /// A participant (of the scenario or joined, left or not) whose name equals `name` ignoring case but
    /// not exactly: names must be unique ignoring case.
    pub fn name_taken_ignoring_case(&self, name: &ParticipantName) -> Option<ParticipantName> {
        let lower = name.as_str().to_lowercase();
        self.order.iter().find(|n| *n != name && n.as_str().to_lowercase() == lower).cloned()
    }

    /// Whether `name` answered any turn so far.
    pub fn took_part(&self, name: &ParticipantName) -> bool {
        self.steps.values().any(|s| s.actions.contains_key(name))
    }

    /// One participant's history: every turn it was given, its answer and the outcome.
    pub fn history(&self, name: &ParticipantName) -> Vec<HistoryEntry> {
        self.steps
            .values()
            .filter_map(|s| {
                let turn = s.turns.get(name)?.clone();
                Some(HistoryEntry {
                    turn,
                    action: s.actions.get(name).cloned(),
                    outcome: s.outcomes.get(name).cloned(),
                })
            })
            .collect()
    }

    /// Applies one record. Records out of order are refused.
    pub fn apply(&mut self, record: &GmRecord) -> Result<(), RecordMismatch> {
        let bad = |what: String| Err(RecordMismatch(what));
        match record {
            GmRecord::Started { run, steps, .. } => {
                if run != &self.run {
                    return bad(format!("it is of run {run}, this is run {}", self.run));
                }
                if self.phase != Phase::Collect(0) {
                    return bad("a second start".into());
                }
                self.total = *steps;
                if let GmRecord::Started { seed, scenario_sha256, .. } = record {
                    self.started = Some((*seed, scenario_sha256.clone()));
                }
                self.begin(1);
            }
            GmRecord::Joined { name, profile, first_step } => match self.members.get_mut(name) {
                Some(m) => {
                    m.first_step = *first_step;
                    m.left_from = None;
                    m.joined = true;
                    if profile.is_some() {
                        m.profile = profile.clone();
                    }
                }
                None => {
                    self.order.push(name.clone());
                    self.members.insert(
                        name.clone(),
                        Member {
                            first_step: *first_step,
                            left_from: None,
                            profile: profile.clone(),
                            joined: true,
                            left_noticed_at: None,
                        },
                    );
                }
            },
            GmRecord::Left { name, from_step } => {
                let next_turns = self.current_step() + 1;
                let Some(m) = self.members.get_mut(name) else { return bad(format!("{name} left but never joined")) };
                m.left_from = Some(*from_step);
                m.left_noticed_at = Some(next_turns);
            }
            GmRecord::Collected { step, actions, absent } => {
                if self.phase != Phase::Collect(*step) {
                    return bad(format!("step {step} collected while the run is at {:?}", self.phase));
                }
                let data = self.steps.entry(*step).or_default();
                data.actions = actions.iter().map(|a| (a.id.agent.clone(), a.clone())).collect();
                data.absent = absent.clone();
                if *step > 1 {
                    self.finalize(*step - 1);
                }
                self.phase = if *step > self.total { Phase::Done } else { Phase::Resolve(*step) };
            }
            GmRecord::Resolved { step, outcomes, notes } => {
                if self.phase != Phase::Resolve(*step) {
                    return bad(format!("step {step} resolved while the run is at {:?}", self.phase));
                }
                let at = self.scenario.start.plus((*step - 1) * self.scenario.step_minutes).label();
                self.world.apply(&at, outcomes, notes);
                let data = self.steps.entry(*step).or_default();
                data.outcomes = outcomes.iter().map(|o| (o.agent.clone(), o.clone())).collect();
                data.resolving = notes.iter().map(|n| (n.agent.clone(), n.usage.clone())).collect();
                self.begin(*step + 1);
            }
        }
        Ok(())
    }

    /// Issues the turns of `step` from what is known now.
    fn begin(&mut self, step: u32) {
        let closing = step > self.total;
        let minutes = self.scenario.step_minutes;
        let start = self.scenario.start.plus((step - 1) * minutes);
        let previous = self.steps.get(&(step - 1)).cloned().unwrap_or_default();
        let previous_start = self.scenario.start.plus(step.saturating_sub(2) * minutes).label();
        let outcomes: Vec<Outcome> = previous.outcomes.values().cloned().collect();
        let roster = self.roster_at(step);
        let mut notices = Vec::new();
        for n in &self.order {
            let m = &self.members[n];
            if m.joined && m.first_step == step && m.left_from.is_none() {
                notices.push(format!("[{}] {n} arrived at the party.", start.label()));
            }
            if m.left_noticed_at == Some(step) && m.left_from.is_some() {
                notices.push(format!("[{}] {n} left the party.", start.label()));
            }
        }
        for n in &previous.absent {
            notices.push(format!("[{previous_start}] {n} was away."));
        }
        let turns = roster
            .iter()
            .map(|n| {
                let mut seen = Vec::new();
                // The first turn tells a participant where it is and that the day begins.
                if self.members[n].first_step == step && (step == 1 || self.members[n].joined) {
                    seen.push(format!("[{}] {}", start.label(), self.scenario.arrival_of(n.as_str())));
                }
                seen.extend(perceptions(n, &previous_start, &outcomes));
                seen.extend(notices.iter().filter(|t| !t.contains(&format!("] {n} "))).cloned());
                let turn = Turn {
                    step,
                    total_steps: self.total,
                    start: start.label(),
                    end: start.plus(minutes).label(),
                    step_minutes: minutes,
                    closing,
                    last_outcome: previous.outcomes.get(n).cloned(),
                    perceptions: seen,
                    roster: roster.clone(),
                };
                (n.clone(), turn)
            })
            .collect();
        self.steps.entry(step).or_default().turns = turns;
        self.phase = Phase::Collect(step);
    }

    /// Completes the trace records of `step` with the desires settled at the start of the next one.
    fn finalize(&mut self, step: u32) {
        let closing = step == self.total;
        let Some(data) = self.steps.get(&step) else { return };
        let next = self.steps.get(&(step + 1));
        let mut records = Vec::new();
        for (name, turn) in &data.turns {
            let absent = data.absent.contains(name);
            let Some(action) = data.actions.get(name) else {
                if absent {
                    records.push(self.record(step, name, turn, None, None));
                }
                continue;
            };
            let Some(outcome) = data.outcomes.get(name) else { continue };
            let settled = next.and_then(|n| n.actions.get(name));
            let mut record = self.record(step, name, turn, Some(outcome), Some(action));
            record.gm = data.resolving.get(name).map(|u| UsageSummary::from_usage(u)).unwrap_or_default();
            record.set_desires(settled.and_then(|a| a.settled.as_ref()), action.acted_on.as_ref());
            if step == 1 {
                record.set_initial(action.settled.as_ref());
            }
            record.set_reasoning(action.reasoning.as_ref(), settled.and_then(|a| a.reasoning.as_ref()));
            if closing {
                if let Some(a) = settled {
                    record.llm = merge_usage(&record.llm, &a.usage);
                }
            }
            records.push(record);
        }
        // Roster order, as the turns were issued.
        let order = &self.order;
        records.sort_by_key(|r| order.iter().position(|n| n.as_str() == r.agent));
        self.trace.extend(records);
    }

    /// The trace record of `name` in `step`, its window and perceptions taken from the turn it was given.
    fn record(
        &self,
        step: u32,
        name: &ParticipantName,
        turn: &Turn,
        outcome: Option<&Outcome>,
        action: Option<&Action>,
    ) -> TraceRecord {
        TraceRecord {
            run: self.run.to_string(),
            step,
            agent: name.to_string(),
            kind: self.kind_of(name).as_str().into(),
            start: turn.start.clone(),
            end: turn.end.clone(),
            action: outcome.map(|o| o.action.clone()).unwrap_or_default(),
            outcome: outcome.map_or_else(|| format!("{name} was away."), |o| o.text.clone()),
            failed: outcome.is_some_and(|o| o.failed),
            absent: outcome.is_none(),
            perceived: turn.perceptions.clone(),
            desires: None,
            expected: None,
            dissatisfaction: None,
            dissatisfaction_by_dimension: None,
            desires_before: None,
            descriptions: None,
            initial_desires: None,
            initial_dissatisfaction: None,
            candidates: None,
            value_updates: None,
            llm: action.map(|a| UsageSummary::from_usage(&a.usage)).unwrap_or_default(),
            gm: UsageSummary::default(),
        }
    }
}

fn merge_usage(summary: &UsageSummary, extra: &[PurposeUsage]) -> UsageSummary {
    let mut all: Vec<PurposeUsage> = summary.by_purpose.values().cloned().collect();
    for e in extra {
        match all.iter_mut().find(|u| u.purpose == e.purpose) {
            Some(u) => u.add(e),
            None => all.push(e.clone()),
        }
    }
    UsageSummary::from_usage(&all)
}
