//! The paper's baselines (ReAct, BabyAGI, LLMob) as participant kinds, each its own process under the same
//! turn protocol, against the scripted test double: the order of each one's prompts, BabyAGI's list after a
//! result, LLMob re-planning when an outcome contradicts its plan, the hidden desire tracker (its values
//! in the trace, nothing of it in the baseline's prompts), and the state surviving a SIGKILL. What each
//! kind's prompts show and leave out (the reference's framing) is tests/tests/fairness.rs's.

use bus_schema::{decode_sample, Action};
use serde_json::Value;
use std::path::Path;
use test_support::party::{HandMadeParty, OUTDOOR, STALL};
use test_support::procs::{d2a, free_endpoint, within};
use test_support::scripted_llm::{
    ScriptedLlm, Seen, BABYAGI_FIRST, BABYAGI_NEW_TASK, HABITS, LLMOB_FIRST, LLMOB_REPLANNED, LLMOB_UNPLANNED,
    MOTIVATION, REACT_FIRST, WHY,
};

fn run(llm: &ScriptedLlm, out: &Path, kind: &str, steps: u32) -> Vec<Value> {
    let output = d2a()
        .arg("run")
        .arg(OUTDOOR)
        .args(["--steps", &steps.to_string(), "--seed", "4", "--run-id", kind, "--out"])
        .arg(out)
        .args(["--agent", &format!("Alice={kind}")])
        .args(["--llm", "openai", "--base-url", llm.url(), "--listen", &free_endpoint()])
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let text = std::fs::read_to_string(out.join(kind).join("trace.jsonl")).unwrap();
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// Alice's log in the run directory says `why`, and the run's meta.json records no restart.
fn assert_went_on_without_restart(run_dir: &Path, why: &str) {
    let log = std::fs::read_to_string(run_dir.join("logs/Alice.log")).unwrap();
    assert!(log.contains(why), "{log}");
    let meta: Value = serde_json::from_slice(&std::fs::read(run_dir.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["restarts"].as_array().map(Vec::len), Some(0), "no restart: {meta}");
}

/// Alice's requests, in the order the double served them.
fn alice_calls(llm: &ScriptedLlm) -> Vec<Seen> {
    llm.seen()
        .into_iter()
        .filter(|s| s.body["messages"][0]["content"].as_str().unwrap_or("").contains("simulating Alice"))
        .collect()
}

fn user(s: &Seen) -> &str {
    s.body["messages"][1]["content"].as_str().unwrap_or("")
}

/// The baseline's own calls: everything but the hidden tracker's ratings, checks and reflections.
fn own_calls(calls: &[Seen]) -> Vec<&Seen> {
    calls
        .iter()
        .filter(|s| !["value_update", "check"].contains(&s.schema.as_str()) && !user(s).contains("judged unreasonable"))
        .collect()
}

fn alice(trace: &[Value], step: u64) -> &Value {
    trace.iter().find(|r| r["agent"] == "Alice" && r["step"] == step).expect("Alice's record")
}

/// The hidden tracker's numbers follow the paper: dissatisfaction is the sum of shortfalls from the
/// expected values, each dimension in its bad direction, and the updates come from its own ratings.
fn assert_tracked(trace: &[Value], kind: &str) {
    for step in [1, 2] {
        let r = alice(trace, step);
        assert_eq!(r["kind"], kind);
        let (desires, expected) = (r["desires"].as_object().unwrap(), r["expected"].as_object().unwrap());
        let lower_is_better = ["hunger", "thirst", "sleepiness"];
        let recomputed: f64 = desires
            .iter()
            .map(|(d, v)| {
                let (v, e) = (v.as_f64().unwrap(), expected[d].as_f64().unwrap());
                if lower_is_better.contains(&d.as_str()) {
                    (v - e).max(0.0)
                } else {
                    (e - v).max(0.0)
                }
            })
            .sum();
        assert!((r["dissatisfaction"].as_f64().unwrap() - recomputed).abs() < 1e-9, "{kind} step {step}");
        let updates = r["value_updates"].as_array().unwrap();
        assert_eq!(updates.len(), 10, "the tracker rated every dimension");
        for u in updates {
            let d = u["dimension"].as_str().unwrap();
            assert_eq!(desires[d], u["value"], "{kind} step {step}: {d} is the value its rating kept");
            assert_eq!(r["desires_before"][d], u["previous"], "{kind} step {step}: {d} was rated from where it stood");
        }
    }
    assert_eq!(alice(trace, 1)["initial_dissatisfaction"], 32.0, "delta^0 of the case study");
}

/// Nothing of the hidden tracker reaches the baseline's prompts: no value, no description.
fn assert_hidden(own: &[&Seen]) {
    assert!(!own.is_empty());
    for s in own {
        let text = s.body.to_string();
        for telltale in ["feels right now", "out of 10", "feels steady and calm", "Before this step", "desires_before"]
        {
            assert!(!text.contains(telltale), "a {} prompt shows {telltale:?}: {text}", s.schema);
        }
    }
}

#[test]
fn react_reasons_then_acts_once_per_step_and_its_tracker_stays_hidden() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let trace = run(&llm, out.path(), "react", 2);
    let calls = alice_calls(&llm);
    let own = own_calls(&calls);
    let schemas: Vec<&str> = own.iter().map(|s| s.schema.as_str()).collect();
    assert_eq!(schemas, ["react", "react"], "one thought-and-action per step, nothing else of its own");
    assert_eq!(alice(&trace, 1)["action"], REACT_FIRST);
    assert_hidden(&own);
    assert_tracked(&trace, "react");
}

#[test]
fn babyagi_makes_prioritises_and_extends_its_task_list_from_each_result() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let trace = run(&llm, out.path(), "babyagi", 2);
    let calls = alice_calls(&llm);
    let own = own_calls(&calls);
    let kinds: Vec<(&str, bool)> = own.iter().map(|s| (s.schema.as_str(), user(s).contains("last task:"))).collect();
    assert_eq!(
        kinds,
        [("", false), ("tasks", false), ("tasks", false), ("", false), ("tasks", true), ("tasks", false)],
        "step 1: habits, a first list, then its order; step 2: the analysis of the last action, new tasks \
         from the result, then the order again"
    );
    // The first list is as long as the model made it (the double's has four), put in order: the juice first.
    assert!(user(own[2]).matches(". ").count() >= 4, "{}", user(own[2]));
    assert_eq!(alice(&trace, 1)["action"], BABYAGI_FIRST[1]);
    // The result of step 1 made a new task, which the second prioritisation lists; the done task is gone.
    let reorder = user(own[5]);
    assert!(reorder.contains(BABYAGI_NEW_TASK), "the list changed after the result:\n{reorder}");
    assert!(!reorder.contains(BABYAGI_FIRST[1]), "the task done is no longer pending:\n{reorder}");
    assert!(user(own[4]).contains("Its result:\n- Alice does it: Get a fresh orange juice"), "{}", user(own[4]));
    assert!(user(own[4]).contains(WHY), "creation sees the analysis: {}", user(own[4]));
    assert_hidden(&own);
    assert_tracked(&trace, "babyagi");
}

