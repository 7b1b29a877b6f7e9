//! The D2A procedure inside a real run (four processes, scripted test double): every call sees Alice's
//! traits, selection follows the imagined desire states, every rating is checked (an unchanged one too), a
//! rating judged unreasonable is reflected on and retried, the trace shows the reasoning, and a whole day's
//! memory stays within its budget with the morning kept in the summary.

use serde_json::Value;
use std::path::Path;
use test_support::party::STALL;
use test_support::procs::{d2a, free_endpoint, output_within};
use test_support::scripted_llm::{ScriptedLlm, CHARLIE_ACTIVITY, REFLECTION, SUMMARY};
use test_support::trace::essentials;

fn run(llm: &ScriptedLlm, out: &Path, steps: u32) -> Vec<Value> {
    run_with(llm, out, steps, &[])
}

fn run_with(llm: &ScriptedLlm, out: &Path, steps: u32, extra: &[&str]) -> Vec<Value> {
    let output = output_within(
        d2a()
            .arg("run")
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml"))
            .args(["--steps", &steps.to_string(), "--seed", "3", "--run-id", "d2a-proc", "--out"])
            .arg(out)
            .args(["--llm", "openai", "--base-url", llm.url(), "--listen", &free_endpoint()])
            .args(extra),
        STALL,
    );
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let trace = out.join("d2a-proc/trace.jsonl");
    std::fs::read_to_string(trace).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// Runs two steps with the first `faults` answers asking for `schema` unusable (the scripted double's);
/// returns the double, the output directory and Alice's two trace records.
fn run_with_bad_answers(schema: &str, faults: usize) -> (ScriptedLlm, tempfile::TempDir, Vec<Value>) {
    let llm = ScriptedLlm::start();
    llm.inject_for(schema, (0..faults).map(|_| test_support::scripted_llm::Fault::BadContent));
    let out = tempfile::tempdir().unwrap();
    let alice: Vec<Value> = run(&llm, out.path(), 2).into_iter().filter(|r| r["agent"] == "Alice").collect();
    assert_eq!(alice.len(), 2);
    (llm, out, alice)
}

/// The run `d2a-proc` in `out` went on with no process restarted, and Alice's log says `why`; returns the log.
fn assert_went_on_without_restart(out: &Path, why: &str) -> String {
    let log = std::fs::read_to_string(out.join("d2a-proc/logs/Alice.log")).unwrap();
    assert!(log.contains(why), "{log}");
    let meta: Value = serde_json::from_slice(&std::fs::read(out.join("d2a-proc/meta.json")).unwrap()).unwrap();
    assert_eq!(meta["restarts"].as_array().map(Vec::len), Some(0), "no restart: {meta}");
    log
}

#[test]
fn selection_picks_the_candidate_whose_imagined_states_are_best_and_unreasonable_updates_are_retried() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let trace = run(&llm, out.path(), 2);
    let alice: Vec<&Value> = trace.iter().filter(|r| r["agent"] == "Alice").collect();
    assert_eq!(alice.len(), 2);
    // The double proposes Charlie first and the juice second, and imagines the best states for Charlie at
    // 09:00 and for the juice later: selection must follow the imagined states, not the order.
    assert_eq!(alice[0]["action"], CHARLIE_ACTIVITY);
    assert_eq!(alice[1]["action"], "Get a fresh orange juice at the juice bars");

    let seen = llm.seen();
    let imagine = seen.iter().filter(|s| s.schema == "imagine").count();
    assert_eq!(imagine, 2 * 3, "three candidates imagined per step");
    let reflected: Vec<_> =
        seen.iter().filter(|s| s.schema == "value_update" && s.body.to_string().contains(REFLECTION)).collect();
    assert!(!reflected.is_empty(), "a retried rating carries the reflection");
    let reflections =
        seen.iter().filter(|s| s.schema.is_empty() && s.body.to_string().contains("judged unreasonable")).count();
    assert_eq!(reflections, reflected.len(), "one reflection per retried rating");

    // Step 1 settled in step 2: the double's first rating jumps five steps, and its check refuses jumps of
    // more than three; such a value moved by the retried one-step rating, never by the rejected jump.
    let (before, after) = (&alice[0]["desires_before"], &alice[0]["desires"]);
    for (dim, v) in after.as_object().unwrap() {
        let (b, a) = (before[dim].as_i64().unwrap(), v.as_i64().unwrap());
        let jump = (b + 5).min(10);
        let expected = if jump - b > 3 { (b + 1).min(10) } else { jump };
        assert_eq!(a, expected, "{dim}: {b} -> {a}");
    }

    // Every rating is checked, an unchanged one too (a value already at 10 stays there).
    let count = |schema: &str| seen.iter().filter(|s| s.schema == schema).count();
    assert_eq!(count("check"), count("value_update"), "one check per rating");
    let unchanged = alice
        .iter()
        .flat_map(|r| r["value_updates"].as_array().cloned().unwrap_or_default())
        .find(|u| u["attempts"][0]["value"] == u["previous"])
        .expect("a value at 10 is rated unchanged");
    assert_eq!(unchanged["attempts"][0]["reasonable"], true, "and still checked: {unchanged}");

    // Every call of Alice's sees her traits, one line per dimension.
    // Every call but the NPCs' and the GM's is Alice's, and each must carry her system message.
    let alice_calls: Vec<_> = seen
        .iter()
        .filter(|s| {
            s.schema != "resolve" && !s.body["messages"][0]["content"].as_str().unwrap_or("").starts_with("You play")
        })
        .collect();
    for schema in ["proposal", "imagine", "select", "value_update", "check"] {
        assert!(alice_calls.iter().any(|s| s.schema == schema), "Alice made {schema} calls");
    }
    for call in &alice_calls {
        let system = call.body["messages"][0]["content"].as_str().unwrap();
        for line in ["Alice is extremely sociable", "Alice is slightly gluttonous", "Alice is extremely competitive"] {
            assert!(system.contains(line), "{} call without {line:?}:\n{system}", call.schema);
        }
    }

    // The trace holds the reasoning: the candidates, what was imagined after each, the choice, and each
    // value update's ratings with their reasons, checks and reflections.
    let candidates = alice[0]["candidates"].as_array().expect("step 1's candidates");
    assert_eq!(candidates.len(), 3);
    let chosen: Vec<&Value> = candidates.iter().filter(|c| c["chosen"] == true).collect();
    assert_eq!(chosen.len(), 1);
    assert_eq!(chosen[0]["activity"], alice[0]["action"]);
    assert_eq!(chosen[0]["imagined"]["hunger"], test_support::scripted_llm::FAVOURED);
    let updates = alice[0]["value_updates"].as_array().expect("step 1's value updates (made at step 2)");
    assert_eq!(updates.len(), 10, "one per dimension");
    let retried = updates.iter().find(|u| u["attempts"].as_array().unwrap().len() == 2).expect("a retried update");
    let first = &retried["attempts"][0];
    assert_eq!(
        (first["reasonable"].as_bool(), first["reason"].as_str()),
        (Some(false), Some("the event touched this desire"))
    );
    assert!(first["reflection"].as_str().unwrap().starts_with(REFLECTION));
    assert_eq!(retried["attempts"][1]["reasonable"], true);
    assert_eq!(retried["value"], retried["attempts"][1]["value"]);
    assert_eq!(alice[0]["initial_desires"]["social connectivity"], 1, "step 1 records the initial state");
    assert_eq!(alice[0]["initial_dissatisfaction"], 32.0, "delta^0 of the case study's initial values");
}

