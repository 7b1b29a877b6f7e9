//! ReAct (section 6.1): reasons about what it observes, then acts: one call per step, a thought and an action.

use super::baseline::BaselineCore;
use crate::error::AgentError;
use crate::prompts::render;
use crate::schemas;
use bus_schema::Turn;
use llm::{content_problem, LlmError, Purpose};
use serde::Deserialize;

#[derive(Deserialize)]
struct ThoughtAndAction {
    thought: String,
    action: String,
}

/// The step's action, after a thought.
pub async fn decide(core: &BaselineCore, turn: &Turn) -> Result<String, AgentError> {
    let prompt = render("react", core.observed(turn))?;
    let answer = core
        .llm
        .json_checked(Purpose::React, core.tracker.ask(prompt)?, &schemas::react(), 200, |a: &ThoughtAndAction| {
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
