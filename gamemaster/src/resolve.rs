//! Resolving one action into an outcome that uses only what the scenario provides and agrees with the world
//! record and with the outcomes already settled in the same step.

use crate::error::GmError;
use crate::prompts::render;
use crate::world::{WorldNote, WorldView};
use bus_schema::{Outcome, ParticipantName};
use llm::{
    content_problem, copied_from, is_placeholder, placeholder_fragment, regex_literal, tells_of, ChatMessage,
    LlmClient, LlmError, Purpose, Schema,
};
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
    #[serde(default)]
    place: String,
    #[serde(default)]
    holding: String,
    #[serde(default)]
    change: String,
    /// Made by the GM when the model gave no usable answer: it says nothing of the world.
    #[serde(skip)]
    fallback: bool,
}

/// The step being resolved: the same for every action of it.
#[derive(Debug, Clone, Copy)]
pub struct StepContext<'a> {
    /// The world's facilities and environment.
    pub scenario: &'a Scenario,
    /// Who takes part in the step.
    pub roster: &'a [ParticipantName],
    /// The step's time window.
    pub window: &'a Window,
    /// Everyone's action of the step (they act at the same time).
    pub everyone: &'a [StepAction],
}

/// What a resolution sees besides the action: the world record and this step's earlier outcomes.
#[derive(Debug, Clone, Default)]
pub struct Situation {
    /// The world as of the end of the last step, as it matters to this action.
    pub world: WorldView,
    /// Outcomes already resolved in this step (earlier in its initiative order).
    pub settled: Vec<Outcome>,
}

/// Asks the model what happens when `agent` attempts `action`, given everyone's simultaneous actions, the
/// world record and the outcomes already settled this step (a small model's prompt leaves the settled
/// outcomes out: it copied them); returns the outcome and what it changes.
///
/// The model must say whether the action is feasible with the scenario's facilities; an infeasible action
/// becomes a failed outcome that names what was missing, whatever the narration says.
pub async fn resolve(
    llm: &LlmClient,
    step: &StepContext<'_>,
    situation: &Situation,
    agent: &ParticipantName,
    action: &str,
) -> Result<(Outcome, WorldNote), GmError> {
    let StepContext { scenario, roster, window, everyone } = *step;
    if action.trim().is_empty() {
        let outcome = Outcome {
            step: window.step,
            agent: agent.clone(),
            action: String::new(),
            text: format!("{agent} did nothing in particular."),
            failed: false,
        };
        return Ok((outcome, WorldNote::unchanged(agent.clone())));
    }
    let roster: Vec<&str> = roster.iter().map(|n| n.as_str()).collect();
    let settled: Vec<String> = situation.settled.iter().map(|o| format!("{}: {}", o.agent, o.text)).collect();
    // Its own accounting: resolutions of one step run at once, and each trace record shows its own.
    let llm = llm.scoped();
    let answer = if llm.small_model() {
        let small = SmallAsk::new(scenario, &roster, window, everyone, situation, agent, action)?;
        llm.json_checked(Purpose::Resolve, small.messages.clone(), &small.schema, 120, |j: &SmallJudgement| {
            small.check(j)
        })
        .await
        .map(|j| j.into_judgement())
    } else {
        let system = render(
            "resolve_system",
            context! { environment => scenario.environment, facilities => scenario.facilities, roster => roster },
        )?;
        let prompt = render(
            "resolve",
            context! { start => window.start, end => window.end, minutes => window.minutes, actions => everyone,
            agent => agent.as_str(), action => action, world => situation.world, settled => settled },
        )?;
        llm.json_checked(
            Purpose::Resolve,
            vec![ChatMessage::system(system), ChatMessage::user(prompt)],
            &schema(),
            280,
            check,
        )
        .await
    };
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
    let mut usage = llm.usage();
    if judgement.fallback && !usage.iter().any(|u| u.purpose == Purpose::Resolve.as_str() && u.fell_back > 0) {
        // A fallback the client did not see (it passed an answer the GM could not use) counts all the same.
        llm.count_fallback(Purpose::Resolve);
        usage = llm.usage();
    }
    let note = WorldNote {
        agent: agent.clone(),
        place: fact(&judgement.place),
        holding: (!judgement.fallback).then(|| fact(&judgement.holding)),
        change: fact(&judgement.change),
        usage,
    };
    Ok((to_outcome(window.step, agent, action, judgement), note))
}

/// A small model's resolution (the embedded default): what happens, in a sentence that starts with the
/// actor's name, and the place where the actor ends up, chosen by the grammar from the places the action
/// names (else all of [`small_places`]).
/// Feasibility and the other world facts are left out: measured on the 135M model, the full answer came back
/// as the prompt's own placeholders at every resolution of a run.
#[derive(Debug, Deserialize)]
struct SmallJudgement {
    outcome: String,
    place: String,
}

impl SmallJudgement {
    fn into_judgement(self) -> Judgement {
        Judgement {
            feasible: true,
            missing: String::new(),
            outcome: self.outcome,
            place: self.place,
            holding: String::new(),
            change: String::new(),
            fallback: false,
        }
    }
}

