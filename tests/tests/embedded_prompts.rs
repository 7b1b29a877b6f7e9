//! The embedded model (real SmolLM2-135M-Instruct, prepared by the project's own setup) answers every
//! structured prompt kind the agents and the GM use with JSON that follows the schema, parsed strictly.

use agents::prompts::render;
use agents::{proposal, schemas};
use llm::embedded::EmbeddedBackend;
use llm::{Backend, ChatMessage, ChatRequest, Purpose, Schema};
use minijinja::context;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn model_dir() -> PathBuf {
    std::env::var_os("D2A_MODEL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../models"))
}

async fn ask(
    backend: &EmbeddedBackend,
    purpose: Purpose,
    system: &str,
    user: String,
    schema: Schema,
    max_tokens: u32,
) -> Value {
    let request = ChatRequest {
        purpose,
        messages: vec![ChatMessage::system(system), ChatMessage::user(user)],
        schema: Some(schema.clone()),
        max_tokens,
        temperature: 0.0,
        seed: Some(5),
    };
    let answer = backend.chat(&request).await.unwrap();
    serde_json::from_str(&answer.text)
        .unwrap_or_else(|e| panic!("{} answer is not strict JSON ({e}): {}", schema.name, answer.text))
}

#[tokio::test(flavor = "multi_thread")]
async fn every_structured_prompt_kind_gets_a_schema_valid_answer() {
    let scenario =
        scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml")).unwrap();
    let backend = EmbeddedBackend::load(&model_dir()).expect("the embedded model loads");
    let dims: Vec<&str> = scenario.dimensions.iter().map(|d| d.name.as_str()).collect();
    let roster = vec!["Alice", "Bob", "Charlie"];
    let system = render(
        "d2a_system",
        context! { name => "Alice", environment => scenario.environment, profile => "A guest.", goal => scenario.d2a.goal,
                   traits => vec!["Alice is extremely sociable", "Alice is slightly gluttonous"],
                   facilities => scenario.facilities, roster => roster },
    )
    .unwrap();
    let desires: Vec<Value> = dims.iter().map(|d| serde_json::json!({"dimension": d, "text": "feels so-so"})).collect();
    let base = context! { name => "Alice", start => "09:00 AM", end => "09:20 AM", minutes => 20,
    memory => vec!["[09:00 AM] Bob greets the guests."], desires => desires, width => 3 };

    let others = ["Bob", "Charlie"];
    // The paper's free proposal (the default) and the company slots (the aid for small models).
    let free = proposal::free(3);
    let free_labels: Vec<&str> = free.iter().map(|s| s.key.as_str()).collect();
    let free_base = context! { ..base.clone(), ..context! { others => others, labels => free_labels, slotted => false,
    example => proposal::example(&free) } };
    let v = ask(
        &backend,
        Purpose::Proposal,
        &system,
        render("propose", &free_base).unwrap(),
        proposal::schema(&free, &[]),
        240,
    )
    .await;
    let parsed: proposal::Proposal = serde_json::from_value(v.clone()).expect("the free proposal's shape");
    let found = parsed.candidates(&free);
    assert!(found.problems.is_empty() && found.usable.len() == 3, "{:?}: {v}", found.problems);

    let slots = proposal::slots(3, &others, 1);
    let labels: Vec<&str> = slots.iter().map(|s| s.key.as_str()).collect();
    let base = context! { ..base, ..context! { others => others, labels => labels, slotted => true, example => proposal::example(&slots) } };
    let v = ask(
        &backend,
        Purpose::Proposal,
        &system,
        render("propose", &base).unwrap(),
        proposal::schema(&slots, &[]),
        240,
    )
    .await;
    let parsed: proposal::Proposal = serde_json::from_value(v.clone()).expect("the proposal's shape");
    let found = parsed.candidates(&slots);
    assert!(found.problems.is_empty(), "{:?}: {v}", found.problems);
    let candidates = found.usable;
    assert!(candidates[0].contains("Bob") && candidates[2].contains("Charlie"), "companions named: {candidates:?}");

    let keys = format!("{{{}}}", dims.iter().map(|d| format!("\"{d}\": \"...\"")).collect::<Vec<_>>().join(", "));
    let prompt = render(
        "imagine",
        context! { ..base.clone(), ..context! { activity => "Dance on the dance floor", keys => keys } },
    )
    .unwrap();
    let v = ask(&backend, Purpose::Imagine, &system, prompt, schemas::imagine(&dims), 310).await;
    for d in &dims {
        assert!(v[*d].is_string(), "imagined state lacks {d}: {v}");
    }

    let candidates: Vec<Value> = ["Dance", "Get a juice", "Rest"]
        .iter()
        .map(|a| serde_json::json!({"activity": a, "states": [{"dimension": "joyfulness", "text": "happier"}]}))
        .collect();
    let prompt = render("select", context! { ..base.clone(), ..context! { candidates => candidates } }).unwrap();
    let v = ask(&backend, Purpose::Select, &system, prompt, schemas::select(3), 16).await;
    assert!((1..=3).contains(&v["choice"].as_i64().expect("an integer choice")), "{v}");

    let event = context! { anchor => scenario.dimensions[1].description, name => "Alice", dimension => "thirst",
    action => "Drink a juice at the juice bar", outcome => "Alice drinks a fresh orange juice." };
    let prompt =
        render("rate", context! { ..event.clone(), ..context! { previous => 6, reflections => Vec::<String>::new() } })
            .unwrap();
    let v = ask(&backend, Purpose::ValueUpdate, &system, prompt, schemas::value_update(), 90).await;
    assert!((0..=10).contains(&v["value"].as_i64().expect("an integer value")), "{v}");
    assert!(v["reason"].is_string(), "{v}");

    let prompt = render("check", context! { ..event, ..context! { previous => 6, current => 2 } }).unwrap();
    let v = ask(&backend, Purpose::Check, &system, prompt, schemas::check(), 16).await;
    assert!(["a", "b"].contains(&v["answer"].as_str().expect("a or b")), "{v}");

    let bob = scenario.participant("Bob").unwrap();
    let npc_system = render(
        "npc_system",
        context! { name => "Bob", environment => scenario.environment, profile => bob.profile, goal => bob.goal,
        backstory => bob.backstory, facilities => scenario.facilities, roster => vec!["Alice", "Bob", "Charlie"] },
    )
    .unwrap();
    let prompt = render("npc_act", context! { name => "Bob", start => "09:00 AM", end => "09:20 AM", minutes => 20, memory => Vec::<String>::new() }).unwrap();
    let v = ask(&backend, Purpose::NpcAct, &npc_system, prompt, schemas::npc_act(), 70).await;
    assert!(v["action"].as_str().is_some_and(|a| a.len() >= 5), "{v}");

    let v = ask(
        &backend,
        Purpose::Resolve,
        "You are the Game Master. Only these exist: food trucks, a dance floor.",
        "Resolve what Bob attempted: \"swim in the pool\". Answer as JSON.".into(),
        gamemaster::resolve::schema(),
        280,
    )
    .await;
    assert!(
        v["feasible"].is_boolean() && v["missing"].is_string() && v["outcome"].as_str().is_some_and(|o| o.len() >= 5),
        "{v}"
    );
    assert!(["place", "holding", "change"].iter().all(|k| v[*k].is_string()), "the world facts: {v}");

    let prompt = render(
        "summarize",
        context! { name => "Alice", summary => "", lines => vec!["[09:00 AM] Alice chose to: get a juice", "[09:00 AM] Bob greets the guests."],
        max_chars => 300 },
    )
    .unwrap();
    let request = ChatRequest {
        purpose: Purpose::Summarize,
        messages: vec![ChatMessage::system(&system), ChatMessage::user(prompt)],
        schema: None,
        max_tokens: 100,
        temperature: 0.0,
        seed: Some(5),
    };
    let summary = backend.chat(&request).await.unwrap().text;
    assert!(!summary.trim().is_empty(), "a summary in prose");
}

