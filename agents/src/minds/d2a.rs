//! The desire-driven agent (paper section 4): the value system ([`ValueTracker`]) plus the desire-driven
//! planner.
//!
//! Each turn: settle the previous outcome into the values (rating, reasonableness check, reflection and
//! retry), remember what happened (folding older memories into a summary when they outgrow the budget),
//! decay, describe every value in words, propose N activities, imagine the desire state after each (in
//! parallel; an analysis of how each desire would change first, then the states), select one (seeing the
//! analyses and the states). Every call sees the agent's profile p: its environment, profile, goal and one
//! line per trait ("Alice is extremely sociable"), so it can tell how far each desire is from its target.
//! What it proposed, imagined, chose and rated goes into the answer's [`bus_schema::Reasoning`], and so into the trace.

use crate::error::AgentError;
use crate::memory::{observe, Memory};
use crate::prompts::render;
use crate::proposal::{self, Proposal};
use crate::schemas;
use crate::snapshot::MindState;
use crate::tracker::ValueTracker;
use crate::values::ValueSystem;
use crate::Decision;
use bus_schema::{CandidateRecord, DesireReport, PlanRecord, Turn};
use futures::future::try_join_all;
use llm::{LlmClient, LlmError, Purpose};
use minijinja::context;
use rand::seq::SliceRandom;
use rand::Rng;
use scenario::{Participant, ProposalMode, Scenario};
use serde::Deserialize;
use serde_json::json;
use std::collections::HashMap;
use std::sync::Arc;

/// A desire-driven agent's mind.
#[derive(Clone)]
pub struct D2aMind {
    name: String,
    scenario: Arc<Scenario>,
    tracker: ValueTracker,
    llm: LlmClient,
    memory: Memory,
    seed: u64,
    plan: String,
}

#[derive(Deserialize)]
struct Selection {
    choice: usize,
}

impl D2aMind {
    /// A fresh agent with traits and initial values from the scenario or the seed.
    ///
    /// `draws` seeds what the scenario leaves open (traits, initial values): the run seed, or an experiment's
    /// initialisation seed shared by its trials.
    pub fn new(scenario: Arc<Scenario>, me: &Participant, llm: LlmClient, seed: u64, draws: u64) -> Self {
        let mut tracker = ValueTracker::new(scenario.clone(), me, llm.clone(), seed, draws);
        tracker.describe_ahead(true);
        tracing::info!(traits = %tracker.trait_lines().join("; "), "the traits every call of mine shows");
        Self {
            name: me.name.to_string(),
            memory: Memory::new(scenario.d2a.memory_chars),
            scenario,
            tracker,
            llm,
            seed,
            plan: String::new(),
        }
    }

    /// Where the agent reports what it is doing within a turn.
    pub fn report_phases_to(&mut self, phase: crate::phase::PhaseReporter) {
        self.tracker.report_phases_to(phase);
    }

    /// The value system (for inspection and tests).
    pub fn values(&self) -> &ValueSystem {
        &self.tracker.values
    }

    /// Current desires with the descriptions last used.
    pub fn report(&self) -> DesireReport {
        self.tracker.report()
    }

    /// What this mind needs to resume after a restart.
    pub fn state(&self) -> MindState {
        MindState { tracker: Some(self.tracker.state()), plan: self.plan.clone(), ..MindState::of_memory(&self.memory) }
    }

    /// Resumes from a saved state.
    pub fn restore(&mut self, state: &MindState) {
        state.restore_memory(&mut self.memory);
        if let Some(t) = &state.tracker {
            self.tracker.restore(t);
        }
        self.plan = state.plan.clone();
    }

    /// Replays a turn this mind answered in an earlier life (from the GM's history), with the same effect
    /// on memory and values as answering it had, without asking the model anything.
    pub fn catch_up(&mut self, turn: &Turn, action: Option<&bus_schema::Action>) {
        self.tracker.set_roster(turn.roster.iter().map(|n| n.to_string()).collect());
        observe(&mut self.memory, &self.scenario, turn);
        let Some(action) = action else { return };
        if let Some(report) = action.acted_on.as_ref().or(action.settled.as_ref()) {
            self.tracker.adopt(report, action.acted_on.is_some());
        }
        if !turn.closing && !action.text.is_empty() {
            self.memory.remember(format!("[{}] {} chose to: {}", turn.start, self.name, action.text));
        }
    }