/// Where a small model's resolution may put the actor: the scenario's short places ("the dance floor") that
/// afford something on its menu (not "the security personnel"), else all its short places, else its
/// facilities.
fn small_places(scenario: &Scenario) -> Vec<String> {
    let menu = scenario.menu();
    let places = scenario.places();
    let afforded: Vec<&String> =
        places.iter().filter(|p| menu.iter().any(|m| m.imperative.ends_with(&format!(" the {p}")))).collect();
    match (afforded.is_empty(), places.is_empty()) {
        (false, _) => afforded.iter().map(|p| format!("the {p}")).collect(),
        (true, false) => places.iter().map(|p| format!("the {p}")).collect(),
        (true, true) => scenario.facilities.clone(),
    }
}

/// The prompt, schema and checks of a small model's resolution.
struct SmallAsk {
    messages: Vec<ChatMessage>,
    schema: Schema,
    /// Lines of the prompt an outcome must not be a copy of (the instructions, the world
    /// record; not the actions, which an outcome may well repeat).
    sources: Vec<String>,
    /// The actor's action: an outcome that retells it is no copy of a line that reads alike.
    action: String,
}

impl SmallAsk {
    fn new(
        scenario: &Scenario,
        roster: &[&str],
        window: &Window,
        everyone: &[StepAction],
        situation: &Situation,
        agent: &ParticipantName,
        action: &str,
    ) -> Result<Self, GmError> {
        let system = render(
            "resolve_small_system",
            context! { environment => scenario.environment, facilities => scenario.facilities, roster => roster },
        )?;
        let prompt = render(
            "resolve_small",
            context! { start => window.start, minutes => window.minutes, actions => everyone, agent => agent.as_str(),
            action => action, world => situation.world },
        )?;
        let actions: Vec<String> = everyone.iter().map(|a| a.text.clone()).collect();
        let sources = system
            .lines()
            .chain(prompt.lines())
            .map(|l| l.trim_start_matches("- ").to_owned())
            .filter(|l| !actions.iter().any(|a| l.ends_with(a.as_str())))
            .collect();
        // Where the action says it happens, the actor is there; an action of the scenario's menu is retold in
        // its own words (measured on the 135M model: left to choose both, it put an actor who got a lemonade
        // at the beverage stands "at the restroom facilities", taking photos).
        let places = small_places(scenario);
        let lower = action.to_lowercase();
        let named: Vec<String> = places.iter().filter(|p| lower.contains(p.as_str())).cloned().collect();
        let retold = scenario
            .menu()
            .into_iter()
            .map(|m| (m.imperative.to_lowercase(), format!("{agent} {}", m.third_person)))
            .find(|(imperative, third)| lower.starts_with(imperative) || lower.starts_with(&third.to_lowercase()))
            .map(|(_, third)| third);
        Ok(Self {
            messages: vec![ChatMessage::system(system), ChatMessage::user(prompt)],
            schema: small_schema(agent, if named.is_empty() { &places } else { &named }, retold.as_deref()),
            sources,
            action: action.to_owned(),
        })
    }

    /// Usable: an outcome that is neither a placeholder nor a copy of the prompt, and a place.
    fn check(&self, j: &SmallJudgement) -> Result<(), String> {
        if let Some(problem) = content_problem("the outcome", &j.outcome) {
            return Err(problem);
        }
        if let Some(line) = copied_from(&j.outcome, self.sources.iter().map(String::as_str))
            .filter(|_| !tells_of(&j.outcome, &self.action))
        {
            return Err(format!("the outcome copies the prompt's line {line:?} instead of saying what happens"));
        }
        if j.place.trim().is_empty() {
            return Err("the place is missing".into());
        }
        Ok(())
    }
}

/// The small model's answer: `{"place": <one of the places>, "outcome": "<Name> <verb> ..."}`. The place
/// comes first, so that the narration follows from it; the outcome starts with the actor's name and a
/// doing verb ([`llm::small::DOING_VERBS`]: measured on the 135M model, an outcome left to start as it
/// liked came back as "Charlie is at the party ...", a copy of an outcome already told with the name
/// changed), or with `retold` (the action in the third person, when it is one of the scenario's menu) and
/// then how it goes; it may hold no template slot, colon or semicolon. The places are the scenario's
/// short ones ([`Scenario::places`]), or its facilities when it has none.
pub fn small_schema(agent: &ParticipantName, places: &[String], retold: Option<&str>) -> Schema {
    let outcome = match retold {
        Some(retold) => llm::small::narration_pattern(&regex_literal(retold), 0, 120),
        None => llm::small::narration_pattern(
            &format!("{} ({}) ", regex_literal(agent.as_str()), llm::small::DOING_VERBS.join("|")),
            8,
            160,
        ),
    };
    Schema::new(
        "resolve_small",
        json!({"type": "object", "additionalProperties": false, "required": ["place", "outcome"],
               "properties": {"place": {"type": "string", "enum": places},
                              "outcome": {"type": "string", "pattern": outcome}}}),
    )
}

