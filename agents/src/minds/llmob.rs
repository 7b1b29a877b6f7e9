//! LLMob (section 6.1): derives habits (what it would likely do) and a motivation from its profile, writes a
//! schedule for the coming steps, and each step asks whether what happens calls for a new plan; when it
//! does (or the schedule has run out), it finds a new motivation and writes a new schedule.

use super::baseline::BaselineCore;
use crate::error::AgentError;
use crate::prompts::render;
use crate::schemas;
use crate::snapshot::MindState;
use bus_schema::Turn;
use llm::{content_problem, LlmError, Purpose};
use minijinja::context;
use serde::{Deserialize, Serialize};

/// Steps one schedule covers.
const SCHEDULE_STEPS: usize = 6;

#[derive(Deserialize)]
struct Schedule {
    plan: Vec<String>,
}

#[derive(Deserialize)]
struct Answer {
    answer: String,
}

/// A schedule and the step its first activity is for.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The step of `activities[0]`.
    pub from_step: u32,
    /// One activity per step.
    pub activities: Vec<String>,
}

/// Habits, motivation and plan.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Planner {
    /// What it would likely do here (from the profile, made once).
    pub habits: String,
    /// Its motivation for the day.
    pub motivation: String,
    /// The schedule under way.
    pub plan: Option<Plan>,
}

impl Planner {
    /// The activity the plan has for this step, re-planning first when asked to or when it has run out.
    pub async fn decide(&mut self, core: &BaselineCore, turn: &Turn) -> Result<String, AgentError> {
        if self.habits.is_empty() {
            let prompt = render("llmob_habits", context! { name => core.name })?;
            self.habits = core.llm.text(Purpose::Habits, core.tracker.ask(prompt)?, 160).await?;
        }
        let current = self.plan.as_ref().and_then(|p| p.activity_at(turn.step));
        let replan = match current {
            None => true,
            Some(_) if turn.step == self.plan.as_ref().map_or(0, |p| p.from_step) => false,
            Some(_) => self.should_replan(core, turn).await?,
        };
        if replan {
            let prompt =
                render("llmob_motivation", context! { ..core.observed(turn), ..context! { habits => self.habits } })?;
            self.motivation = core.llm.text(Purpose::Motivation, core.tracker.ask(prompt)?, 80).await?;
            match self.schedule(core, turn).await {
                Ok(plan) => {
                    self.plan = Some(plan);
                    tracing::info!(step = turn.step, motivation = %self.motivation, "LLMob wrote a new plan");
                }
                // A model that cannot write a schedule in format (a small one copying the placeholders,
                // say) must not stop the participant: exiting would only restart it into the same answer.
                // Without a plan it stays put this step and plans again next step.
                Err(AgentError::Llm(LlmError::Malformed { reason, .. })) => {
                    tracing::warn!(step = turn.step, %reason, "no usable schedule from the model; staying put and planning again next step");
                    self.plan = None;
                }
                Err(e) => return Err(e),
            }
        }
        let plan = self.plan.as_ref();
        let activity = plan.and_then(|p| p.activity_at(turn.step).or_else(|| p.activities.first().cloned()));
        Ok(activity.unwrap_or_else(|| format!("{} stays put", core.name)))
    }

    async fn should_replan(&self, core: &BaselineCore, turn: &Turn) -> Result<bool, AgentError> {
        let mut situation: Vec<String> = turn.last_outcome.iter().map(|o| o.text.clone()).collect();
        situation.extend(turn.perceptions.iter().cloned());
        let plan: Vec<String> = self.plan.iter().flat_map(|p| p.activities.iter().cloned()).collect();
        let prompt = render(
            "llmob_replan",
            context! { name => core.name, start => turn.start, motivation => self.motivation, habits => self.habits,
            plan => plan, situation => situation },
        )?;
        let answer: Result<Answer, LlmError> = core
            .llm
            .json_checked(Purpose::Replan, core.tracker.ask(prompt)?, &schemas::replan(), 16, |a: &Answer| {
                matches!(a.answer.trim(), "a" | "b")
                    .then_some(())
                    .ok_or_else(|| format!("{:?} is neither a nor b", a.answer))
            })
            .await;
        match answer {
            Ok(answer) => Ok(answer.answer.trim() == "a"),
            Err(LlmError::Malformed { reason, .. }) => {
                tracing::warn!(step = turn.step, %reason, "no usable re-plan answer from the model; keeping the plan");
                Ok(false)
            }
            Err(e) => Err(e.into()),
        }
    }

    async fn schedule(&self, core: &BaselineCore, turn: &Turn) -> Result<Plan, AgentError> {
        let prompt = render(
            "llmob_plan",
            context! { name => core.name, start => turn.start, minutes => turn.step_minutes,
            motivation => self.motivation, habits => self.habits, count => SCHEDULE_STEPS },
        )?;
        let schedule: Schedule = core
            .llm
            .json_checked(
                Purpose::Schedule,
                core.tracker.ask(prompt)?,
                &schemas::schedule(SCHEDULE_STEPS),
                60 * SCHEDULE_STEPS as u32 + 20,
                |s: &Schedule| {
                    if s.plan.is_empty() {
                        return Err(format!("plan {SCHEDULE_STEPS} activities"));
                    }
                    match s.plan.iter().find_map(|a| content_problem("a planned activity", a)) {
                        Some(problem) => Err(problem),
                        None => Ok(()),
                    }
                },
            )
            .await?;
        Ok(Plan { from_step: turn.step, activities: schedule.plan.into_iter().map(|a| a.trim().to_owned()).collect() })
    }

    /// Puts habits, motivation and plan into a saved state.
    pub fn save(&self, state: &mut MindState) {
        state.habits = self.habits.clone();
        state.motivation = self.motivation.clone();
        state.plan = self.plan.as_ref().and_then(|p| serde_json::to_string(p).ok()).unwrap_or_default();
    }

    /// Takes habits, motivation and plan from a saved state.
    pub fn load(&mut self, state: &MindState) {
        self.habits = state.habits.clone();
        self.motivation = state.motivation.clone();
        self.plan = serde_json::from_str(&state.plan).ok();
    }
}

impl Plan {
    /// The activity planned for `step`, if the plan covers it.
    pub fn activity_at(&self, step: u32) -> Option<String> {
        let i = step.checked_sub(self.from_step)? as usize;
        self.activities.get(i).cloned()
    }
}
