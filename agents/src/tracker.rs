//! The value system with its model procedures (paper section 4.1-4.2): decay, describing each value in
//! words, and settling an outcome into the values (a rating, a "reasonable?" check on every rating, a
//! reflection and a new rating when the check says no).
//!
//! The desire-driven agent reasons with it; a baseline in a desire-driven role carries it hidden (section
//! 6.3.2): the tracker's calls are its own, and nothing of it reaches the baseline's prompts.

use crate::error::AgentError;
use crate::prompts::render;
use crate::schemas;
use crate::values::{DesireState, ValueSystem};
use bus_schema::{DesireReport, Outcome, RatingAttempt, Reasoning, Turn, ValueUpdateRecord};
use futures::future::try_join_all;
use llm::{ChatMessage, LlmClient, LlmError, Purpose};
use minijinja::context;
use scenario::{DescriptionMode, Participant, Scenario};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

#[derive(Deserialize)]
struct Rating {
    reason: String,
    value: i64,
}

/// What a rating judges: the agent's own outcome and what else it observed in those minutes.
#[derive(Clone, Copy)]
struct Event<'a> {
    outcome: &'a Outcome,
    others: &'a [String],
}

#[derive(Deserialize)]
struct YesNo {
    answer: String,
}

/// One dimension's description as the planner's prompts list it.
#[derive(Debug, Serialize)]
pub struct Feeling<'a> {
    /// The dimension.
    pub dimension: &'a str,
    /// How the agent feels in it.
    pub text: &'a str,
}

/// One agent's desires and the model calls that keep them.
#[derive(Clone)]
pub struct ValueTracker {
    name: String,
    profile: String,
    scenario: Arc<Scenario>,
    /// The values (public for inspection and tests).
    pub values: ValueSystem,
    llm: LlmClient,
    seed: u64,
    roster: Vec<String>,
    descriptions: Vec<String>,
    description_cache: HashMap<(String, i32), String>,
    /// Whether a rating's description is asked for beside its check (see [`Self::describe_ahead`]).
    describe_ahead: bool,
    phase: crate::phase::PhaseReporter,
}

/// What a tracker needs to resume after a restart.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrackerState {
    /// Desire values by dimension.
    pub values: BTreeMap<String, i32>,
    /// The descriptions last made, in dimension order.
    pub descriptions: Vec<String>,
    /// Cached descriptions, as (dimension, value, text).
    pub description_cache: Vec<(String, i32, String)>,
}

impl ValueTracker {
    /// Traits and initial values from the scenario, or drawn from `draws` where it leaves them open.
    pub fn new(scenario: Arc<Scenario>, me: &Participant, llm: LlmClient, seed: u64, draws: u64) -> Self {
        Self {
            name: me.name.to_string(),
            profile: me.profile.clone(),
            values: ValueSystem::new(&scenario, me, draws),
            roster: scenario.participants.iter().map(|p| p.name.to_string()).collect(),
            scenario,
            llm,
            seed,
            descriptions: Vec::new(),
            description_cache: HashMap::new(),
            describe_ahead: false,
            phase: crate::phase::PhaseReporter::default(),
        }
    }

    /// For a mind that describes its values every turn (D2A): each new rating's description (of the value
    /// as this step's decay will leave it) is asked for together with the rating's check, not after
    /// every check, so the step's chain of dependent calls is one call shorter. A rating the check rejects
    /// leaves its description unused in the cache (one call more); a baseline, which never describes, must
    /// not turn this on.
    pub fn describe_ahead(&mut self, on: bool) {
        self.describe_ahead = on;
    }

    /// Where the tracker (and the mind that owns it) reports what it is doing.
    pub fn report_phases_to(&mut self, phase: crate::phase::PhaseReporter) {
        self.phase = phase;
    }

    /// The reporter of this tracker's owner.
    pub fn phase(&self) -> &crate::phase::PhaseReporter {
        &self.phase
    }

    /// Who is present now (the system message names them).
    pub fn set_roster(&mut self, roster: Vec<String>) {
        self.roster = roster;
    }

    /// Who is present, as last set.
    pub fn roster(&self) -> &[String] {
        &self.roster
    }

    /// One line per trait and its degree, as the reference shows them in every call.
    pub fn trait_lines(&self) -> Vec<String> {
        self.values
            .desires
            .iter()
            .map(|d| format!("{} is {} {}", self.name, d.degree.word(), d.dimension.trait_word))
            .collect()
    }