/// A world fact as the model stated it; a copied placeholder or "none" says nothing.
fn fact(text: &str) -> String {
    let t = text.trim();
    let nothing = ["none", "nothing", "empty", "n/a", "unknown", "unchanged"];
    if is_placeholder(t)
        || placeholder_fragment(t).is_some()
        || nothing.contains(&t.trim_end_matches('.').to_lowercase().as_str())
    {
        String::new()
    } else {
        t.to_owned()
    }
}

/// A usable judgement narrates something: not empty, not the prompt's placeholder.
fn check(j: &Judgement) -> Result<(), String> {
    content_problem("the outcome", &j.outcome).map_or(Ok(()), Err)
}

/// The judgement the GM falls back on when the model gave none it could use.
fn as_attempted(agent: &ParticipantName, action: &str) -> Judgement {
    let action = action.trim().trim_end_matches('.');
    Judgement {
        feasible: true,
        missing: String::new(),
        outcome: format!("{agent} goes ahead: {action}."),
        place: String::new(),
        holding: String::new(),
        change: String::new(),
        fallback: true,
    }
}

/// The resolver's answer: feasible with the scenario's facilities? what was missing? what happens?
pub fn schema() -> Schema {
    Schema::new(
        "resolve",
        json!({"type": "object", "additionalProperties": false,
               "required": ["feasible", "missing", "outcome", "place", "holding", "change"],
               "properties": {"feasible": {"type": "boolean"}, "missing": {"type": "string", "maxLength": 80},
                              "outcome": {"type": "string", "minLength": 5, "maxLength": 300},
                              "place": {"type": "string", "maxLength": 80},
                              "holding": {"type": "string", "maxLength": 80},
                              "change": {"type": "string", "maxLength": 120}}}),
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

    fn judgement(outcome: &str) -> Judgement {
        Judgement { outcome: outcome.into(), ..as_attempted(&ParticipantName::new("Bob").unwrap(), "") }
    }

    #[test]
    fn a_small_models_outcome_retells_a_menu_action_at_the_place_it_names() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml");
        let scenario = scenario::load(&path).unwrap();
        let roster = ["Alice", "Bob"];
        let window = Window { step: 1, start: "09:00 AM".into(), end: "09:20 AM".into(), minutes: 20 };
        let alice = ParticipantName::new("Alice").unwrap();
        let ask = |action: &str| {
            let everyone = [StepAction { agent: "Alice".into(), text: action.into() }];
            SmallAsk::new(&scenario, &roster, &window, &everyone, &Situation::default(), &alice, action).unwrap()
        };
        let menu = ask("Have a drink at the beverage stands, with Bob").schema.schema;
        assert_eq!(menu["properties"]["place"]["enum"], json!(["the beverage stands"]));
        let pattern = menu["properties"]["outcome"]["pattern"].as_str().unwrap();
        assert!(pattern.starts_with("^Alice has a drink at the beverage stands["), "{pattern}");
        let npc = ask("Alice rests for a while at the quiet tents").schema.schema;
        let pattern = npc["properties"]["outcome"]["pattern"].as_str().unwrap();
        assert!(pattern.starts_with("^Alice rests for a while at the quiet tents["), "an NPC's menu action: {pattern}");
        let free = ask("Sing a song").schema.schema;
        let anywhere = free["properties"]["place"]["enum"].as_array().unwrap();
        assert!(anywhere.len() >= 25, "no place named: any place");
        assert!(!anywhere.contains(&json!("the security personnel")), "a place that affords nothing is none");
        let pattern = free["properties"]["outcome"]["pattern"].as_str().unwrap();
        assert!(pattern.starts_with("^Alice (asks|"), "{pattern}");
    }

    #[test]
    fn world_facts_that_say_nothing_are_dropped() {
        assert_eq!(fact(" the dance floor "), "the dance floor");
        assert_eq!(fact("None."), "");
        assert_eq!(fact("<where Bob is>"), "");
    }

    #[test]
    fn infeasible_judgement_becomes_a_failed_outcome_naming_what_was_missing() {
        let bob = ParticipantName::new("Bob").unwrap();
        let j = Judgement { feasible: false, missing: "a swimming pool".into(), ..judgement("Bob looks around.") };
        let o = to_outcome(2, &bob, "swim in the pool", j);
        assert!(o.failed);
        assert!(o.text.contains("a swimming pool is not available"), "{}", o.text);
        let ok = to_outcome(2, &bob, "dance", judgement("Bob dances."));
        assert!(!ok.failed);
        assert_eq!(ok.text, "Bob dances.");
    }

    #[test]
    fn placeholders_are_refused_and_the_fallback_keeps_the_action() {
        let j = judgement;
        assert!(check(&j("<what happens>")).unwrap_err().contains("placeholder"));
        assert!(check(&j("  ")).is_err());
        assert!(check(&j("Bob dances by the stage.")).is_ok());
        let bob = ParticipantName::new("Bob").unwrap();
        let o = to_outcome(3, &bob, "Dance by the stage.", as_attempted(&bob, "Dance by the stage."));
        assert_eq!((o.text.as_str(), o.failed), ("Bob goes ahead: Dance by the stage.", false));
    }
}
