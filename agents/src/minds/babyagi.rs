//! BabyAGI (section 6.1) as the reference runs it: a habits profile written once by the model from the traits
//! and the place (what it is likely to do; it stands in for the traits, and BabyAGI has no goal); a first
//! task list from it, as long as the model makes it; each later step an analysis of why the last action did
//! or did not succeed, kept with that action, then new tasks from the result and the related analyses; every
//! step the list put in order and its top task done.

use super::baseline::{situation, BaselineCore, Frame};
use crate::error::AgentError;
use crate::prompts::render;
use crate::schemas;
use crate::snapshot::MindState;
use bus_schema::Turn;
use llm::{content_problem, LlmError, Purpose};
use minijinja::context;
use serde::Deserialize;
use std::collections::HashSet;

/// Most tasks one answer may hold (a bound for the schema; the model chooses how many).
const MOST_TASKS: usize = 12;
/// Analyses of earlier actions shown to task creation (the reference retrieves five memories).
const RELATED: usize = 5;
/// Longest analysis kept, in characters.
const ANALYSIS_CHARS: usize = 600;

#[derive(Deserialize)]
struct TaskList {
    tasks: Vec<String>,
}

/// The habits profile, the task list, the task under way and the analyses of earlier actions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tasks {
    /// What it is likely to do here, written by the model at its start (empty until then).
    pub habits: String,
    /// Tasks not done yet, highest priority first.
    pub pending: Vec<String>,
    /// The task being done (the last action).
    pub current: Option<String>,
    /// Each earlier action with the analysis of why it did or did not succeed, oldest first.
    pub analyses: Vec<String>,
}

impl Tasks {
    /// Habits at the start; then a first list when none is pending, new tasks from the last result, the
    /// order, and the top task.
    pub async fn decide(&mut self, core: &BaselineCore, turn: &Turn) -> Result<String, AgentError> {
        if self.habits.is_empty() {
            let prompt = render("babyagi_habits", context! { name => core.name })?;
            let frame = Frame { traits: true, ..Frame::default() };
            self.habits = core.llm.text(Purpose::Habits, core.ask(frame, prompt)?, 200).await?.trim().to_owned();
        }
        if self.pending.is_empty() {
            let prompt = render("babyagi_init", context! { name => core.name, start => turn.start })?;
            self.pending = self.ask_tasks(core, prompt, 1).await?;
        }
        if let (Some(current), Some(_)) = (self.current.clone(), &turn.last_outcome) {
            let observed = situation(turn);
            let analysis = self.analyze(core, &current, &observed).await?;
            self.analyses.push(format!("Action: {current}. Analysis: {analysis}"));
            let related = self.related(&observed);
            let prompt = render(
                "babyagi_create",
                context! { name => core.name, start => turn.start, tasks => self.pending, current => current,
                observed => observed, analyses => related },
            )?;
            for t in self.ask_tasks(core, prompt, 0).await? {
                if !self.pending.iter().any(|p| p.eq_ignore_ascii_case(&t)) {
                    self.pending.push(t);
                }
            }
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

    fn frame(&self) -> Frame<'_> {
        Frame { habits: Some(&self.habits), ..Frame::default() }
    }

    /// Why the last action did or did not succeed, from what followed it.
    async fn analyze(&self, core: &BaselineCore, action: &str, observed: &[String]) -> Result<String, AgentError> {
        let prompt = render("babyagi_analyze", context! { name => core.name, action => action, observed => observed })?;
        let text = core.llm.text(Purpose::Analyze, core.ask(self.frame(), prompt)?, 160).await?;
        let text = text.split_whitespace().collect::<Vec<_>>().join(" ");
        Ok(text.chars().take(ANALYSIS_CHARS).collect())
    }

    /// The analyses most related to what was observed (most words in common, the newer first among equals),
    /// in the order they were made: a stand-in for the reference's associative retrieval.
    fn related(&self, observed: &[String]) -> Vec<String> {
        let words = |t: &str| -> HashSet<String> {
            t.split(|c: char| !c.is_alphanumeric()).filter(|w| w.len() > 3).map(str::to_lowercase).collect()
        };
        let seen = words(&observed.join(" "));
        let mut ranked: Vec<(usize, usize)> =
            self.analyses.iter().enumerate().map(|(i, a)| (words(a).intersection(&seen).count(), i)).collect();
        ranked.sort_by(|a, b| b.cmp(a));
        let mut chosen: Vec<usize> = ranked.into_iter().take(RELATED).map(|(_, i)| i).collect();
        chosen.sort_unstable();
        chosen.into_iter().map(|i| self.analyses[i].clone()).collect()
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
                core.ask(self.frame(), prompt)?,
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

    /// A list of tasks as long as the model makes it (at least `min`).
    async fn ask_tasks(&self, core: &BaselineCore, prompt: String, min: usize) -> Result<Vec<String>, AgentError> {
        let answer = core
            .llm
            .json_checked(
                Purpose::Tasks,
                core.ask(self.frame(), prompt)?,
                &schemas::tasks(min, MOST_TASKS),
                50 * MOST_TASKS as u32 + 20,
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

    /// Puts habits, list and analyses into a saved state (the task under way goes where a plan would).
    pub fn save(&self, state: &mut MindState) {
        state.habits = self.habits.clone();
        state.tasks = self.pending.clone();
        state.plan = self.current.clone().unwrap_or_default();
        state.analyses = self.analyses.clone();
    }

    /// Takes habits, list and analyses from a saved state.
    pub fn load(&mut self, state: &MindState) {
        self.habits = state.habits.clone();
        self.pending = state.tasks.clone();
        self.current = Some(state.plan.clone()).filter(|c| !c.is_empty());
        self.analyses = state.analyses.clone();
    }
}
