//! The desire-driven agent (paper section 4): value system plus desire-driven planner.
//!
//! Each turn: settle the previous outcome into the values (rating, reasonableness check, reflection and
//! retry), remember what happened (folding older memories into a summary when they outgrow the budget),
//! decay, describe every value in words, propose N activities, imagine the desire state after each (in
//! parallel), select one. Every call sees the agent's profile p: its environment, profile, goal and one
//! line per trait ("Alice is extremely sociable"), so it can tell how far each desire is from its target.
//! What it proposed, imagined, chose and rated goes into the answer's [`Reasoning`], and so into the trace.

use crate::error::AgentError;
use crate::memory::Memory;
use crate::prompts::render;
use crate::proposal::{self, Proposal};
use crate::schemas;
use crate::values::{DesireState, ValueSystem};
use crate::Decision;
use bus_schema::{
    CandidateRecord, DesireReport, Outcome, PlanRecord, RatingAttempt, Reasoning, Turn, ValueUpdateRecord,
};
use futures::future::try_join_all;
use llm::{ChatMessage, LlmClient, Purpose};
use minijinja::context;
use rand::seq::SliceRandom;
use rand::Rng;
use scenario::{DescriptionMode, Participant, ProposalMode, Scenario};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::collections::HashMap;
use std::sync::Arc;

/// A desire-driven agent's mind.
pub struct D2aMind {
    name: String,
    profile: String,
    scenario: Arc<Scenario>,
    values: ValueSystem,
    llm: LlmClient,
    memory: Memory,
    seed: u64,
    roster: Vec<String>,
    descriptions: Vec<String>,
    description_cache: HashMap<(String, i32), String>,
    last_action: Option<String>,
    plan: String,
}

#[derive(Serialize)]
struct Feeling<'a> {
    dimension: &'a str,
    text: &'a str,
}

#[derive(Deserialize)]
struct Selection {
    choice: usize,
}

#[derive(Deserialize)]
struct Rating {
    reason: String,
    value: i64,
}

#[derive(Deserialize)]
struct YesNo {
    answer: String,
}

impl D2aMind {
    /// A fresh agent with traits and initial values from the scenario or the seed.
    ///
    /// `draws` seeds what the scenario leaves open (traits, initial values): the run seed, or an experiment's
    /// initialisation seed shared by its trials.
    pub fn new(scenario: Arc<Scenario>, me: &Participant, llm: LlmClient, seed: u64, draws: u64) -> Self {
        let values = ValueSystem::new(&scenario, me, draws);
        let mind = Self {
            name: me.name.to_string(),
            profile: me.profile.clone(),
            roster: scenario.participants.iter().map(|p| p.name.to_string()).collect(),
            memory: Memory::new(scenario.d2a.memory_chars),
            scenario,
            values,
            llm,
            seed,
            descriptions: Vec::new(),
            description_cache: HashMap::new(),
            last_action: None,
            plan: String::new(),
        };
        tracing::info!(traits = %mind.trait_lines().join("; "), "the traits every call of mine shows");
        mind
    }

    /// The value system (for inspection and tests).
    pub fn values(&self) -> &ValueSystem {
        &self.values
    }

    /// Current desires with the descriptions last used.
    pub fn report(&self) -> DesireReport {
        self.values.report(&self.descriptions)
    }

    /// What this mind needs to resume after a restart.
    pub fn state(&self) -> crate::snapshot::MindState {
        crate::snapshot::MindState {
            memory: self.memory.recent().cloned().collect(),
            summary: self.memory.summary().to_owned(),
            values: self.values.desires.iter().map(|d| (d.dimension.name.clone(), d.value)).collect(),
            descriptions: self.descriptions.clone(),
            description_cache: self.description_cache.iter().map(|((d, v), t)| (d.clone(), *v, t.clone())).collect(),
            plan: self.plan.clone(),
        }
    }

