//! The GM remembers the world across steps and resolves one step's actions in an initiative order, each
//! resolution seeing the ones before it. The GM is the real process; the three participants are scripted
//! stand-ins (test doubles of agent processes) so the actions are exactly these, and the model is the
//! scripted double, whose resolutions read the prompt: where the people an action names are, and what is
//! already settled for them this step.

use serde_json::Value;
use test_support::party::{scripted_participant, HandMadeParty, OUTDOOR, STALL};
use test_support::procs::within_while;
use test_support::scripted_llm::ScriptedLlm;

fn alice(step: u32) -> String {
    match step {
        1 => "Get a fresh orange juice at the juice bars".into(),
        _ => "Dance with Bob on the dance floor".into(),
    }
}

fn bob(step: u32) -> String {
    match step {
        1 => "Bob walks over to the beverage stands for a drink".into(),
        _ => "Bob walks off to the beverage stands to restock the lemonade, away from Alice".into(),
    }
}

fn charlie(_step: u32) -> String {
    "Charlie takes photos at the photo booths".into()
}

/// The user message of the resolution of `agent`'s action in the step starting at `start`.
fn resolve_prompt(llm: &ScriptedLlm, start: &str, agent: &str) -> String {
    let needle = format!("Resolve what {agent} attempted");
    llm.seen()
        .into_iter()
        .filter(|s| s.schema == "resolve")
        .map(|s| s.body["messages"][1]["content"].as_str().unwrap_or("").to_owned())
        .find(|p| p.starts_with(&format!("It is {start}")) && p.contains(&needle))
        .unwrap_or_else(|| panic!("no resolution of {agent} at {start}"))
}

#[tokio::test(flavor = "multi_thread")]
async fn the_gm_remembers_whereabouts_and_resolves_actions_that_touch_each_other_consistently() {
    let llm = ScriptedLlm::start();
    let party = HandMadeParty::start("world", OUTDOOR, llm.url(), 11);
    let mut gm = party.gm("gm", 2, &["--resend-ms", "200"]);
    let (a, b, c) = within_while(STALL, "the closing turns of the three stand-ins", &mut gm, &party.log("gm"), async {
        tokio::join!(
            scripted_participant(&party.endpoint, &party.run, "Alice", alice),
            scripted_participant(&party.endpoint, &party.run, "Bob", bob),
            scripted_participant(&party.endpoint, &party.run, "Charlie", charlie),
        )
    })
    .await;
    assert!(party.exit_of(gm, "gm").await.success(), "{}", std::fs::read_to_string(party.log("gm")).unwrap());

    // The first turn tells each participant where it is and that the day begins.
    assert!(
        a[0].perceptions.iter().any(|p| p == "[09:00 AM] Alice is at the party and has just arrived."),
        "{:?}",
        a[0]
    );
    assert!(b[0].perceptions.iter().any(|p| p.contains("Bob is a staff member at the party")), "{:?}", b[0]);
    assert!(!c[0].perceptions.iter().any(|p| p.contains("Alice is at the party")), "one's own arrival only");

    // Step 2: Alice's dance with Bob is resolved knowing where step 1 left Bob, and what happened to him.
    let prompt = resolve_prompt(&llm, "09:20 AM", "Alice");
    assert!(prompt.contains("- Bob: at the beverage stands"), "Bob's whereabouts reach the resolver:\n{prompt}");
    assert!(prompt.contains("Earlier today:\n"), "{prompt}");
    assert!(prompt.contains("- [09:00 AM] Bob does it: Bob walks over"), "what Bob did reaches it:\n{prompt}");
    let step1 = resolve_prompt(&llm, "09:00 AM", "Alice");
    assert!(step1.contains("- Bob: at the networking lounge"), "the scenario's starting place:\n{step1}");

    // Alice's and Bob's step-2 actions touch each other: whichever was resolved second saw the first's
    // outcome, and its own outcome agrees with it.
    let trace = party.trace();
    let outcome = |agent: &str| -> String {
        let r: &Value = trace.iter().find(|r| r["agent"] == agent && r["step"] == 2).expect("a step-2 record");
        r["outcome"].as_str().unwrap().to_owned()
    };
    let (alice_out, bob_out) = (outcome("Alice"), outcome("Bob"));
    let alice_prompt = resolve_prompt(&llm, "09:20 AM", "Alice");
    let bob_prompt = resolve_prompt(&llm, "09:20 AM", "Bob");
    let alice_second = alice_prompt.contains(&format!("- Bob: {bob_out}"));
    let bob_second = bob_prompt.contains(&format!("- Alice: {alice_out}"));
    assert!(alice_second != bob_second, "exactly one of the two saw the other's outcome");
    if alice_second {
        assert!(alice_out.contains(&bob_out), "Alice's outcome agrees with Bob's: {alice_out}\n{alice_prompt}");
    } else {
        assert!(bob_out.contains(&alice_out), "Bob's outcome agrees with Alice's: {bob_out}");
    }
}