    /// Answers one turn.
    pub async fn answer(&mut self, turn: &Turn) -> Result<Decision, AgentError> {
        let (mut reasoning, settled) = self.tracker.begin_turn(turn).await?;
        let settled = Some(settled);
        observe(&mut self.memory, &self.scenario, turn);
        if turn.closing {
            return Ok(Decision { text: String::new(), settled, acted_on: None, reasoning: Some(reasoning) });
        }
        self.consolidate().await?;
        self.tracker.decay(turn.step);
        self.tracker.describe().await?;
        let acted_on = self.report();
        let steps_per_hour = (60 / turn.step_minutes.max(1)).max(1);
        if self.scenario.d2a.hourly_plan && (turn.step - 1).is_multiple_of(steps_per_hour) {
            self.plan = self.replan(turn).await?;
        }
        let (text, plan) = self.plan(turn).await?;
        reasoning.plan = Some(plan);
        self.memory.remember(format!("[{}] {} chose to: {}", turn.start, self.name, text));
        Ok(Decision { text, settled, acted_on: Some(acted_on), reasoning: Some(reasoning) })
    }

    /// Folds the oldest memories into the running summary when the memory has outgrown its budget.
    async fn consolidate(&mut self) -> Result<(), AgentError> {
        let Some(fold) = self.memory.to_fold() else { return Ok(()) };
        self.tracker.phase().set("summarizing memory");
        let summary = if fold.lines.is_empty() {
            fold.summary.clone()
        } else {
            let prompt = render(
                "summarize",
                context! { name => self.name, summary => fold.summary, lines => fold.lines, max_chars => fold.max_chars },
            )?;
            let tokens = (fold.max_chars / 3).clamp(32, 1024) as u32;
            self.llm.text(Purpose::Summarize, self.tracker.ask(prompt)?, tokens).await?
        };
        self.memory.fold(&fold, &summary);
        Ok(())
    }

    /// The planning ablation: an hourly plan rewritten from the current desire states.
    async fn replan(&self, turn: &Turn) -> Result<String, AgentError> {
        let prompt = render(
            "plan",
            context! { name => self.name, start => turn.start, desires => self.tracker.feelings(), plan => self.plan },
        )?;
        Ok(self.llm.text(Purpose::Plan, self.tracker.ask(prompt)?, 120).await?)
    }

    // ---- Desire-driven planner ----