#[test]
fn a_whole_day_keeps_memory_within_its_budget_with_the_morning_in_the_summary() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let budget = 900;
    let trace = run_with(&llm, out.path(), 24, &["--width", "1", "--description", "numbers", "--memory-chars", "900"]);
    assert_eq!(trace.iter().filter(|r| r["agent"] == "Alice").count(), 24);
    let proposals: Vec<String> = llm
        .seen()
        .into_iter()
        .filter(|s| s.schema == "proposal" && s.body.to_string().contains("You are simulating Alice"))
        .map(|s| s.body["messages"][1]["content"].as_str().unwrap().to_owned())
        .collect();
    assert_eq!(proposals.len(), 24);
    for (i, p) in proposals.iter().enumerate() {
        let summary = p.split_once("remembers of earlier today: ").map_or("", |(_, rest)| rest.lines().next().unwrap());
        let lines: usize = p
            .split_once("did and noticed recently:\n")
            .map(|(_, rest)| rest.split("How Alice feels").next().unwrap())
            .unwrap_or("")
            .lines()
            .map(|l| l.trim_start_matches("- ").chars().count())
            .sum();
        assert!(summary.chars().count() + lines <= budget, "step {}: {} + {lines} characters", i + 1, summary.len());
    }
    let last = proposals.last().unwrap();
    let summary = last.split_once("remembers of earlier today: ").expect("a summary by step 24").1;
    assert!(summary.starts_with(SUMMARY), "the model wrote it: {summary}");
    assert!(summary.contains("[09:00 AM]"), "the first step is still in the summary: {summary}");
    assert!(llm.seen().iter().any(|s| s.body.to_string().contains("memory of the day")), "summaries were asked for");
}