/// A model that keeps copying the plan's placeholders (as the embedded 135M one did in the paper's
/// experiment) leaves LLMob without a plan for that step, not without a process: it acts without one,
/// plans again the next step, and the run goes on with no restart.
#[test]
fn llmob_without_a_usable_plan_acts_without_one_and_plans_again_next_step() {
    let llm = ScriptedLlm::start();
    let placeholder = r#"{"plan": ["[HH:MM - HH:MM] ...", "<the activity from 10:00>"]}"#;
    // The first plan and its re-ask (every schedule call the client makes for step 1).
    llm.inject_for("schedule", (0..2).map(|_| test_support::scripted_llm::Fault::Content(placeholder.to_owned())));
    let out = tempfile::tempdir().unwrap();
    let trace = run(&llm, out.path(), "llmob", 2);
    assert_eq!(alice(&trace, 1)["action"], LLMOB_UNPLANNED, "no plan: the act call saw none");
    assert_eq!(alice(&trace, 2)["action"], LLMOB_REPLANNED, "planned again at step 2, from the double's script");
    assert_went_on_without_restart(&out.path().join("llmob"), "no usable plan from the model");
}

/// ReAct with no usable action after the re-ask stays put for the step; the run goes on, no restart.
#[test]
fn react_without_a_usable_action_stays_put_and_the_run_goes_on() {
    let llm = ScriptedLlm::start();
    llm.inject_for("react", (0..2).map(|_| test_support::scripted_llm::Fault::BadContent));
    let out = tempfile::tempdir().unwrap();
    let trace = run(&llm, out.path(), "react", 2);
    assert_eq!(alice(&trace, 1)["action"], "Alice stays put");
    assert_ne!(alice(&trace, 2)["action"], "Alice stays put", "step 2 reasons and acts as usual");
    assert_went_on_without_restart(&out.path().join("react"), "no usable action from the model");
}