    /// Proposes, imagines and selects; returns the chosen action and the record of how it was chosen.
    async fn plan(&self, turn: &Turn) -> Result<(String, PlanRecord), AgentError> {
        let width = self.scenario.d2a.width as usize;
        let feelings = self.tracker.feelings();
        // The people present, in an order drawn per step: a model's bias for the first option listed then
        // favours no one in particular (a small model otherwise names the same person every step).
        let mut others: Vec<&str> =
            self.tracker.roster().iter().map(String::as_str).filter(|n| *n != self.name).collect();
        let mut rng = crate::random::rng_for(self.seed, &self.name, turn.step, "companions");
        others.shuffle(&mut rng);
        let mode = self.scenario.d2a.proposal.unwrap_or(ProposalMode::Free);
        let slots = match mode {
            ProposalMode::Free => proposal::free(width),
            ProposalMode::Slots => proposal::slots(width, &others, rng.random_range(0..=others.len())),
        };
        let labels: Vec<&str> = slots.iter().map(|s| s.key.as_str()).collect();
        let slotted = mode == ProposalMode::Slots && width > 1;
        // The aids for small models (company slots): activities chosen from the scenario's menu, dealt
        // afresh each step, and none that repeats the last step's.
        // (The menu only on a small model: `--proposal slots` on a server keeps its verb-first grammar.)
        let menu: Vec<String> = if slotted && self.llm.small_model() {
            self.scenario.menu().into_iter().map(|a| a.imperative).collect()
        } else {
            Vec::new()
        };
        let choices = if menu.len() >= width { proposal::deal(&menu, width, &mut rng) } else { Vec::new() };
        let choice_lists: Vec<(&str, &Vec<String>)> = labels.iter().copied().zip(&choices).collect();
        let repeat_of = if slotted { self.memory.last_choice(&self.name) } else { None };
        let recent: Vec<&String> = self.memory.recent().collect();
        let base = context! { name => self.name, start => turn.start, end => turn.end, minutes => turn.step_minutes,
        memory => recent, summary => self.memory.summary(), desires => feelings, width => width, plan => self.plan,
        others => others, labels => labels, slotted => slotted, example => proposal::example(&slots),
        choices => choice_lists };

        let phase = self.tracker.phase();
        phase.set("proposing");
        let proposal: Proposal = match self
            .llm
            .json_checked(
                Purpose::Proposal,
                self.tracker.ask(render("propose", &base)?)?,
                &proposal::schema(&slots, &choices),
                70 * width as u32 + 40,
                |p: &Proposal| p.candidates(&slots).without_repeat(repeat_of).check(),
            )
            .await
        {
            Ok(proposal) => proposal,
            // No usable activity even after the re-ask (a small model copying the placeholders): staying put
            // is the one candidate. Exiting would only restart the process into the same answer.
            Err(LlmError::Malformed { reason, .. }) => {
                tracing::warn!(step = turn.step, %reason, "no usable proposal from the model; staying put");
                let only = format!("{} stays put", self.name);
                let record = CandidateRecord { activity: only.clone(), imagined: Vec::new() };
                return Ok((only, PlanRecord { candidates: vec![record], choice: None }));
            }
            Err(e) => return Err(e.into()),
        };
        let proposal::Candidates { usable: candidates, problems } =
            proposal.candidates(&slots).without_repeat(repeat_of);
        if !problems.is_empty() {
            tracing::warn!(?problems, kept = candidates.len(), "some proposed activities were unusable and left out");
        }
        if let [only] = candidates.as_slice() {
            let record = CandidateRecord { activity: only.clone(), imagined: Vec::new() };
            return Ok((only.clone(), PlanRecord { candidates: vec![record], choice: None }));
        }

        let dims: Vec<&str> = self.tracker.values.desires.iter().map(|d| d.dimension.name.as_str()).collect();
        let imagine_schema = schemas::imagine(&dims);
        let keys = format!(
            "{{\"{}\": \"...\", {}}}",
            schemas::ANALYSIS_KEY,
            dims.iter().map(|d| format!("\"{d}\": \"...\"")).collect::<Vec<_>>().join(", ")
        );
        let imagining = phase.counter("imagining", candidates.len());
        let imagining = &imagining;
        // None for a candidate whose imagination is unusable even after the re-ask: it is weighed without
        // one (exiting would only restart the process into the same answer).
        let imagined: Vec<Option<HashMap<String, String>>> = try_join_all(candidates.iter().map(|activity| {
            let prompt =
                render("imagine", context! { ..base.clone(), ..context! { activity => activity, keys => keys } });
            let schema = &imagine_schema;
            let dims = &dims;
            async move {
                let messages = self.tracker.ask(prompt?)?;
                // Room for the analysis (about 250 tokens) before the states.
                let answer = self.llm.json(Purpose::Imagine, messages, schema, 40 * dims.len() as u32 + 300).await;
                imagining.tick();
                match answer {
                    Ok(states) => Ok(Some(states)),
                    Err(LlmError::Malformed { reason, .. }) => {
                        tracing::warn!(step = turn.step, %activity, %reason,
                                       "no usable imagination of a candidate from the model; weighing it without one");
                        Ok(None)
                    }
                    Err(e) => Err(AgentError::from(e)),
                }
            }
        }))
        .await?;

        let records: Vec<CandidateRecord> = candidates
            .iter()
            .zip(&imagined)
            .map(|(activity, states)| CandidateRecord {
                activity: activity.clone(),
                imagined: states
                    .iter()
                    .flat_map(|states| {
                        dims.iter().map(|d| (d.to_string(), states.get(*d).cloned().unwrap_or_default()))
                    })
                    .collect(),
            })
            .collect();
        let candidates_ctx: Vec<_> = records
            .iter()
            .zip(&imagined)
            .map(|(c, states)| {
                let analysis = states.as_ref().and_then(|s| s.get(schemas::ANALYSIS_KEY)).map_or("", |a| a.trim());
                if !analysis.is_empty() {
                    tracing::info!(step = turn.step, activity = %c.activity, %analysis, "imagined");
                }
                let states: Vec<_> = c.imagined.iter().map(|(d, text)| json!({"dimension": d, "text": text})).collect();
                json!({"activity": c.activity, "analysis": analysis, "states": states})
            })
            .collect();
        phase.set("selecting");
        let select_schema = schemas::select(candidates.len());
        let prompt = render("select", context! { ..base, ..context! { candidates => candidates_ctx } })?;
        let selection = self
            .llm
            .json_checked(Purpose::Select, self.tracker.ask(prompt)?, &select_schema, 16, |s: &Selection| {
                (1..=candidates.len())
                    .contains(&s.choice)
                    .then_some(())
                    .ok_or_else(|| format!("choice must be 1 to {}", candidates.len()))
            })
            .await;
        match selection {
            Ok(selection) => {
                let chosen = candidates[selection.choice - 1].clone();
                Ok((chosen, PlanRecord { candidates: records, choice: Some(selection.choice as u32) }))
            }
            // No usable choice even after the re-ask: one candidate drawn from the seed (the first proposed
            // would favour the model's first idea), recorded as no choice.
            Err(LlmError::Malformed { reason, .. }) => {
                let mut rng = crate::random::rng_for(self.seed, &self.name, turn.step, "fallback choice");
                let chosen = candidates[rng.random_range(0..candidates.len())].clone();
                tracing::warn!(step = turn.step, %reason, %chosen, "no usable choice from the model; acting on a drawn candidate");
                Ok((chosen, PlanRecord { candidates: records, choice: None }))
            }
            Err(e) => Err(e.into()),
        }
    }
}