    /// The agent's profile p: environment, profile, traits, goal, facilities and who is present.
    pub fn system(&self) -> Result<ChatMessage, AgentError> {
        let goal = &self.scenario.d2a.goal;
        Ok(ChatMessage::system(render(
            "d2a_system",
            context! { name => self.name, environment => self.scenario.environment, profile => self.profile,
            traits => self.trait_lines(), goal => goal, facilities => self.scenario.facilities, roster => self.roster },
        )?))
    }

    /// The system message and one user message.
    pub fn ask(&self, user: String) -> Result<Vec<ChatMessage>, AgentError> {
        Ok(vec![self.system()?, ChatMessage::user(user)])
    }

    /// The profile p without the place (environment, facilities, who is present): what the value system's
    /// own calls (describe, rate, check, reflect) need to judge a desire. They are two thirds of a step's
    /// calls, and the place was most of each one's prompt (about 2,000 of 3,300 characters).
    pub fn value_system(&self) -> Result<ChatMessage, AgentError> {
        let goal = &self.scenario.d2a.goal;
        Ok(ChatMessage::system(render(
            "d2a_value_system",
            context! { name => self.name, profile => self.profile, traits => self.trait_lines(), goal => goal },
        )?))
    }

    /// The value system's system message and one user message.
    fn ask_about_values(&self, user: String) -> Result<Vec<ChatMessage>, AgentError> {
        Ok(vec![self.value_system()?, ChatMessage::user(user)])
    }

    /// Current desires with the descriptions last made.
    pub fn report(&self) -> DesireReport {
        self.values.report(&self.descriptions)
    }

    /// Current desires without descriptions (after settling an outcome, before describing again).
    pub fn bare_report(&self) -> DesireReport {
        self.values.report(&[])
    }

