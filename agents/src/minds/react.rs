//! ReAct (section 6.1) in the reference's form: one call per step that sees the place, the plain goal and the
//! time, and nothing of the day (no earlier action, no outcome, no traits), then gives a thought and an
//! action. The `react-memory` kind adds the day's memory to the prompt, an option outside the paper.

use super::baseline::{BaselineCore, Frame};
use crate::error::AgentError;
use crate::prompts::render;
use crate::schemas;
use bus_schema::Turn;
use llm::{content_problem, LlmError, Purpose};
use minijinja::context;
use serde::Deserialize;

#[derive(Deserialize)]
struct ThoughtAndAction {
    thought: String,
    action: String,
}

/// The step's action, after a thought; with `remembers`, the prompt also holds the day's memory.
pub async fn decide(core: &BaselineCore, turn: &Turn, remembers: bool) -> Result<String, AgentError> {
    let prompt = render("react", context! { ..core.observed(turn), ..context! { remembers => remembers } })?;
    let frame = Frame { goal: true, ..Frame::default() };
    let answer = core
        .llm
        .json_checked(Purpose::React, core.ask(frame, prompt)?, &schemas::react(), 300, |a: &ThoughtAndAction| {
            content_problem("the action", &a.action).map_or(Ok(()), Err)
        })
        .await;
    match answer {
        Ok(answer) => {
            tracing::info!(thought = %answer.thought, action = %answer.action, "ReAct");
            Ok(answer.action)
        }
        // Exiting would only restart the process into the same question and answer: the party goes on.
        Err(LlmError::Malformed { reason, .. }) => {
            tracing::warn!(step = turn.step, %reason, "no usable action from the model; staying put");
            Ok(format!("{} stays put", core.name))
        }
        Err(e) => Err(e.into()),
    }
}