    /// Resumes from a saved state (dimensions the state does not know keep their initial values).
    pub fn restore(&mut self, state: &crate::snapshot::MindState) {
        self.memory.restore(&state.memory, &state.summary);
        for d in &mut self.values.desires {
            if let Some(v) = state.values.get(&d.dimension.name) {
                d.value = (*v).clamp(0, 10);
            }
        }
        self.descriptions = state.descriptions.clone();
        self.description_cache = state.description_cache.iter().map(|(d, v, t)| ((d.clone(), *v), t.clone())).collect();
        self.plan = state.plan.clone();
    }

    /// Replays a turn this mind answered in an earlier life (from the GM's history), with the same effect
    /// on memory and values as answering it had, without asking the model anything.
    pub fn catch_up(&mut self, turn: &Turn, action: Option<&bus_schema::Action>) {
        self.roster = turn.roster.iter().map(|n| n.to_string()).collect();
        observe(&mut self.memory, &self.scenario, turn);
        let Some(action) = action else { return };
        if let Some(report) = action.acted_on.as_ref().or(action.settled.as_ref()) {
            for d in &mut self.values.desires {
                if let Some(r) = report.readings.iter().find(|r| r.dimension == d.dimension.name) {
                    d.value = r.value.clamp(0, 10);
                }
            }
        }
        if let Some(report) = &action.acted_on {
            self.descriptions = report.readings.iter().map(|r| r.description.clone()).collect();
        }
        if !turn.closing && !action.text.is_empty() {
            self.memory.remember(format!("[{}] {} chose to: {}", turn.start, self.name, action.text));
            self.last_action = Some(action.text.clone());
        }
    }

    /// Answers one turn.
    pub async fn answer(&mut self, turn: &Turn) -> Result<Decision, AgentError> {
        self.roster = turn.roster.iter().map(|n| n.to_string()).collect();
        let mut reasoning = Reasoning::default();
        // Step 1 reports the initial state (the paper's delta^0); later steps the state after the outcome.
        if turn.step > 1 {
            if let Some(outcome) = &turn.last_outcome {
                reasoning.updates = self.settle(outcome).await?;
            }
        }
        let settled = Some(self.values.report(&[]));
        observe(&mut self.memory, &self.scenario, turn);
        if turn.closing {
            return Ok(Decision { text: String::new(), settled, acted_on: None, reasoning: Some(reasoning) });
        }
        self.consolidate().await?;
        self.values.decay(self.seed, &self.name, turn.step);
        self.descriptions = self.describe().await?;
        let acted_on = self.report();
        let steps_per_hour = (60 / turn.step_minutes.max(1)).max(1);
        if self.scenario.d2a.hourly_plan && (turn.step - 1).is_multiple_of(steps_per_hour) {
            self.plan = self.replan(turn).await?;
        }
        let (text, plan) = self.plan(turn).await?;
        reasoning.plan = Some(plan);
        self.memory.remember(format!("[{}] {} chose to: {}", turn.start, self.name, text));
        self.last_action = Some(text.clone());
        Ok(Decision { text, settled, acted_on: Some(acted_on), reasoning: Some(reasoning) })
    }

    /// Folds the oldest memories into the running summary when the memory has outgrown its budget.
    async fn consolidate(&mut self) -> Result<(), AgentError> {
        let Some(fold) = self.memory.to_fold() else { return Ok(()) };
        let summary = if fold.lines.is_empty() {
            fold.summary.clone()
        } else {
            let prompt = render(
                "summarize",
                context! { name => self.name, summary => fold.summary, lines => fold.lines, max_chars => fold.max_chars },
            )?;
            let tokens = (fold.max_chars / 3).clamp(32, 1024) as u32;
            self.llm.text(Purpose::Summarize, self.ask(prompt)?, tokens).await?
        };
        self.memory.fold(&fold, &summary);
        Ok(())
    }

    /// One line per trait and its degree, as the reference shows them in every call.
    fn trait_lines(&self) -> Vec<String> {
        self.values
            .desires
            .iter()
            .map(|d| format!("{} is {} {}", self.name, d.degree.word(), d.dimension.trait_word))
            .collect()
    }

