//! A fair comparison (issue 27): each kind framed and run as the paper and its reference run it, read from
//! what each process sent to the scripted test double. ReAct sees nothing of the day and no traits; BabyAGI
//! starts with a habits profile and carries the analysis of its last action into task creation; LLMob acts
//! each step from its plan; no baseline's own prompt carries D2A's goal; D2A's imagination analyses first
//! and its selection sees the analyses; a rating sees what others did toward Alice; a re-rating is told the
//! value that was rejected. Every party is hand-made: a router, the GM and one process per participant.

use serde_json::Value;
use test_support::party::{scripted_participant, HandMadeParty, OUTDOOR};
use test_support::scripted_llm::{
    ScriptedLlm, Seen, ANALYSIS, BABYAGI_FIRST, HABITS, LLMOB_FIRST, LLMOB_REPLANNED, REACT_FIRST, REFLECTION, WHY,
};

/// D2A's goal and D2A's gloss of the traits, as the outdoor scenario and `d2a_system.j2` word them.
const D2A_FRAMING: [&str; 2] = ["satisfy your desires in every dimension", "sets how much each desire matters"];
/// The outdoor scenario's plain goal for Alice.
const PLAIN_GOAL: &str = "Alice's goal: Alice wants to enjoy the party in a comfortable way";
/// Alice's trait lines in the outdoor scenario (two of them).
const TRAIT_LINES: [&str; 2] = ["Alice is extremely sociable", "Alice is slightly gluttonous"];