/// BabyAGI with no usable first task list after the re-ask has no task for the step and stays put, not
/// exits; the next step asks for a list again and does its top task, with no restart.
#[test]
fn babyagi_without_a_usable_task_list_stays_put_and_the_run_goes_on() {
    let llm = ScriptedLlm::start();
    // Step 1's first list and its re-ask (its first call; every BabyAGI call asks for a task list).
    llm.inject_for("tasks", (0..2).map(|_| test_support::scripted_llm::Fault::BadContent));
    let out = tempfile::tempdir().unwrap();
    let trace = run(&llm, out.path(), "babyagi", 2);
    assert_eq!(alice(&trace, 1)["action"], "Alice stays put", "no list, no task to do");
    assert_eq!(alice(&trace, 2)["action"], BABYAGI_FIRST[1], "step 2 made and ordered a list as usual");
    assert_went_on_without_restart(&out.path().join("babyagi"), "no usable task list from the model");
}

#[test]
fn llmob_replans_when_an_outcome_contradicts_its_plan() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let trace = run(&llm, out.path(), "llmob", 2);
    let calls = alice_calls(&llm);
    let own = own_calls(&calls);
    let purposes: Vec<String> = own
        .iter()
        .map(|s| match s.schema.as_str() {
            "" if user(s).contains("would likely do the following") => "habits".to_owned(),
            "" if user(s).contains("motivation for the rest of the day") => "motivation".to_owned(),
            other => other.to_owned(),
        })
        .collect();
    assert_eq!(purposes, ["habits", "motivation", "schedule", "act", "motivation", "replan", "schedule", "act"]);
    // Its plan wanted a swim; the party has no pool, so the outcome failed and it re-planned.
    assert_eq!(alice(&trace, 1)["action"], LLMOB_FIRST);
    assert_eq!(alice(&trace, 1)["failed"], true);
    assert_eq!(alice(&trace, 2)["action"], LLMOB_REPLANNED);
    let schedule = own.iter().find(|s| s.schema == "schedule").unwrap();
    assert!(user(schedule).contains(HABITS) && user(schedule).contains(MOTIVATION), "{}", user(schedule));
    assert_hidden(&own);
    assert_tracked(&trace, "llmob");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_babyagi_killed_after_its_first_task_resumes_with_its_task_list() {
    let llm = ScriptedLlm::start();
    let party = HandMadeParty::start("baby-restart", OUTDOOR, llm.url(), 6);
    let session = party.session().await;
    let keys = party.keys();
    let alice_acts = session.declare_subscriber(keys.act(&"Alice".parse().unwrap())).await.unwrap();
    let as_baby = ["--agent", "Alice=babyagi"];
    let gm = party.gm("gm", 2, &["--resend-ms", "200", "--agent", "Alice=babyagi"]);
    let _bob = party.agent("Bob", "bob", &[]);
    let _charlie = party.agent("Charlie", "charlie", &[]);
    let mut alice = party.agent("Alice", "alice-1", &as_baby);
    within(STALL, "Alice's step-1 action", async {
        loop {
            if decode_sample::<Action>(&alice_acts.recv_async().await.unwrap()).unwrap().id.step == 1 {
                break;
            }
        }
    })
    .await;
    alice.0.kill().unwrap();
    alice.0.wait().unwrap();
    let _alice2 = party.agent("Alice", "alice-2", &as_baby);
    let status = party.exit_of(gm, "gm").await;
    assert!(status.success(), "{}", std::fs::read_to_string(party.log("gm")).unwrap());

    let calls = alice_calls(&llm);
    let own = own_calls(&calls);
    let firsts = own.iter().filter(|s| s.schema == "tasks" && user(s).contains("suggest the things")).count();
    assert_eq!(firsts, 1, "the restarted BabyAGI did not start a new list");
    let habits = own.iter().filter(|s| s.schema.is_empty() && user(s).contains("habits here")).count();
    assert_eq!(habits, 1, "the restarted BabyAGI kept its habits");
    assert!(own.iter().filter(|s| s.schema == "tasks").all(|s| s.body.to_string().contains(HABITS)));
    let create = own.iter().find(|s| user(s).contains("last task:")).expect("step 2 made new tasks");
    assert!(user(create).contains(&format!("last task: {}", BABYAGI_FIRST[1])), "{}", user(create));
    for t in [BABYAGI_FIRST[0], BABYAGI_FIRST[2], BABYAGI_FIRST[3]] {
        assert!(user(create).contains(t), "the pending tasks survived the restart: {}", user(create));
    }
    assert_eq!(party.trace().iter().filter(|r| r["agent"] == "Alice").count(), 2);
}
