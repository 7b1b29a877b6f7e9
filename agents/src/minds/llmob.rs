//! LLMob (section 6.1) as the reference runs it: habits (what it would likely do, from its traits and the
//! place, made once), then every step a motivation from the day so far, a yes/no "change the plan?" (once
//! there is a plan), on yes (or with no plan) an hourly plan for the rest of the day ("[09:00 - 10:00] ..."),
//! and an act call that sees the plan and what is happening now: 3 or 4 calls a step.

use super::baseline::{situation, BaselineCore, Frame};
use crate::error::AgentError;
use crate::prompts::render;
use crate::schemas;
use crate::snapshot::MindState;
use bus_schema::Turn;
use llm::{content_problem, LlmError, Purpose};
use minijinja::context;
use serde::Deserialize;

/// Most lines of a rest-of-day plan (one per hour: a whole day and then some).
pub const PLAN_LINES: usize = 16;

/// LLMob's framing: the bare trait lines and the plain goal.
const FRAME: Frame<'static> = Frame { traits: true, goal: true, habits: None };

#[derive(Deserialize)]
struct Schedule {
    plan: Vec<String>,
}

#[derive(Deserialize)]
struct Answer {
    answer: String,
}

#[derive(Deserialize)]
struct Act {
    action: String,
}

/// Habits, motivation and the plan for the rest of the day.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Planner {
    /// What it would likely do here (from the profile, made once).
    pub habits: String,
    /// Its motivation, made anew every step.
    pub motivation: String,
    /// The plan for the rest of the day, one line per hour (empty: none yet).
    pub plan: Vec<String>,
}

impl Planner {
    /// Motivation, the re-plan question, a new plan when called for, then the act.
    pub async fn decide(&mut self, core: &BaselineCore, turn: &Turn) -> Result<String, AgentError> {
        if self.habits.is_empty() {
            let prompt = render("llmob_habits", context! { name => core.name })?;
            self.habits = core.llm.text(Purpose::Habits, core.ask(FRAME, prompt)?, 200).await?;
        }
        let prompt =
            render("llmob_motivation", context! { ..core.observed(turn), ..context! { habits => self.habits } })?;
        self.motivation = core.llm.text(Purpose::Motivation, core.ask(FRAME, prompt)?, 100).await?;
        let situation = situation(turn);
        // With no plan yet there is nothing to keep: the reference plans on the first turn whatever it answers.
        let replan = self.plan.is_empty() || self.should_replan(core, turn, &situation).await?;
        if replan {
            match self.write_plan(core, turn, &situation).await {
                Ok(plan) => {
                    tracing::info!(step = turn.step, motivation = %self.motivation, plan = %plan.join(" | "), "LLMob wrote a new plan");
                    self.plan = plan;
                }
                // A model that cannot write a plan in format (a small one copying the placeholders, say) must
                // not stop the participant: exiting would only restart it into the same answer. It acts on the
                // plan it had (or none), and asks for a plan again next step when it has none.
                Err(AgentError::Llm(LlmError::Malformed { reason, .. })) => {
                    tracing::warn!(step = turn.step, %reason, "no usable plan from the model; acting without a new one");
                }
                Err(e) => return Err(e),
            }
        }
        self.act(core, turn, &situation).await
    }

    async fn should_replan(&self, core: &BaselineCore, turn: &Turn, situation: &[String]) -> Result<bool, AgentError> {
        let prompt = render(
            "llmob_replan",
            context! { name => core.name, start => turn.start, motivation => self.motivation, habits => self.habits,
            plan => self.plan, situation => situation },
        )?;
        let answer: Result<Answer, LlmError> = core
            .llm
            .json_checked(Purpose::Replan, core.ask(FRAME, prompt)?, &schemas::replan(), 16, |a: &Answer| {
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

    async fn write_plan(
        &self,
        core: &BaselineCore,
        turn: &Turn,
        situation: &[String],
    ) -> Result<Vec<String>, AgentError> {
        let prompt = render(
            "llmob_plan",
            context! { name => core.name, start => turn.start, motivation => self.motivation, habits => self.habits,
            plan => self.plan, situation => situation },
        )?;
        let schedule: Schedule = core
            .llm
            .json_checked(
                Purpose::Schedule,
                core.ask(FRAME, prompt)?,
                &schemas::schedule(PLAN_LINES),
                40 * PLAN_LINES as u32 + 20,
                |s: &Schedule| match s.plan.iter().find_map(|a| content_problem("a line of the plan", a)) {
                    Some(problem) => Err(problem),
                    None if s.plan.is_empty() => Err("write at least one line of the plan".to_owned()),
                    None => Ok(()),
                },
            )
            .await?;
        Ok(schedule.plan.into_iter().map(|a| a.trim().to_owned()).collect())
    }

    /// The act call: what it does now, seeing the plan and what is happening.
    async fn act(&self, core: &BaselineCore, turn: &Turn, situation: &[String]) -> Result<String, AgentError> {
        let prompt = render(
            "llmob_act",
            context! { name => core.name, start => turn.start, end => turn.end, minutes => turn.step_minutes,
            plan => self.plan, situation => situation },
        )?;
        let answer = core
            .llm
            .json_checked(Purpose::Act, core.ask(FRAME, prompt)?, &schemas::act(), 120, |a: &Act| {
                content_problem("the action", &a.action).map_or(Ok(()), Err)
            })
            .await;
        match answer {
            Ok(a) => Ok(a.action),
            Err(LlmError::Malformed { reason, .. }) => {
                tracing::warn!(step = turn.step, %reason, "no usable action from the model; staying put");
                Ok(format!("{} stays put", core.name))
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Puts habits, motivation and plan into a saved state.
    pub fn save(&self, state: &mut MindState) {
        state.habits = self.habits.clone();
        state.motivation = self.motivation.clone();
        state.plan = self.plan.join("\n");
    }

    /// Takes habits, motivation and plan from a saved state.
    pub fn load(&mut self, state: &MindState) {
        self.habits = state.habits.clone();
        self.motivation = state.motivation.clone();
        self.plan = state.plan.lines().map(str::to_owned).filter(|l| !l.trim().is_empty()).collect();
    }
}
