//! Background agents (the paper's Bob and Charlie): goal, profile, backstory and recent observations in,
//! one in-character action out.

use crate::error::AgentError;
use crate::memory::{observe, Memory};
use crate::prompts::render;
use crate::Decision;
use bus_schema::Turn;
use llm::{content_problem, copied_from, ChatMessage, LlmClient, LlmError, Purpose, Schema};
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
    /// The run seed: a small model's menu is drawn from it per step.
    seed: u64,
}

#[derive(Deserialize)]
struct NpcAction {
    action: String,
}

impl NpcMind {
    /// An NPC playing `me`, in the run of `seed`.
    pub fn new(scenario: Arc<Scenario>, me: Participant, llm: LlmClient, seed: u64) -> Self {
        let memory = Memory::new(scenario.d2a.memory_chars);
        Self { me, scenario, llm, memory, seed }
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

    /// What a small model chooses its action from this step: a draw of [`MENU_OPTIONS`] activities of the
    /// scenario's menu, after the name ("Bob chats and makes new friends at the networking lounges"),
    /// without what the NPC did last step. Empty when the scenario has too small a menu.
    fn options(&self, step: u32) -> Vec<String> {
        use rand::seq::SliceRandom;
        let name = self.me.name.as_str();
        let last = self.memory.last_choice(name);
        let mut options: Vec<String> = self
            .scenario
            .menu()
            .into_iter()
            .map(|a| format!("{name} {}", a.third_person))
            .filter(|o| Some(o.as_str()) != last)
            .collect();
        if options.len() < MENU_OPTIONS {
            return Vec::new();
        }
        options.shuffle(&mut crate::random::rng_for(self.seed, name, step, "menu"));
        options.truncate(MENU_OPTIONS);
        options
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
        let options = if small { self.options(turn.step) } else { Vec::new() };
        let prompt = render(
            "npc_act",
            context! { name => name, start => turn.start, end => turn.end, minutes => turn.step_minutes,
            memory => self.memory.recent().collect::<Vec<_>>(), small => small, options => options },
        )?;
        // A small model answers its own profile or a line it saw back as its action: such a copy is refused
        // like a placeholder. What it did itself before may come back (staying at the stage is an activity).
        let sources: Vec<String> = system
            .lines()
            .chain(prompt.lines())
            .map(|l| l.trim_start_matches("- ").to_owned())
            .filter(|l| !l.contains(&format!("{name} chose to:")) && !options.contains(l))
            .collect();
        let schema = match small {
            true if !options.is_empty() => Schema::new(
                "npc_act_menu",
                serde_json::json!({"type": "object", "additionalProperties": false, "required": ["action"],
                                   "properties": {"action": {"type": "string", "enum": options}}}),
            ),
            true => small_schema(name, &self.scenario.places()),
            false => crate::schemas::npc_act(),
        };
        let answer = self
            .llm
            .json_checked(
                Purpose::NpcAct,
                vec![ChatMessage::system(system), ChatMessage::user(prompt)],
                &schema,
                90,
                |a: &NpcAction| {
                    usable_action(&a.action)?;
                    // A menu's activity is one by construction, whatever line it reads like.
                    let free = small && options.is_empty();
                    match copied_from(&a.action, sources.iter().map(String::as_str)).filter(|_| free) {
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

/// How many of the menu's activities a small model's NPC chooses from in a step: enough to choose, few
/// enough that the prompt stays short (measured: about 12 tokens each).
const MENU_OPTIONS: usize = 8;

/// A small model's action on a scenario without a menu: `{"action": "<Name> <verb> ... at the <place>"}`, a doing verb after the name
/// and one of the scenario's places at the end (see [`llm::small`]): measured on the 135M model, an action
/// left free came back as the NPC's profile ("Bob is a staff member at the party; ...") or as another's
/// outcome with the name changed.
fn small_schema(name: &str, places: &[String]) -> Schema {
    Schema::new(
        "npc_act_small",
        serde_json::json!({"type": "object", "additionalProperties": false, "required": ["action"],
               "properties": {"action": {"type": "string", "pattern": llm::small::doing_pattern(name, 3, 70, places)}}}),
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
    fn the_small_schema_starts_with_the_name_and_a_verb_and_ends_at_a_place() {
        let places = ["stage".to_owned()];
        let schema = super::small_schema("Bob", &places).schema;
        let pattern = schema["properties"]["action"]["pattern"].as_str().unwrap().to_owned();
        assert!(pattern.starts_with("^Bob (asks|"), "{pattern}");
        assert!(pattern.ends_with(" the (stage)$"), "{pattern}");
    }

    #[test]
    fn empty_and_placeholder_actions_are_refused() {
        assert!(usable_action(" ").is_err());
        assert!(usable_action("<one sentence>").unwrap_err().contains("placeholder"));
        assert!(usable_action("Bob tunes his guitar by the stage").is_ok());
    }
}