    fn system(&self) -> Result<ChatMessage, AgentError> {
        let goal = &self.scenario.d2a.goal;
        Ok(ChatMessage::system(render(
            "d2a_system",
            context! { name => self.name, environment => self.scenario.environment, profile => self.profile,
            traits => self.trait_lines(), goal => goal, facilities => self.scenario.facilities, roster => self.roster },
        )?))
    }

    fn ask(&self, user: String) -> Result<Vec<ChatMessage>, AgentError> {
        Ok(vec![self.system()?, ChatMessage::user(user)])
    }

    // ---- Qualitative value description ----

    async fn describe(&mut self) -> Result<Vec<String>, AgentError> {
        let mode = self.scenario.d2a.description;
        let this = &*self;
        let missing: Vec<&DesireState> = this
            .values
            .desires
            .iter()
            .filter(|d| {
                mode == DescriptionMode::Llm
                    && !this.description_cache.contains_key(&(d.dimension.name.clone(), d.value))
            })
            .collect();
        let fresh = try_join_all(missing.iter().map(|d| async move {
            let prompt = render(
                "describe",
                context! { anchor => d.dimension.description, name => this.name, dimension => d.dimension.name, value => d.value },
            )?;
            let text = this.llm.text(Purpose::Describe, this.ask(prompt)?, 48).await?;
            Ok::<_, AgentError>(((d.dimension.name.clone(), d.value), first_sentence(&text)))
        }))
        .await?;
        self.description_cache.extend(fresh);
        Ok(self
            .values
            .desires
            .iter()
            .map(|d| match mode {
                DescriptionMode::Llm => self.description_cache[&(d.dimension.name.clone(), d.value)].clone(),
                DescriptionMode::Table => table_description(&self.name, d),
                DescriptionMode::Numbers => number_description(d),
            })
            .collect())
    }

