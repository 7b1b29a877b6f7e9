//! Resolving one action into an outcome that uses only what the scenario provides.

use crate::error::GmError;
use crate::prompts::render;
use bus_schema::{Outcome, ParticipantName};
use llm::{content_problem, ChatMessage, LlmClient, LlmError, Purpose, Schema};
use minijinja::context;
use scenario::Scenario;
use serde::{Deserialize, Serialize};
use serde_json::json;

/// One action of the step, as the resolver sees the others'.
#[derive(Debug, Clone, Serialize)]
pub struct StepAction {
    /// Who acts.
    pub agent: String,
    /// What they do.
    pub text: String,
}

/// The simulated time window of a step.
#[derive(Debug, Clone)]
pub struct Window {
    /// Step number, 1-based.
    pub step: u32,
    /// Start label, e.g. `09:00 AM`.
    pub start: String,
    /// End label.
    pub end: String,
    /// Length in minutes.
    pub minutes: u32,
}

#[derive(Debug, Deserialize)]
struct Judgement {
    feasible: bool,
    #[serde(default)]
    missing: String,
    outcome: String,
}

/// Asks the model what happens when `agent` attempts `action`, given everyone's simultaneous actions.
///
/// The model must say whether the action is feasible with the scenario's facilities; an infeasible action
/// becomes a failed outcome that names what was missing, whatever the narration says.
pub async fn resolve(
    llm: &LlmClient,
    scenario: &Scenario,
    roster: &[ParticipantName],
    window: &Window,
    everyone: &[StepAction],
    agent: &ParticipantName,
    action: &str,
) -> Result<Outcome, GmError> {
    if action.trim().is_empty() {
        return Ok(Outcome {
            step: window.step,
            agent: agent.clone(),
            action: String::new(),
            text: format!("{agent} did nothing in particular."),
            failed: false,
        });
    }
    let roster: Vec<&str> = roster.iter().map(|n| n.as_str()).collect();
    let system = render(
        "resolve_system",
        context! { environment => scenario.environment, facilities => scenario.facilities, roster => roster },
    )?;
    let prompt = render(
        "resolve",
        context! { start => window.start, end => window.end, minutes => window.minutes, actions => everyone,
        agent => agent.as_str(), action => action },
    )?;
    let schema = schema();
    let answer = llm
        .json_checked(
            Purpose::Resolve,
            vec![ChatMessage::system(system), ChatMessage::user(prompt)],
            &schema,
            160,
            check,
        )
        .await;
    let judgement = match answer {
        Ok(judgement) => judgement,
        // An answer the model got wrong twice must not stop the run (with a completion cache, a restarted GM
        // would get the same answer again): the action goes ahead as attempted, and the log says why.
        Err(LlmError::Malformed { reason, answer, .. }) => {
            tracing::warn!(agent = agent.as_str(), %reason, %answer, "no usable resolution; the action goes ahead as attempted");
            as_attempted(agent, action)
        }
        Err(e) => return Err(e.into()),
    };
    Ok(to_outcome(window.step, agent, action, judgement))
}

/// A usable judgement narrates something: not empty, not the prompt's placeholder.
fn check(j: &Judgement) -> Result<(), String> {
    content_problem("the outcome", &j.outcome).map_or(Ok(()), Err)
}

/// The judgement the GM falls back on when the model gave none it could use.
fn as_attempted(agent: &ParticipantName, action: &str) -> Judgement {
    let action = action.trim().trim_end_matches('.');
    Judgement { feasible: true, missing: String::new(), outcome: format!("{agent} goes ahead: {action}.") }
}

/// The resolver's answer: feasible with the scenario's facilities? what was missing? what happens?
pub fn schema() -> Schema {
    Schema::new(
        "resolve",
        json!({"type": "object", "additionalProperties": false, "required": ["feasible", "missing", "outcome"],
               "properties": {"feasible": {"type": "boolean"}, "missing": {"type": "string", "maxLength": 80},
                              "outcome": {"type": "string", "minLength": 5, "maxLength": 300}}}),
    )
}

fn to_outcome(step: u32, agent: &ParticipantName, action: &str, j: Judgement) -> Outcome {
    let narration = j.outcome.trim();
    let text = if j.feasible {
        narration.to_owned()
    } else {
        let missing = j.missing.trim();
        let what = if missing.is_empty() { "something it needs".to_owned() } else { missing.to_owned() };
        format!("{agent}'s attempt failed: {what} is not available here. {narration}")
    };
    Outcome { step, agent: agent.clone(), action: action.to_owned(), text, failed: !j.feasible }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn infeasible_judgement_becomes_a_failed_outcome_naming_what_was_missing() {
        let bob = ParticipantName::new("Bob").unwrap();
        let j = Judgement { feasible: false, missing: "a swimming pool".into(), outcome: "Bob looks around.".into() };
        let o = to_outcome(2, &bob, "swim in the pool", j);
        assert!(o.failed);
        assert!(o.text.contains("a swimming pool is not available"), "{}", o.text);
        let ok = to_outcome(
            2,
            &bob,
            "dance",
            Judgement { feasible: true, missing: String::new(), outcome: "Bob dances.".into() },
        );
        assert!(!ok.failed);
        assert_eq!(ok.text, "Bob dances.");
    }

    #[test]
    fn placeholders_are_refused_and_the_fallback_keeps_the_action() {
        let j = |outcome: &str| Judgement { feasible: true, missing: String::new(), outcome: outcome.into() };
        assert!(check(&j("<what happens>")).unwrap_err().contains("placeholder"));
        assert!(check(&j("  ")).is_err());
        assert!(check(&j("Bob dances by the stage.")).is_ok());
        let bob = ParticipantName::new("Bob").unwrap();
        let o = to_outcome(3, &bob, "Dance by the stage.", as_attempted(&bob, "Dance by the stage."));
        assert_eq!((o.text.as_str(), o.failed), ("Bob goes ahead: Dance by the stage.", false));
    }
}