/// The embedded default's own prompts (a small model's: `small_model` on, as `--llm embedded` sets it)
/// give a GM resolution and a proposal the code can use, by the code's own checks: the resolution neither
/// falls back nor lacks a place, the proposal has no activity that is a placeholder, a copied label or
/// copied text. What they say is the model's business.
#[tokio::test(flavor = "multi_thread")]
async fn a_resolution_and_a_proposal_on_the_small_model_prompts_are_usable() {
    use bus_schema::ParticipantName;
    use gamemaster::resolve::{resolve, Situation, StepAction, StepContext, Window};
    let scenario =
        scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml")).unwrap();
    let backend = EmbeddedBackend::load(&model_dir()).expect("the embedded model loads");
    let options = llm::client::ClientOptions { small_model: true, seed: Some(5), ..Default::default() };
    let client = llm::LlmClient::new(std::sync::Arc::new(backend), options);

    let roster: Vec<ParticipantName> =
        ["Alice", "Bob", "Charlie"].iter().map(|n| ParticipantName::new(*n).unwrap()).collect();
    let window = Window { step: 1, start: "09:00 AM".into(), end: "09:20 AM".into(), minutes: 20 };
    let everyone = vec![
        StepAction { agent: "Alice".into(), text: "Get a lemonade at the beverage stands, with Bob".into() },
        StepAction { agent: "Bob".into(), text: "Bob greets the guests in the networking lounge".into() },
        StepAction { agent: "Charlie".into(), text: "Charlie takes photos at the photo booths".into() },
    ];
    let step = StepContext { scenario: &scenario, roster: &roster, window: &window, everyone: &everyone };
    let (outcome, note) =
        resolve(&client, &step, &Situation::default(), &roster[0], &everyone[0].text).await.expect("a resolution");
    let served = note.usage.iter().find(|u| u.purpose == "resolve").expect("the resolution's usage");
    assert_eq!(served.fell_back, 0, "usable on the first or second ask: {outcome:?}");
    assert!(
        scenario.places().iter().any(|p| note.place == format!("the {p}")),
        "a place of the scenario for Alice: {note:?}"
    );
    assert!(outcome.text.starts_with("Alice "), "{outcome:?}");

    let system = render(
        "d2a_system",
        context! { name => "Alice", environment => scenario.environment, profile => "Alice is a guest at the party.",
        goal => scenario.d2a.goal, traits => vec!["Alice is extremely sociable"], facilities => scenario.facilities,
        roster => vec!["Alice", "Bob", "Charlie"] },
    )
    .unwrap();
    let others = ["Charlie", "Bob"];
    let slots = proposal::slots(3, &others, 1);
    let labels: Vec<&str> = slots.iter().map(|s| s.key.as_str()).collect();
    let desires: Vec<Value> = ["hunger", "thirst", "joyfulness"]
        .iter()
        .map(|d| serde_json::json!({"dimension": d, "text": "a bit low"}))
        .collect();
    // The menu dealt as the agent deals it: one list per slot.
    let menu: Vec<String> = scenario.menu().into_iter().map(|a| a.imperative).collect();
    let choices = proposal::deal(&menu, 3, &mut scenario::draw::rng_for(5, "Alice", 1, "companions"));
    let choice_lists: Vec<(&str, &Vec<String>)> = labels.iter().copied().zip(&choices).collect();
    let prompt = render(
        "propose",
        context! { name => "Alice", start => "09:00 AM", end => "09:20 AM", minutes => 20,
        memory => vec!["[09:00 AM] Alice is at the party and has just arrived."], desires => desires, width => 3,
        others => others, labels => labels, slotted => true, example => proposal::example(&slots),
        choices => choice_lists },
    )
    .unwrap();
    let answer: proposal::Proposal = client
        .json_checked(
            Purpose::Proposal,
            vec![ChatMessage::system(&system), ChatMessage::user(prompt)],
            &proposal::schema(&slots, &choices),
            250,
            |p: &proposal::Proposal| p.candidates(&slots).without_repeat(None).check(),
        )
        .await
        .expect("a usable proposal on the first or second ask");
    let found = answer.candidates(&slots);
    assert!(found.problems.is_empty(), "every activity usable: {:?} {:?}", found.problems, found.usable);
    let copied = |a: &str| llm::copied_from(a, system.lines().chain(["Alice is at the party and has just arrived."]));
    assert!(found.usable.iter().all(|a| copied(a).is_none()), "no activity copies the prompt: {:?}", found.usable);
    eprintln!("resolution: {} (at {})\nproposal: {:?}", outcome.text, note.place, found.usable);
}