/// Runs the outdoor party for `steps` steps with Alice as `kind` (Bob and Charlie as NPCs) to its end;
/// returns the double (holding every request) and the party (holding the trace).
async fn party(kind: &str, steps: u32) -> (ScriptedLlm, HandMadeParty) {
    let llm = ScriptedLlm::start();
    let party = HandMadeParty::start(&format!("fair-{kind}"), OUTDOOR, llm.url(), 4);
    let as_kind = format!("Alice={kind}");
    let gm = party.gm("gm", steps, &["--resend-ms", "200", "--agent", &as_kind]);
    let _bob = party.agent("Bob", "bob", &[]);
    let _charlie = party.agent("Charlie", "charlie", &[]);
    let _alice = party.agent("Alice", "alice", &["--agent", &as_kind]);
    let status = party.exit_of(gm, "gm").await;
    assert!(status.success(), "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    (llm, party)
}

fn system(s: &Seen) -> &str {
    s.body["messages"][0]["content"].as_str().unwrap_or("")
}

fn user(s: &Seen) -> &str {
    s.body["messages"][1]["content"].as_str().unwrap_or("")
}

/// Alice's own calls as a baseline: not the hidden tracker's ratings, checks and reflections, whose value
/// system stays D2A's for every kind.
fn own_calls(llm: &ScriptedLlm) -> Vec<Seen> {
    llm.seen()
        .into_iter()
        .filter(|s| system(s).contains("simulating Alice"))
        .filter(|s| !["value_update", "check"].contains(&s.schema.as_str()) && !user(s).contains("judged unreasonable"))
        .collect()
}

fn alice(trace: &[Value], step: u64) -> &Value {
    trace.iter().find(|r| r["agent"] == "Alice" && r["step"] == step).expect("Alice's record")
}

/// No prompt of the baseline's own carries D2A's goal or D2A's gloss of the traits.
fn assert_no_d2a_framing(own: &[Seen]) {
    assert!(!own.is_empty());
    for s in own {
        let text = s.body.to_string();
        for d2a in D2A_FRAMING {
            assert!(!text.contains(d2a), "a {} prompt carries D2A's {d2a:?}: {text}", s.schema);
        }
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn react_sees_the_place_its_plain_goal_and_the_time_and_nothing_of_the_day() {
    let (llm, party) = party("react", 3).await;
    let own = own_calls(&llm);
    assert_eq!(own.iter().map(|s| s.schema.as_str()).collect::<Vec<_>>(), ["react"; 3], "one call a step");
    assert_no_d2a_framing(&own);
    let trace = party.trace();
    assert_eq!(alice(&trace, 1)["action"], REACT_FIRST);
    let first_outcome = alice(&trace, 1)["outcome"].as_str().unwrap().to_owned();
    assert!(!first_outcome.is_empty());
    for s in &own {
        let text = s.body.to_string();
        assert!(system(s).contains(PLAIN_GOAL), "the plain goal: {}", system(s));
        assert!(system(s).contains("Juice bars serve freshly squeezed juices"), "the place: {}", system(s));
        for line in TRAIT_LINES {
            assert!(!text.contains(line), "ReAct is shown no trait ({line:?}): {text}");
        }
    }
    for s in &own[1..] {
        let text = s.body.to_string();
        assert!(user(s).contains("It is 09:"), "the time: {}", user(s));
        for earlier in [REACT_FIRST, first_outcome.as_str(), "chose to:", "Bob greets the guests"] {
            assert!(!text.contains(earlier), "a later ReAct prompt holds the earlier {earlier:?}: {text}");
        }
    }
}

/// The memoryful ReAct, an option of ours under its own kind name, does remember: the check above can fail.
#[tokio::test(flavor = "multi_thread")]
async fn react_memory_is_react_that_remembers_the_day() {
    let (llm, party) = party("react-memory", 2).await;
    let own = own_calls(&llm);
    assert_eq!(own.len(), 2);
    assert!(user(&own[1]).contains(&format!("Alice chose to: {REACT_FIRST}")), "{}", user(&own[1]));
    assert_no_d2a_framing(&own);
    assert_eq!(alice(&party.trace(), 1)["kind"], "react-memory");
}

#[tokio::test(flavor = "multi_thread")]
async fn babyagi_starts_from_habits_and_makes_tasks_from_the_analysis_of_its_last_action() {
    let (llm, party) = party("babyagi", 2).await;
    let own = own_calls(&llm);
    // Step 1: habits, a first list (as long as the model makes it), its order. Step 2: the analysis of
    // step 1's action, new tasks from it, the order again.
    let purposes: Vec<&str> = own
        .iter()
        .map(|s| match s.schema.as_str() {
            "" if user(s).contains("habits here") => "habits",
            "" if user(s).contains("did or did not succeed") => "analysis",
            "tasks" if user(s).contains("last task:") => "create",
            "tasks" if user(s).contains("put these tasks in the order") => "prioritize",
            "tasks" => "first list",
            other => other,
        })
        .collect();
    assert_eq!(purposes, ["habits", "first list", "prioritize", "analysis", "create", "prioritize"]);
    // The habits are written from the traits; every later call has the habits instead, and no goal.
    for line in TRAIT_LINES {
        assert!(system(&own[0]).contains(line), "the habits see the traits: {}", system(&own[0]));
    }
    for s in &own[1..] {
        assert!(system(s).contains(&format!("Alice's habits: {HABITS}")), "{}", system(s));
        assert!(!system(s).contains("Alice is extremely sociable"), "no trait lines: {}", system(s));
        assert!(!system(s).contains("Alice's goal"), "BabyAGI has no goal: {}", system(s));
    }
    let done = alice(&party.trace(), 1)["action"].as_str().unwrap().to_owned();
    assert_eq!(done, BABYAGI_FIRST[1]);
    assert!(user(&own[3]).contains(&done), "the analysis is of the last action: {}", user(&own[3]));
    let create = user(&own[4]);
    assert!(create.contains(WHY) && create.contains(&format!("Action: {done}. Analysis: {WHY}")), "{create}");
    assert_no_d2a_framing(&own);
}

#[tokio::test(flavor = "multi_thread")]
async fn llmob_acts_every_step_from_its_plan_for_the_rest_of_the_day() {
    let (llm, party) = party("llmob", 3).await;
    let own = own_calls(&llm);
    let purposes: Vec<String> = own
        .iter()
        .map(|s| match s.schema.as_str() {
            "" if user(s).contains("would likely do the following") => "habits".to_owned(),
            "" if user(s).contains("motivation for the rest of the day") => "motivation".to_owned(),
            other => other.to_owned(),
        })
        .collect();
    assert_eq!(
        purposes,
        [
            "habits",
            "motivation",
            "schedule",
            "act",
            "motivation",
            "replan",
            "schedule",
            "act",
            "motivation",
            "replan",
            "act"
        ],
        "a motivation, a re-plan question once there is a plan, a plan when called for, and an act, every step"
    );
    let acts: Vec<&Seen> = own.iter().filter(|s| s.schema == "act").collect();
    assert!(user(acts[0]).contains(&format!("[09:00 - 10:00] {LLMOB_FIRST}")), "{}", user(acts[0]));
    for act in &acts[1..] {
        assert!(user(act).contains(&format!("[09:00 - 10:00] {LLMOB_REPLANNED}")), "{}", user(act));
        assert!(user(act).contains("What is happening now:\n- "), "{}", user(act));
    }
    for s in &own {
        assert!(system(s).contains(PLAIN_GOAL), "{}", system(s));
        assert!(system(s).contains(&format!("- {}", TRAIT_LINES[0])), "the bare trait lines: {}", system(s));
    }
    let trace = party.trace();
    assert_eq!(alice(&trace, 1)["action"], LLMOB_FIRST, "the act followed the plan");
    assert_eq!(alice(&trace, 3)["action"], LLMOB_REPLANNED);
    assert_no_d2a_framing(&own);
}

/// D2A in a party where Bob (a scripted stand-in) turns to Alice at step 1: her imagination analyses first
/// and her selection sees the analyses; the ratings of step 1 see what Bob did toward her; a re-rating is
/// told which value was rejected.
#[tokio::test(flavor = "multi_thread")]
async fn d2a_imagines_with_an_analysis_and_rates_against_everything_it_observed() {
    const BOB: &str = "Bob walks up to Alice and invites her to the dance floor";
    let llm = ScriptedLlm::start();
    let party = HandMadeParty::start("fair-d2a", OUTDOOR, llm.url(), 4);
    let gm = party.gm("gm", 2, &["--resend-ms", "200"]);
    let (endpoint, run) = (party.endpoint.clone(), party.run.clone());
    let bob = tokio::spawn(async move {
        scripted_participant(&endpoint, &run, "Bob", |step| {
            if step == 1 {
                BOB.to_owned()
            } else {
                "Bob tidies the networking lounge".to_owned()
            }
        })
        .await
    });
    let _charlie = party.agent("Charlie", "charlie", &[]);
    let _alice = party.agent("Alice", "alice", &[]);
    let status = party.exit_of(gm, "gm").await;
    assert!(status.success(), "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    bob.await.unwrap();

    let seen: Vec<Seen> = llm.seen().into_iter().filter(|s| system(s).contains("simulating Alice")).collect();
    let imagine: Vec<&Seen> = seen.iter().filter(|s| s.schema == "imagine").collect();
    assert!(!imagine.is_empty());
    for s in &imagine {
        assert!(user(s).contains("First analyze how each of Alice's desires would change"), "{}", user(s));
        let required = &s.body["response_format"]["json_schema"]["schema"]["required"];
        assert_eq!(required[0], "analysis", "the analysis comes before the states: {required}");
    }
    let select = seen.iter().find(|s| s.schema == "select").expect("a selection");
    assert!(user(select).contains(&format!("How activity 1 would change the desires: {ANALYSIS}")), "{}", user(select));

    // Step 2's ratings settle step 1: they see Bob's action toward Alice, as she perceived it. (The closing
    // turn's settle step 2, when Bob only tidied.)
    let toward_her = format!("Bob turned to you (Alice): \"{BOB}\"");
    let of_step_1 = |s: &&Seen| !user(s).contains("Bob tidies the networking lounge");
    let ratings: Vec<&Seen> = seen.iter().filter(|s| s.schema == "value_update").filter(of_step_1).collect();
    assert!(ratings.len() >= 10, "every dimension rated after step 1: {}", ratings.len());
    for s in &ratings {
        assert!(user(s).contains(&toward_her), "a rating sees what Bob did toward Alice: {}", user(s));
    }
    let checks: Vec<&Seen> = seen.iter().filter(|s| s.schema == "check").filter(of_step_1).collect();
    assert!(checks.len() >= 10);
    assert!(checks.iter().all(|s| user(s).contains(&toward_her)), "the checks see it too");
    assert!(checks.iter().all(|s| user(s).contains("can lead to any change in that desire at all")));

    // The double's first rating jumps five steps and its check rejects a jump of more than three: every
    // re-rating names the rejected value.
    let rerated: Vec<&Seen> = ratings.iter().copied().filter(|s| user(s).contains(REFLECTION)).collect();
    assert!(!rerated.is_empty(), "some ratings were rejected and re-rated");
    for s in rerated {
        let u = user(s);
        let line = u.lines().find(|l| l.starts_with("Before this step, ")).unwrap();
        let (dimension, previous) =
            line["Before this step, Alice's ".len()..].trim_end_matches('.').rsplit_once(" was ").unwrap();
        let previous: i64 = previous.parse().unwrap();
        let rejected = format!(
            "{dimension} updated from {previous} to {} is not reasonable because: {REFLECTION}",
            (previous + 5).min(10)
        );
        assert!(u.contains(&rejected), "the re-rating names the rejected value ({rejected:?}): {u}");
    }
}