    fn feelings(&self) -> Vec<Feeling<'_>> {
        self.values
            .desires
            .iter()
            .zip(&self.descriptions)
            .map(|(d, text)| Feeling { dimension: &d.dimension.name, text })
            .collect()
    }

    /// The planning ablation: an hourly plan rewritten from the current desire states.
    async fn replan(&self, turn: &Turn) -> Result<String, AgentError> {
        let prompt = render(
            "plan",
            context! { name => self.name, start => turn.start, desires => self.feelings(), plan => self.plan },
        )?;
        Ok(self.llm.text(Purpose::Plan, self.ask(prompt)?, 120).await?)
    }

    // ---- Desire-driven planner ----

    /// Proposes, imagines and selects; returns the chosen action and the record of how it was chosen.
    async fn plan(&self, turn: &Turn) -> Result<(String, PlanRecord), AgentError> {
        let width = self.scenario.d2a.width as usize;
        let feelings = self.feelings();
        // The people present, in an order drawn per step: a model's bias for the first option listed then
        // favours no one in particular (a small model otherwise names the same person every step).
        let mut others: Vec<&str> = self.roster.iter().map(String::as_str).filter(|n| *n != self.name).collect();
        let mut rng = crate::random::rng_for(self.seed, &self.name, turn.step, "companions");
        others.shuffle(&mut rng);
        let slots = match self.scenario.d2a.proposal {
            ProposalMode::Free => proposal::free(width),
            ProposalMode::Slots => proposal::slots(width, &others, rng.random_range(0..=others.len())),
        };
        let labels: Vec<&str> = slots.iter().map(|s| s.key.as_str()).collect();
        let slotted = self.scenario.d2a.proposal == ProposalMode::Slots && width > 1;
        let recent: Vec<&String> = self.memory.recent().collect();
        let base = context! { name => self.name, start => turn.start, end => turn.end, minutes => turn.step_minutes,
        memory => recent, summary => self.memory.summary(), desires => feelings, width => width, plan => self.plan,
        others => others, labels => labels, slotted => slotted, example => proposal::example(&slots) };

        let proposal: Proposal = self
            .llm
            .json_checked(
                Purpose::Proposal,
                self.ask(render("propose", &base)?)?,
                &proposal::schema(&slots),
                70 * width as u32 + 40,
                |p: &Proposal| p.candidates(&slots).check(),
            )
            .await?;
        let proposal::Candidates { usable: candidates, problems } = proposal.candidates(&slots);
        if !problems.is_empty() {
            tracing::warn!(?problems, kept = candidates.len(), "some proposed activities were unusable and left out");
        }
        if let [only] = candidates.as_slice() {
            let record = CandidateRecord { activity: only.clone(), imagined: Vec::new() };
            return Ok((only.clone(), PlanRecord { candidates: vec![record], choice: None }));
        }

        let dims: Vec<&str> = self.values.desires.iter().map(|d| d.dimension.name.as_str()).collect();
        let imagine_schema = schemas::imagine(&dims);
        let keys = format!("{{{}}}", dims.iter().map(|d| format!("\"{d}\": \"...\"")).collect::<Vec<_>>().join(", "));
        let imagined: Vec<HashMap<String, String>> = try_join_all(candidates.iter().map(|activity| {
            let prompt =
                render("imagine", context! { ..base.clone(), ..context! { activity => activity, keys => keys } });
            let schema = &imagine_schema;
            let dims = &dims;
            async move {
                let messages = self.ask(prompt?)?;
                let states = self.llm.json(Purpose::Imagine, messages, schema, 28 * dims.len() as u32 + 30).await?;
                Ok::<_, AgentError>(states)
            }
        }))
        .await?;

        let records: Vec<CandidateRecord> = candidates
            .iter()
            .zip(&imagined)
            .map(|(activity, states)| CandidateRecord {
                activity: activity.clone(),
                imagined: dims.iter().map(|d| (d.to_string(), states.get(*d).cloned().unwrap_or_default())).collect(),
            })
            .collect();
        let candidates_ctx: Vec<_> = records
            .iter()
            .map(|c| {
                let states: Vec<_> = c.imagined.iter().map(|(d, text)| json!({"dimension": d, "text": text})).collect();
                json!({"activity": c.activity, "states": states})
            })
            .collect();
        let select_schema = schemas::select(candidates.len());
        let prompt = render("select", context! { ..base, ..context! { candidates => candidates_ctx } })?;
        let selection: Selection = self
            .llm
            .json_checked(Purpose::Select, self.ask(prompt)?, &select_schema, 16, |s: &Selection| {
                (1..=candidates.len())
                    .contains(&s.choice)
                    .then_some(())
                    .ok_or_else(|| format!("choice must be 1 to {}", candidates.len()))
            })
            .await?;
        let chosen = candidates[selection.choice - 1].clone();
        Ok((chosen, PlanRecord { candidates: records, choice: Some(selection.choice as u32) }))
    }

    // ---- Value update ----

    async fn settle(&mut self, outcome: &Outcome) -> Result<Vec<ValueUpdateRecord>, AgentError> {
        let retries = self.scenario.d2a.value_update_retries;
        let updated = try_join_all(self.values.desires.iter().map(|d| self.update_one(d, outcome, retries))).await?;
        for (d, update) in self.values.desires.iter_mut().zip(&updated) {
            d.value = update.value;
        }
        Ok(updated)
    }

    /// Rates one dimension after the outcome and checks every rating, an unchanged one too (as the
    /// reference does); a rating judged unreasonable is reflected on and re-rated.
    async fn update_one(
        &self,
        d: &DesireState,
        outcome: &Outcome,
        retries: u32,
    ) -> Result<ValueUpdateRecord, AgentError> {
        let previous = d.value;
        let mut reflections: Vec<String> = Vec::new();
        let mut record =
            ValueUpdateRecord { dimension: d.dimension.name.clone(), previous, value: previous, attempts: Vec::new() };
        for round in 0..=retries {
            let (value, reason) = self.rate(d, outcome, &reflections).await?;
            let reasonable = self.reasonable(d, outcome, previous, value).await?;
            let mut attempt = RatingAttempt { value, reason, reasonable, reflection: None };
            record.value = value;
            if !reasonable && round < retries {
                let reflection = self.reflect(d, outcome, previous, value).await?;
                attempt.reflection = Some(reflection.clone());
                reflections.push(reflection);
            }
            record.attempts.push(attempt);
            if reasonable {
                break;
            }
        }
        Ok(record)
    }

    fn event_context(&self, d: &DesireState, outcome: &Outcome) -> minijinja::Value {
        context! { anchor => d.dimension.description, name => self.name, dimension => d.dimension.name,
        action => outcome.action, outcome => outcome.text }
    }

    async fn rate(
        &self,
        d: &DesireState,
        outcome: &Outcome,
        reflections: &[String],
    ) -> Result<(i32, String), AgentError> {
        let prompt = render(
            "rate",
            context! { ..self.event_context(d, outcome), ..context! { previous => d.value, reflections => reflections } },
        )?;
        let schema = schemas::value_update();
        let rating: Rating = self
            .llm
            .json_checked(Purpose::ValueUpdate, self.ask(prompt)?, &schema, 90, |r: &Rating| {
                (0..=10)
                    .contains(&r.value)
                    .then_some(())
                    .ok_or_else(|| format!("{} is not on the 0 to 10 scale", r.value))
            })
            .await?;
        Ok((rating.value as i32, rating.reason.trim().to_owned()))
    }

    async fn reasonable(
        &self,
        d: &DesireState,
        outcome: &Outcome,
        previous: i32,
        current: i32,
    ) -> Result<bool, AgentError> {
        let prompt = render(
            "check",
            context! { ..self.event_context(d, outcome), ..context! { previous => previous, current => current } },
        )?;
        let schema = schemas::check();
        let answer: YesNo = self
            .llm
            .json_checked(Purpose::Check, self.ask(prompt)?, &schema, 16, |a: &YesNo| {
                matches!(a.answer.trim().to_lowercase().trim_matches(|c| c == '(' || c == ')'), "a" | "b")
                    .then_some(())
                    .ok_or_else(|| format!("{:?} is neither a nor b", a.answer))
            })
            .await?;
        Ok(answer.answer.to_lowercase().contains('a'))
    }

    async fn reflect(
        &self,
        d: &DesireState,
        outcome: &Outcome,
        previous: i32,
        current: i32,
    ) -> Result<String, AgentError> {
        let prompt = render(
            "reflect",
            context! { ..self.event_context(d, outcome), ..context! { previous => previous, current => current } },
        )?;
        Ok(self.llm.text(Purpose::Reflect, self.ask(prompt)?, 80).await?)
    }
}