/// A model that gives no usable proposal even after the re-ask leaves D2A staying put for that step, not
/// exiting (a restart would ask the same question into the same answer): the run goes on and step 2 is
/// planned as usual.
#[test]
fn without_a_usable_proposal_d2a_stays_put_and_the_run_goes_on() {
    let (_llm, out, alice) = run_with_bad_answers("proposal", 2);
    assert_eq!(alice[0]["action"], "Alice stays put");
    assert_eq!(alice[1]["action"], "Get a fresh orange juice at the juice bars", "step 2 proposed and selected");
    assert_went_on_without_restart(out.path(), "no usable proposal from the model");
}

/// Imaginations the model leaves unusable even after the re-ask (here every one of step 1's three, both
/// times) leave their candidates weighed without them, not the process exiting: the selection prompt says
/// they were not imagined, the trace shows nothing imagined, and step 2 imagines as usual. And the run
/// replays (`--replay`) to the same trace without asking the model anything.
#[test]
fn without_usable_imaginations_d2a_weighs_the_candidates_without_them_and_the_run_goes_on() {
    let (llm, out, alice) = run_with_bad_answers("imagine", 6);
    let candidates = alice[0]["candidates"].as_array().expect("step 1's candidates");
    assert_eq!(candidates.len(), 3);
    for c in candidates {
        assert_eq!(c["imagined"], serde_json::json!({}), "nothing imagined: {c}");
    }
    assert!(candidates.iter().any(|c| c["activity"] == alice[0]["action"]), "step 1 acts on a candidate");
    let selections: Vec<String> =
        llm.seen().iter().filter(|s| s.schema == "select").map(|s| s.body.to_string()).collect();
    assert_eq!(selections.len(), 2, "one selection per step");
    assert_eq!(selections[0].matches("(not imagined)").count(), 3, "{}", selections[0]);
    assert!(!selections[1].contains("(not imagined)"), "step 2 imagined: {}", selections[1]);
    assert_eq!(alice[1]["action"], "Get a fresh orange juice at the juice bars", "step 2 selected as usual");
    let log = assert_went_on_without_restart(out.path(), "no usable imagination of a candidate");
    assert_eq!(log.matches("no usable imagination of a candidate").count(), 3, "one per candidate: {log}");

    // The run replays from its completion cache alone, fallbacks included: the unusable answers are cached
    // too, so the replay takes the same fallbacks to the same trace (it used to miss them and fail).
    let served = llm.served();
    let output = output_within(
        d2a()
            .arg("run")
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml"))
            .args(["--steps", "2", "--seed", "3", "--run-id", "d2a-replay", "--replay", "--out"])
            .arg(out.path())
            .args(["--llm", "openai", "--base-url", llm.url(), "--listen", &free_endpoint()]),
        STALL,
    );
    assert!(output.status.success(), "the replay completed: {}", String::from_utf8_lossy(&output.stderr));
    assert_eq!(llm.served(), served, "the replay asked the model nothing");
    let replay_log = std::fs::read_to_string(out.path().join("d2a-replay/logs/Alice.log")).unwrap();
    assert_eq!(replay_log.matches("no usable imagination of a candidate").count(), 3, "{replay_log}");
    assert_eq!(
        essentials(&out.path().join("d2a-replay/trace.jsonl")),
        essentials(&out.path().join("d2a-proc/trace.jsonl")),
        "the replay's trace is the run's"
    );
}

