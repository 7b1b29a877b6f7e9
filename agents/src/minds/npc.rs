//! Background agents (the paper's Bob and Charlie): goal, profile, backstory and recent observations in,
//! one in-character action out.

use crate::error::AgentError;
use crate::memory::{observe, Memory};
use crate::prompts::render;
use crate::Decision;
use bus_schema::Turn;
use llm::{
    content_problem, copied_from, regex_literal, slotless_pattern, ChatMessage, LlmClient, LlmError, Purpose, Schema,
};
use minijinja::context;
use scenario::{Participant, Scenario};
use serde::Deserialize;
use std::sync::Arc;

/// An NPC's mind.
#[derive(Clone)]
pub struct NpcMind {
    me: Participant,
    scenario: Arc<Scenario>,
    llm: LlmClient,
    memory: Memory,
}

#[derive(Deserialize)]
struct NpcAction {
    action: String,
}

impl NpcMind {
    /// An NPC playing `me`.
    pub fn new(scenario: Arc<Scenario>, me: Participant, llm: LlmClient) -> Self {
        let memory = Memory::new(scenario.d2a.memory_chars);
        Self { me, scenario, llm, memory }
    }

    /// The NPC's memory.
    pub fn memory(&self) -> &Memory {
        &self.memory
    }

    /// What the NPC needs to resume after a restart: its memory.
    pub fn state(&self) -> crate::snapshot::MindState {
        crate::snapshot::MindState::of_memory(&self.memory)
    }

    /// Resumes from a saved state.
    pub fn restore(&mut self, state: &crate::snapshot::MindState) {
        state.restore_memory(&mut self.memory);
    }

    /// Replays a turn answered in an earlier life (from the GM's history), as answering it did.
    pub fn catch_up(&mut self, turn: &Turn, action: Option<&bus_schema::Action>) {
        observe(&mut self.memory, &self.scenario, turn);
        if let Some(a) = action.filter(|a| !turn.closing && !a.text.is_empty()) {
            self.memory.remember(format!("[{}] {} chose to: {}", turn.start, self.me.name, a.text));
        }
        self.memory.forget_overflow();
    }

    /// Answers one turn in character.
    pub async fn answer(&mut self, turn: &Turn) -> Result<Decision, AgentError> {
        observe(&mut self.memory, &self.scenario, turn);
        // A background agent keeps the most recent lines within the budget and lets older ones go (no
        // summary: that would cost every NPC a model call every few steps).
        self.memory.forget_overflow();
        if turn.closing {
            return Ok(Decision { text: String::new(), settled: None, acted_on: None, reasoning: None });
        }
        let name = self.me.name.as_str();
        let roster: Vec<&str> = turn.roster.iter().map(|n| n.as_str()).collect();
        let system = render(
            "npc_system",
            context! { name => name, environment => self.scenario.environment, profile => self.me.profile,
            goal => self.me.goal, backstory => self.me.backstory, facilities => self.scenario.facilities,
            roster => roster },
        )?;
        let small = self.llm.small_model();
        let prompt = render(
            "npc_act",
            context! { name => name, start => turn.start, end => turn.end, minutes => turn.step_minutes,
            memory => self.memory.recent().collect::<Vec<_>>(), small => small },
        )?;
        // A small model answers its own profile or a line it saw back as its action: such a copy is refused
        // like a placeholder. What it did itself before may come back (staying at the stage is an activity).
        let sources: Vec<String> = system
            .lines()
            .chain(prompt.lines())
            .map(|l| l.trim_start_matches("- ").to_owned())
            .filter(|l| !l.contains(&format!("{name} chose to:")))
            .collect();
        let schema = if small { small_schema(name) } else { crate::schemas::npc_act() };
        let answer = self
            .llm
            .json_checked(
                Purpose::NpcAct,
                vec![ChatMessage::system(system), ChatMessage::user(prompt)],
                &schema,
                90,
                |a: &NpcAction| {
                    usable_action(&a.action)?;
                    match copied_from(&a.action, sources.iter().map(String::as_str)).filter(|_| small) {
                        Some(line) => {
                            Err(format!("the action copies the line {line:?} instead of saying what {name} does"))
                        }
                        None => Ok(()),
                    }
                },
            )
            .await;
        let text = match answer {
            Ok(a) => a.action.trim().to_owned(),
            // An answer unusable twice must not end the NPC (a restart would get the same cached answer):
            // it stays in the scene, and the log says why.
            Err(LlmError::Malformed { reason, answer, .. }) => {
                tracing::warn!(%reason, %answer, "no usable action from the model; staying put this step");
                format!("{name} stays put and watches the party")
            }
            Err(e) => return Err(e.into()),
        };
        self.memory.remember(format!("[{}] {} chose to: {}", turn.start, name, text));
        Ok(Decision { text, settled: None, acted_on: None, reasoning: None })
    }
}

/// Verbs a small model's NPC action may start with (after the name): measured on the 135M model, an
/// action left free came back as the NPC's profile ("Bob is a staff member at the party; ...").
const SMALL_VERBS: &[&str] = &[
    "asks",
    "brings",
    "calls",
    "carries",
    "chats",
    "checks",
    "cleans",
    "dances",
    "drinks",
    "eats",
    "finds",
    "fixes",
    "gets",
    "gives",
    "goes",
    "greets",
    "grabs",
    "guides",
    "helps",
    "hands",
    "invites",
    "joins",
    "leads",
    "listens",
    "looks",
    "makes",
    "meets",
    "moves",
    "offers",
    "orders",
    "paints",
    "plays",
    "pours",
    "prepares",
    "rests",
    "runs",
    "serves",
    "sets",
    "shows",
    "sings",
    "sits",
    "sips",
    "smiles",
    "stands",
    "starts",
    "stretches",
    "takes",
    "talks",
    "tells",
    "tidies",
    "tries",
    "visits",
    "walks",
    "watches",
    "waves",
    "welcomes",
];

/// A small model's action: `{"action": "<Name> <verb> ..."}`, one of [`SMALL_VERBS`] after the name, with
/// no `<`, `>`, `{` or `}` (a template's slot cannot be copied).
fn small_schema(name: &str) -> Schema {
    let head = format!("{} ({}) ", regex_literal(name), SMALL_VERBS.join("|"));
    Schema::new(
        "npc_act_small",
        serde_json::json!({"type": "object", "additionalProperties": false, "required": ["action"],
               "properties": {"action": {"type": "string", "pattern": slotless_pattern(&head, 8, 180)}}}),
    )
}

/// A usable action says something: not empty, not the prompt's placeholder.
fn usable_action(action: &str) -> Result<(), String> {
    content_problem("the action", action).map_or(Ok(()), Err)
}

#[cfg(test)]
mod tests {
    use super::usable_action;

    #[test]
    fn the_small_schema_starts_with_the_name_and_a_verb() {
        let pattern = super::small_schema("Bob").schema["properties"]["action"]["pattern"].as_str().unwrap().to_owned();
        assert!(pattern.starts_with("^Bob (asks|"), "{pattern}");
        assert!(pattern.ends_with("{8,180}$"), "{pattern}");
    }

    #[test]
    fn empty_and_placeholder_actions_are_refused() {
        assert!(usable_action(" ").is_err());
        assert!(usable_action("<one sentence>").unwrap_err().contains("placeholder"));
        assert!(usable_action("Bob tunes his guitar by the stage").is_ok());
    }
}
