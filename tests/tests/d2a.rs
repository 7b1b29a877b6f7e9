//! The D2A procedure inside a real run (four processes, scripted test double): selection follows the
//! imagined desire states, and a value update judged unreasonable is reflected on and retried.

use serde_json::Value;
use std::path::Path;
use test_support::procs::{d2a, free_endpoint};
use test_support::scripted_llm::{ScriptedLlm, REFLECTION};

fn run(llm: &ScriptedLlm, out: &Path, steps: u32) -> Vec<Value> {
    let output = d2a()
        .arg("run")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml"))
        .args(["--steps", &steps.to_string(), "--seed", "3", "--run-id", "d2a-proc", "--out"])
        .arg(out)
        .args(["--llm", "openai", "--base-url", llm.url(), "--listen", &free_endpoint()])
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let trace = out.join("d2a-proc/trace.jsonl");
    std::fs::read_to_string(trace).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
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
    assert_eq!(alice[0]["action"], "Walk over to Charlie at the photo booths and ask him to take a picture together");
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

    // Step 1 settled in step 2: each value moved by the retried one-step rating, never by the rejected jump.
    let (before, after) = (&alice[0]["desires_before"], &alice[0]["desires"]);
    for (dim, v) in after.as_object().unwrap() {
        let (b, a) = (before[dim].as_i64().unwrap(), v.as_i64().unwrap());
        assert!(a == (b + 1).min(10), "{dim}: {b} -> {a} (the rejected rating would have been {})", (b + 5).min(10));
    }
}