/// A selection the model leaves unusable even after the re-ask makes D2A act on a candidate drawn from the
/// seed, recorded as no choice, not exit: the run goes on and step 2 selects as usual.
#[test]
fn without_a_usable_choice_d2a_acts_on_a_drawn_candidate_and_the_run_goes_on() {
    let (_llm, out, alice) = run_with_bad_answers("select", 2);
    let candidates = alice[0]["candidates"].as_array().expect("step 1's candidates");
    assert_eq!(candidates.len(), 3);
    assert!(candidates.iter().all(|c| c["chosen"] == false), "no choice recorded: {candidates:?}");
    assert!(candidates.iter().any(|c| c["activity"] == alice[0]["action"]), "step 1 acts on a candidate");
    assert_eq!(alice[1]["action"], "Get a fresh orange juice at the juice bars", "step 2 selected as usual");
    assert_went_on_without_restart(out.path(), "no usable choice from the model");
}

/// Each new rating's description is asked for together with the rating's check (of the value as the
/// step's decay leaves it), so describing adds no call to the step's chain: after step 1 no description
/// waits for the checks to end, and none is asked for after them.
///
/// Checked by cause, not by clock: the double holds every check unanswered for a long while (a pause point,
/// as a hold is), and each of step 2's descriptions must have been asked while a check of its dimension was
/// still unanswered. A description that waited for its check could only arrive once that check was answered.
#[test]
fn descriptions_of_new_ratings_go_out_with_their_checks() {
    let llm = ScriptedLlm::start();
    // Every check of the run (all in step 2, first ratings and retried ones) hangs this long before its answer.
    let pause = std::time::Duration::from_secs(3);
    llm.inject_for("check", (0..40).map(|_| test_support::scripted_llm::Fault::Hang(pause)));
    let out = tempfile::tempdir().unwrap();
    run(&llm, out.path(), 2);
    let seen = llm.seen();
    // The dimension a check is about ("A rating set Alice's DIM from ..."), and a description's ("Alice's
    // DIM is V on that scale right now"), read from the prompt.
    let checked = |s: &test_support::scripted_llm::Seen| -> Option<String> {
        let body = s.body.to_string();
        let rest = &body[body.find("A rating set Alice's ")? + "A rating set Alice's ".len()..];
        Some(rest[..rest.find(" from ")?].to_owned())
    };
    let described = |s: &test_support::scripted_llm::Seen| -> Option<String> {
        let body = s.body.to_string();
        let head = &body[..body.find(" on that scale right now")?];
        let words = &head[head.rfind("Alice's ")? + "Alice's ".len()..];
        Some(words[..words.rfind(" is ")?].to_owned())
    };
    let first_rating =
        seen.iter().filter(|s| s.schema == "value_update").map(|s| s.arrived).min().expect("step 2 rated");
    let checks: Vec<(String, std::time::Duration)> = seen
        .iter()
        .filter(|s| s.schema == "check")
        .map(|s| {
            let dim = checked(s).expect("a check names its dimension");
            (dim, s.answered.expect("every check was answered"))
        })
        .collect();
    assert!(!checks.is_empty(), "step 2 checked its ratings");
    let later: Vec<(String, std::time::Duration)> = seen
        .iter()
        .filter(|s| s.schema.is_empty() && s.body.to_string().contains("say how Alice feels"))
        .filter(|s| s.arrived > first_rating)
        .map(|s| (described(s).expect("a description names its dimension"), s.arrived))
        .collect();
    assert!(!later.is_empty(), "step 2 described its new values");
    for (dim, asked) in &later {
        let pending = checks.iter().any(|(d, answered)| d == dim && asked < answered);
        assert!(pending, "the description of {dim} was asked only after every check of it was answered: {checks:?}");
    }
}