    /// Each dimension with its description, as the planner's prompts list them.
    pub fn feelings(&self) -> Vec<Feeling<'_>> {
        self.values
            .desires
            .iter()
            .zip(&self.descriptions)
            .map(|(d, text)| Feeling { dimension: &d.dimension.name, text })
            .collect()
    }

    /// The step's quantitative decay.
    pub fn decay(&mut self, step: u32) {
        self.values.decay(self.seed, &self.name, step);
    }

    /// What the tracker needs to resume.
    pub fn state(&self) -> TrackerState {
        TrackerState {
            values: self.values.desires.iter().map(|d| (d.dimension.name.clone(), d.value)).collect(),
            descriptions: self.descriptions.clone(),
            description_cache: self.description_cache.iter().map(|((d, v), t)| (d.clone(), *v, t.clone())).collect(),
        }
    }

    /// Resumes from a saved state (dimensions it does not know keep their initial values).
    pub fn restore(&mut self, state: &TrackerState) {
        for d in &mut self.values.desires {
            if let Some(v) = state.values.get(&d.dimension.name) {
                d.value = (*v).clamp(0, 10);
            }
        }
        self.descriptions = state.descriptions.clone();
        self.description_cache = state.description_cache.iter().map(|(d, v, t)| ((d.clone(), *v), t.clone())).collect();
    }

    /// Takes the values (and descriptions, when it has them) of a report made in an earlier life.
    pub fn adopt(&mut self, report: &DesireReport, with_descriptions: bool) {
        for d in &mut self.values.desires {
            if let Some(r) = report.readings.iter().find(|r| r.dimension == d.dimension.name) {
                d.value = r.value.clamp(0, 10);
            }
        }
        if with_descriptions {
            self.descriptions = report.readings.iter().map(|r| r.description.clone()).collect();
        }
    }

    // ---- Qualitative value description ----

    /// Describes every value in words as the scenario's description mode says (model calls are cached per
    /// dimension and value).
    pub async fn describe(&mut self) -> Result<(), AgentError> {
        self.phase.set("describing desires");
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
            Ok::<_, AgentError>(((d.dimension.name.clone(), d.value), this.describe_value(d, d.value).await?))
        }))
        .await?;
        self.description_cache.extend(fresh);
        self.descriptions = self
            .values
            .desires
            .iter()
            .map(|d| match mode {
                DescriptionMode::Llm => self.description_cache[&(d.dimension.name.clone(), d.value)].clone(),
                DescriptionMode::Table => table_description(&self.name, d),
                DescriptionMode::Numbers => number_description(d),
            })
            .collect();
        Ok(())
    }

    /// One value of a desire in words (its first sentence).
    async fn describe_value(&self, d: &DesireState, value: i32) -> Result<String, AgentError> {
        let prompt = render(
            "describe",
            context! { anchor => d.dimension.description, name => self.name, dimension => d.dimension.name, value => value },
        )?;
        let text = self.llm.text(Purpose::Describe, self.ask_about_values(prompt)?, 48).await?;
        Ok(first_sentence(&text))
    }

    // ---- Value update ----

    /// The start of every tracked turn: who is present now, and the last outcome settled into the values.
    /// Returns the reasoning so far (the value updates) and the settled state, on step 1 the initial one
    /// (the paper's delta^0).
    pub async fn begin_turn(&mut self, turn: &Turn) -> Result<(Reasoning, DesireReport), AgentError> {
        self.set_roster(turn.roster.iter().map(|n| n.to_string()).collect());
        let mut reasoning = Reasoning::default();
        if turn.step > 1 {
            if let Some(outcome) = &turn.last_outcome {
                reasoning.updates = self.settle(outcome, &turn.perceptions, turn.step).await?;
            }
        }
        Ok((reasoning, self.bare_report()))
    }

    /// Settles an outcome into every value at the start of step `step`, with what else the agent observed in
    /// those minutes (`others`: what it perceived of the others, their actions toward it included, as the
    /// reference rates against everything observed in the step); returns how each was rated.
    pub async fn settle(
        &mut self,
        outcome: &Outcome,
        others: &[String],
        step: u32,
    ) -> Result<Vec<ValueUpdateRecord>, AgentError> {
        let retries = self.scenario.d2a.value_update_retries;
        let ahead = (self.describe_ahead && self.scenario.d2a.description == DescriptionMode::Llm).then_some(step);
        let counter = self.phase.counter("value update", self.values.desires.len());
        let updated = try_join_all(self.values.desires.iter().map(|d| async {
            let update = self.update_one(d, outcome, others, retries, ahead).await;
            counter.tick();
            update
        }))
        .await?;
        let mut records = Vec::with_capacity(updated.len());
        for (d, (update, described)) in self.values.desires.iter_mut().zip(updated) {
            d.value = update.value;
            self.description_cache.extend(described);
            records.push(update);
        }
        Ok(records)
    }

    /// Rates one dimension after the outcome and checks every rating, an unchanged one too (as the
    /// reference does); a rating judged unreasonable is reflected on and re-rated. With `describe_ahead`
    /// (the step), each rating's value is also described, as that step's decay will leave it, beside its
    /// check; the descriptions made come back with the record.
    async fn update_one(
        &self,
        d: &DesireState,
        outcome: &Outcome,
        others: &[String],
        retries: u32,
        describe_ahead: Option<u32>,
    ) -> Result<(ValueUpdateRecord, Vec<((String, i32), String)>), AgentError> {
        let mut described: Vec<((String, i32), String)> = Vec::new();
        let previous = d.value;
        let mut reflections: Vec<String> = Vec::new();
        let mut record =
            ValueUpdateRecord { dimension: d.dimension.name.clone(), previous, value: previous, attempts: Vec::new() };
        for round in 0..=retries {
            let event = Event { outcome, others };
            let (value, reason) = self.rate(d, event, &reflections).await?;
            let key = |v: i32| (d.dimension.name.clone(), v);
            let to_describe =
                describe_ahead.map(|step| self.values.decayed(d, value, self.seed, &self.name, step)).filter(|&v| {
                    !self.description_cache.contains_key(&key(v)) && !described.iter().any(|(k, _)| *k == key(v))
                });
            let reasonable = match to_describe {
                Some(v) => {
                    let (reasonable, text) = futures::future::try_join(
                        self.reasonable(d, event, previous, value),
                        self.describe_value(d, v),
                    )
                    .await?;
                    described.push((key(v), text));
                    reasonable
                }
                None => self.reasonable(d, event, previous, value).await?,
            };
            let mut attempt = RatingAttempt { value, reason, reasonable, reflection: None };
            record.value = value;
            if !reasonable && round < retries {
                let reflection = self.reflect(d, event, previous, value).await?;
                // The re-rater is told which value was rejected, as the reference prefixes each reason.
                reflections.push(format!(
                    "After \"{}\", {} updated from {previous} to {value} is not reasonable because: {}",
                    outcome.action,
                    d.dimension.name,
                    reflection.trim()
                ));
                attempt.reflection = Some(reflection);
            }
            record.attempts.push(attempt);
            if reasonable {
                break;
            }
        }
        Ok((record, described))
    }

    fn event_context(&self, d: &DesireState, event: Event<'_>) -> minijinja::Value {
        context! { anchor => d.dimension.description, name => self.name, dimension => d.dimension.name,
        action => event.outcome.action, outcome => event.outcome.text, others => event.others }
    }

    async fn rate(
        &self,
        d: &DesireState,
        event: Event<'_>,
        reflections: &[String],
    ) -> Result<(i32, String), AgentError> {
        let prompt = render(
            "rate",
            context! { ..self.event_context(d, event), ..context! { previous => d.value, reflections => reflections } },
        )?;
        let schema = schemas::value_update();
        let rating = self
            .llm
            .json_checked(Purpose::ValueUpdate, self.ask_about_values(prompt)?, &schema, 90, |r: &Rating| {
                (0..=10)
                    .contains(&r.value)
                    .then_some(())
                    .ok_or_else(|| format!("{} is not on the 0 to 10 scale", r.value))
            })
            .await;
        match rating {
            Ok(r) => Ok((r.value as i32, r.reason.trim().to_owned())),
            // A rating unusable twice must not stop the agent (a restart would get the same cached answer):
            // the value stays as it was, and the record and the log say why.
            Err(LlmError::Malformed { reason, answer, .. }) => {
                tracing::warn!(dimension = %d.dimension.name, %reason, %answer, "no usable rating; the value stays");
                Ok((d.value, format!("no usable rating ({reason}); the value stays")))
            }
            Err(e) => Err(e.into()),
        }
    }

    async fn reasonable(
        &self,
        d: &DesireState,
        event: Event<'_>,
        previous: i32,
        current: i32,
    ) -> Result<bool, AgentError> {
        let prompt = render(
            "check",
            context! { ..self.event_context(d, event), ..context! { previous => previous, current => current } },
        )?;
        let schema = schemas::check();
        let answer = self
            .llm
            .json_checked(Purpose::Check, self.ask_about_values(prompt)?, &schema, 16, |a: &YesNo| {
                yes_or_no(&a.answer).map(|_| ())
            })
            .await;
        match answer {
            Ok(a) => Ok(yes_or_no(&a.answer) == Ok(true)),
            Err(LlmError::Malformed { reason, answer, .. }) => {
                tracing::warn!(dimension = %d.dimension.name, %reason, %answer, "no usable check; the rating stands");
                Ok(true)
            }
            Err(e) => Err(e.into()),
        }
    }

    async fn reflect(
        &self,
        d: &DesireState,
        event: Event<'_>,
        previous: i32,
        current: i32,
    ) -> Result<String, AgentError> {
        let prompt = render(
            "reflect",
            context! { ..self.event_context(d, event), ..context! { previous => previous, current => current } },
        )?;
        Ok(self.llm.text(Purpose::Reflect, self.ask_about_values(prompt)?, 80).await?)
    }
}

/// A multiple-choice yes/no answer read leniently, as the reference does: "a", "(a)", "yes" (and "a) ...")
/// are yes; "b", "(b)", "no" are no; anything else is no answer.
pub fn yes_or_no(answer: &str) -> Result<bool, String> {
    let a = answer.trim().to_lowercase();
    let a = a.trim_start_matches('(');
    if a.starts_with("yes") || a == "a" || a.starts_with("a)") || a.starts_with("a.") {
        Ok(true)
    } else if a.starts_with("no") || a == "b" || a.starts_with("b)") || a.starts_with("b.") {
        Ok(false)
    } else {
        Err(format!("{answer:?} is neither (a) yes nor (b) no"))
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

#[cfg(test)]
mod tests {
    use super::yes_or_no;

    #[test]
    fn yes_and_no_are_read_as_the_reference_reads_them() {
        for yes in ["a", "(a)", "A", "Yes", "(a) Yes.", "a) yes"] {
            assert_eq!(yes_or_no(yes), Ok(true), "{yes}");
        }
        for no in ["b", "(b)", "No", "b. no"] {
            assert_eq!(yes_or_no(no), Ok(false), "{no}");
        }
        assert!(yes_or_no("maybe").is_err());
    }
}
