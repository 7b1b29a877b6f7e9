//! BabyAGI (section 6.1): a prioritised task list made from the profile and the place; each step it does
//! the top task, then makes new tasks from the result and puts the list in order again.

use super::baseline::BaselineCore;
use crate::error::AgentError;
use crate::prompts::render;
use crate::schemas;
use crate::snapshot::MindState;
use bus_schema::Turn;
use llm::{content_problem, LlmError, Purpose};
use minijinja::context;
use serde::Deserialize;

/// Tasks a first list holds.
const FIRST_TASKS: usize = 4;
/// Most new tasks made from one result.
const NEW_TASKS: usize = 3;

#[derive(Deserialize)]
struct TaskList {
    tasks: Vec<String>,
}

/// The task list and the task under way.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tasks {
    /// Tasks not done yet, highest priority first.
    pub pending: Vec<String>,
    /// The task being done (the last action).
    pub current: Option<String>,
}

impl Tasks {
    /// Makes or extends the list, orders it, and does the top task.
    pub async fn decide(&mut self, core: &BaselineCore, turn: &Turn) -> Result<String, AgentError> {
        let observed = core.observed(turn);
        if let (Some(current), Some(result)) = (&self.current, &turn.last_outcome) {
            let prompt = render(
                "babyagi_create",
                context! { ..observed.clone(), ..context! { tasks => self.pending, current => current,
                result => result.text, count => NEW_TASKS } },
            )?;
            let fresh = self.ask_tasks(core, Purpose::Tasks, prompt, 0, NEW_TASKS).await?;
            for t in fresh {
                if !self.pending.iter().any(|p| p.eq_ignore_ascii_case(&t)) {
                    self.pending.push(t);
                }
            }
        }
        if self.pending.is_empty() {
            let prompt = render("babyagi_init", context! { ..observed, ..context! { count => FIRST_TASKS } })?;
            self.pending = self.ask_tasks(core, Purpose::Tasks, prompt, 1, FIRST_TASKS).await?;
        }
        if self.pending.len() > 1 {
            self.prioritize(core, turn).await?;
        }
        if self.pending.is_empty() {
            // A first list unusable even after its re-ask, or a model that ignores the schema (it asks for
            // at least one task), leaves nothing to do; the next step asks for a list again.
            tracing::warn!("no task to do; staying put this step");
            self.current = None;
            return Ok(format!("{} stays put", core.name));
        }
        let top = self.pending.remove(0);
        self.current = Some(top.clone());
        Ok(top)
    }

    /// Orders the pending tasks; an answer that drops or invents tasks keeps the old order (logged).
    async fn prioritize(&mut self, core: &BaselineCore, turn: &Turn) -> Result<(), AgentError> {
        let prompt =
            render("babyagi_prioritize", context! { name => core.name, start => turn.start, tasks => self.pending })?;
        let n = self.pending.len();
        let pending = self.pending.clone();
        let same_tasks = move |l: &TaskList| {
            let mut a: Vec<String> = l.tasks.iter().map(|t| t.trim().to_lowercase()).collect();
            let mut b: Vec<String> = pending.iter().map(|t| t.trim().to_lowercase()).collect();
            a.sort();
            b.sort();
            (a == b).then_some(()).ok_or_else(|| "the reordered list must hold exactly the same tasks".to_owned())
        };
        let answer = core
            .llm
            .json_checked(
                Purpose::Prioritize,
                core.tracker.ask(prompt)?,
                &schemas::tasks(n, n),
                60 * n as u32 + 20,
                same_tasks,
            )
            .await;
        match answer {
            Ok(list) => self.pending = list.tasks.into_iter().map(|t| t.trim().to_owned()).collect(),
            Err(LlmError::Malformed { reason, .. }) => {
                tracing::warn!(%reason, "no usable order from the model; the tasks keep their order")
            }
            Err(e) => return Err(e.into()),
        }
        Ok(())
    }

    async fn ask_tasks(
        &self,
        core: &BaselineCore,
        purpose: Purpose,
        prompt: String,
        min: usize,
        max: usize,
    ) -> Result<Vec<String>, AgentError> {
        let answer = core
            .llm
            .json_checked(
                purpose,
                core.tracker.ask(prompt)?,
                &schemas::tasks(min, max),
                60 * max as u32 + 20,
                |l: &TaskList| match l.tasks.iter().find_map(|t| content_problem("a task", t)) {
                    Some(problem) => Err(problem),
                    None => Ok(()),
                },
            )
            .await;
        match answer {
            Ok(list) => Ok(list.tasks.into_iter().map(|t| t.trim().to_owned()).collect()),
            // No usable list even after the re-ask: no new tasks this time (an empty list leaves the step
            // staying put, and the next step asks again). Exiting would only restart into the same answer.
            Err(LlmError::Malformed { reason, .. }) => {
                tracing::warn!(%reason, "no usable task list from the model; no new tasks this step");
                Ok(Vec::new())
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Puts the list into a saved state (the task under way goes where a plan would).
    pub fn save(&self, state: &mut MindState) {
        state.tasks = self.pending.clone();
        state.plan = self.current.clone().unwrap_or_default();
    }

    /// Takes the list from a saved state.
    pub fn load(&mut self, state: &MindState) {
        self.pending = state.tasks.clone();
        self.current = Some(state.plan.clone()).filter(|c| !c.is_empty());
    }
}