/// Remembers what the turn tells, time-stamped as every memory is (`[09:20 AM] ...`): the outcome of my
/// last action and what I perceived of the others (the GM stamps perceptions itself).
pub fn observe(memory: &mut Memory, scenario: &Scenario, turn: &Turn) {
    if let Some(o) = &turn.last_outcome {
        let at = scenario.start.plus(o.step.saturating_sub(1).saturating_mul(scenario.step_minutes)).label();
        memory.remember(format!("[{at}] {}", o.text));
    }
    for p in &turn.perceptions {
        memory.remember(p.clone());
    }
}

/// The table ablation's fixed sentence for a dimension at a value: an intensity word per value and the
/// dimension's feeling, in our own words ("Alice feels quite hungry").
pub fn table_description(name: &str, d: &DesireState) -> String {
    const LEVELS: [&str; 11] = [
        "not at all",
        "hardly",
        "barely",
        "a little",
        "somewhat",
        "moderately",
        "fairly",
        "quite",
        "very",
        "extremely",
        "completely",
    ];
    format!("{name} feels {} {}.", LEVELS[d.value.clamp(0, 10) as usize], d.dimension.feeling())
}

/// The numbers ablation: the bare value with its scale and direction.
pub fn number_description(d: &DesireState) -> String {
    let better = if d.dimension.lower_is_better { "lower" } else { "higher" };
    format!("{} out of 10 (10 = completely {}; {better} is better)", d.value, d.dimension.feeling())
}

fn first_sentence(text: &str) -> String {
    let line = text.lines().map(str::trim).find(|l| !l.is_empty()).unwrap_or("");
    line.chars().take(200).collect()
}
