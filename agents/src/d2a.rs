//! The desire-driven agent (paper section 4): value system plus desire-driven planner.
//!
//! Each turn: settle the previous outcome into the values (rating, reasonableness check, reflection and
//! retry), decay, describe every value in words, propose N activities, imagine the desire state after each
//! (in parallel), select one.

use crate::error::AgentError;
use crate::memory::Memory;
use crate::prompts::render;
use crate::proposal::{self, Proposal};
use crate::schemas;
use crate::values::{DesireState, ValueSystem};
use crate::Decision;
use bus_schema::{DesireReport, Outcome, Turn};
use futures::future::try_join_all;
use llm::{ChatMessage, LlmClient, Purpose};
use minijinja::context;
use rand::seq::SliceRandom;
use rand::Rng;
use scenario::{DescriptionMode, Participant, Scenario};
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
    #[allow(dead_code)]
    reason: String,
    value: i64,
}

#[derive(Deserialize)]
struct YesNo {
    answer: String,
}

impl D2aMind {
    /// A fresh agent with traits and initial values from the scenario or the seed.
    pub fn new(scenario: Arc<Scenario>, me: &Participant, llm: LlmClient, seed: u64) -> Self {
        let values = ValueSystem::new(&scenario, me, seed);
        Self {
            name: me.name.to_string(),
            profile: me.profile.clone(),
            roster: scenario.participants.iter().map(|p| p.name.to_string()).collect(),
            scenario,
            values,
            llm,
            memory: Memory::default(),
            seed,
            descriptions: Vec::new(),
            description_cache: HashMap::new(),
            last_action: None,
            plan: String::new(),
        }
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
            memory: self.memory.all().cloned().collect(),
            values: self.values.desires.iter().map(|d| (d.dimension.name.clone(), d.value)).collect(),
            descriptions: self.descriptions.clone(),
            description_cache: self.description_cache.iter().map(|((d, v), t)| (d.clone(), *v, t.clone())).collect(),
            plan: self.plan.clone(),
        }
    }

    /// Resumes from a saved state (dimensions the state does not know keep their initial values).
    pub fn restore(&mut self, state: &crate::snapshot::MindState) {
        self.memory.replace(&state.memory);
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
        observe(&mut self.memory, turn);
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
        let settled = if turn.step > 1 {
            if let Some(outcome) = &turn.last_outcome {
                self.settle(outcome).await?;
            }
            Some(self.values.report(&[]))
        } else {
            None
        };
        observe(&mut self.memory, turn);
        if turn.closing {
            return Ok(Decision { text: String::new(), settled, acted_on: None });
        }
        self.values.decay(self.seed, &self.name, turn.step);
        self.descriptions = self.describe().await?;
        let acted_on = self.report();
        let steps_per_hour = (60 / turn.step_minutes.max(1)).max(1);
        if self.scenario.d2a.hourly_plan && (turn.step - 1).is_multiple_of(steps_per_hour) {
            self.plan = self.replan(turn).await?;
        }
        let text = self.plan(turn).await?;
        self.memory.remember(format!("[{}] {} chose to: {}", turn.start, self.name, text));
        self.last_action = Some(text.clone());
        Ok(Decision { text, settled, acted_on: Some(acted_on) })
    }

    fn system(&self) -> Result<ChatMessage, AgentError> {
        let goal = &self.scenario.d2a.goal;
        Ok(ChatMessage::system(render(
            "d2a_system",
            context! { name => self.name, environment => self.scenario.environment, profile => self.profile,
            goal => goal, facilities => self.scenario.facilities, roster => self.roster },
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
                DescriptionMode::Table => {
                    format!("{} on a scale where {}", d.value, lowercase_first(&d.dimension.description))
                }
                DescriptionMode::Numbers => format!("{} out of 10", d.value),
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

    async fn plan(&self, turn: &Turn) -> Result<String, AgentError> {
        let width = self.scenario.d2a.width as usize;
        let memory = self.memory.recall(&self.name);
        let feelings = self.feelings();
        // The people present and "alone", in an order drawn per step: a model's bias for the first option
        // listed then favours no one in particular (a small model otherwise names the same person every step).
        let mut others: Vec<&str> = self.roster.iter().map(String::as_str).filter(|n| *n != self.name).collect();
        let mut rng = crate::random::rng_for(self.seed, &self.name, turn.step, "companions");
        others.shuffle(&mut rng);
        let slots = proposal::slots(width, &others, rng.random_range(0..=others.len()));
        let labels: Vec<&str> = slots.iter().map(|s| s.key.as_str()).collect();
        let base = context! { name => self.name, start => turn.start, end => turn.end, minutes => turn.step_minutes,
        memory => memory, desires => feelings, width => width, plan => self.plan, others => others,
        labels => labels, example => proposal::example(&slots) };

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
            return Ok(only.clone());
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

        let candidates_ctx: Vec<_> = candidates
            .iter()
            .zip(&imagined)
            .map(|(activity, states)| {
                let states: Vec<_> = dims
                    .iter()
                    .map(|d| json!({"dimension": d, "text": states.get(*d).map(String::as_str).unwrap_or("")}))
                    .collect();
                json!({"activity": activity, "states": states})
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
        Ok(candidates[selection.choice - 1].clone())
    }

    // ---- Value update ----

    async fn settle(&mut self, outcome: &Outcome) -> Result<(), AgentError> {
        let retries = self.scenario.d2a.value_update_retries;
        let updated = try_join_all(self.values.desires.iter().map(|d| self.update_one(d, outcome, retries))).await?;
        for (d, value) in self.values.desires.iter_mut().zip(updated) {
            d.value = value;
        }
        Ok(())
    }

    /// Rates one dimension after the outcome; a change judged unreasonable is reflected on and re-rated.
    async fn update_one(&self, d: &DesireState, outcome: &Outcome, retries: u32) -> Result<i32, AgentError> {
        let previous = d.value;
        let mut reflections: Vec<String> = Vec::new();
        let mut rating = previous;
        for round in 0..=retries {
            rating = self.rate(d, outcome, &reflections).await?;
            if rating == previous || self.reasonable(d, outcome, previous, rating).await? {
                return Ok(rating);
            }
            if round < retries {
                reflections.push(self.reflect(d, outcome, previous, rating).await?);
            }
        }
        Ok(rating)
    }

    fn event_context(&self, d: &DesireState, outcome: &Outcome) -> minijinja::Value {
        context! { anchor => d.dimension.description, name => self.name, dimension => d.dimension.name,
        action => outcome.action, outcome => outcome.text }
    }

    async fn rate(&self, d: &DesireState, outcome: &Outcome, reflections: &[String]) -> Result<i32, AgentError> {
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
        Ok(rating.value as i32)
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

/// Remembers what the turn tells: the outcome of my last action and what I perceived of the others.
pub fn observe(memory: &mut Memory, turn: &Turn) {
    if let Some(o) = &turn.last_outcome {
        memory.remember(format!("[step {}] {}", o.step, o.text));
    }
    for p in &turn.perceptions {
        memory.remember(p.clone());
    }
}

fn first_sentence(text: &str) -> String {
    let line = text.lines().map(str::trim).find(|l| !l.is_empty()).unwrap_or("");
    line.chars().take(200).collect()
}

fn lowercase_first(s: &str) -> String {
    let mut c = s.chars();
    c.next().map(|f| f.to_lowercase().chain(c).collect()).unwrap_or_default()
}
