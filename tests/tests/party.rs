//! The outdoor party end to end: `d2a run` as four real processes on a loopback zenoh router, against the
//! scripted OpenAI-compatible test double, watched by a concurrent `d2a tap`.

use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use test_support::party::STALL;
use test_support::procs::{d2a, free_endpoint, output_within, spawn_piped, start_router, stderr_lines, wait_for_line};
use test_support::scripted_llm::ScriptedLlm;

fn scenario_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml")
}

fn read_jsonl(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).expect("every line is JSON"))
        .collect()
}

fn run_party(llm: &ScriptedLlm, out: &Path, run_id: &str, steps: u32, bus: &[&str]) -> PathBuf {
    run_party_with(&["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"], out, run_id, steps, bus)
}

fn run_party_with(model: &[&str], out: &Path, run_id: &str, steps: u32, bus: &[&str]) -> PathBuf {
    let mut cmd = d2a();
    cmd.arg("run").arg(scenario_path());
    cmd.args(["--steps", &steps.to_string(), "--seed", "7", "--run-id", run_id, "--out"]).arg(out);
    cmd.args(model);
    cmd.args(bus);
    let output = output_within(&mut cmd, STALL);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "d2a run failed: {stderr}");
    let trace =
        PathBuf::from(String::from_utf8_lossy(&output.stdout).trim().lines().last().expect("trace path printed"));
    assert!(trace.ends_with(format!("{run_id}/trace.jsonl")), "unexpected trace path {}", trace.display());
    trace
}

/// (agent, step) -> record
fn by_agent_step(trace: &[Value]) -> BTreeMap<(String, u64), Value> {
    trace.iter().map(|r| ((r["agent"].as_str().unwrap().to_owned(), r["step"].as_u64().unwrap()), r.clone())).collect()
}

#[test]
fn three_steps_as_four_processes_watched_by_a_tap() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let run_id = "party-e2e";

    let router = start_router(&endpoint);

    let mut tap = spawn_piped({
        let mut c = d2a();
        c.args(["tap", "--connect", &endpoint, "--run", run_id, "--until-finished"]);
        c
    });
    let tap_err = stderr_lines(tap.0.stderr.take().unwrap());
    wait_for_line(&tap_err, "tap: subscribed");

    // The tap's lines as they come, so the test can see a phase while it lasts.
    let (line_tx, lines) = std::sync::mpsc::channel::<String>();
    let tap_stdout = tap.0.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        for line in std::io::BufRead::lines(std::io::BufReader::new(tap_stdout)).map_while(Result::ok) {
            let _ = line_tx.send(line);
        }
    });
    // "selecting" lasts one call, which the instant double answers at once: the phase can be replaced before
    // Alice's state loop reads it. Hold the run from her first selection until the tap has seen the phase.
    llm.hold_from("select");
    let alice_state = format!("d2a/{run_id}/state/Alice");
    let (trace_path, mut tapped) = std::thread::scope(|scope| {
        let party = scope.spawn(|| run_party(&llm, out.path(), run_id, 3, &["--connect", &endpoint]));
        let mut tapped: Vec<Value> = Vec::new();
        let deadline = std::time::Instant::now() + STALL;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let line = lines.recv_timeout(left).expect("stalled: no \"thinking: selecting\" from Alice on the tap");
            let sample: Value = serde_json::from_str(&line).expect("tap prints JSON lines");
            let selecting = sample["key"] == alice_state && sample["message"]["phase"] == "thinking: selecting";
            tapped.push(sample);
            if selecting {
                break;
            }
        }
        llm.release();
        (party.join().expect("the party ran"), tapped)
    });

    // The tap exits by itself once the GM announces the end.
    let tap_status = std::mem::replace(&mut tap.0, std::process::Command::new("true").spawn().unwrap()).wait().unwrap();
    assert!(tap_status.success());
    reader.join().unwrap();
    tapped.extend(lines.try_iter().map(|l| serde_json::from_str::<Value>(&l).expect("tap prints JSON lines")));
    let event_steps: BTreeSet<u64> = tapped
        .iter()
        .filter(|s| s["key"] == format!("d2a/{run_id}/event") && s["message"]["finished"] == false)
        .map(|s| s["message"]["step"].as_u64().unwrap())
        .collect();
    assert_eq!(event_steps, BTreeSet::from([1, 2, 3]), "the tap saw every step's events");
    assert!(tapped.iter().any(|s| s["key"] == format!("d2a/{run_id}/act/Alice")), "the tap saw Alice's actions");
    // Alice says what she is doing within her turn, as progress displays show it.
    let phases: BTreeSet<String> = tapped
        .iter()
        .filter(|s| s["key"] == format!("d2a/{run_id}/state/Alice"))
        .filter_map(|s| {
            s["message"]["phase"].as_str().map(|p| p.split(|c: char| c.is_ascii_digit()).next().unwrap().to_owned())
        })
        .collect();
    for phase in ["thinking: value update ", "thinking: proposing", "thinking: imagining ", "thinking: selecting"] {
        assert!(phases.contains(phase), "Alice reported {phase:?}: {phases:?}");
    }

    // Four real processes with distinct PIDs (and none of them the launcher).
    let meta: Value = serde_json::from_slice(&std::fs::read(trace_path.with_file_name("meta.json")).unwrap()).unwrap();
    let pids: BTreeSet<u64> =
        ["gm", "Alice", "Bob", "Charlie"].iter().map(|k| meta["processes"][k].as_u64().unwrap()).collect();
    assert_eq!(pids.len(), 4, "distinct PIDs: {}", meta["processes"]);
    assert!(!pids.contains(&meta["processes"]["d2a"].as_u64().unwrap()));
    assert_eq!(meta["status"], "finished");

    let trace = read_jsonl(&trace_path);
    assert_eq!(trace.len(), 9, "3 steps x 3 agents");
    let records = by_agent_step(&trace);
    for step in 1..=3u64 {
        for agent in ["Alice", "Bob", "Charlie"] {
            let r = records.get(&(agent.to_owned(), step)).unwrap_or_else(|| panic!("{agent} step {step} missing"));
            assert!(!r["action"].as_str().unwrap().is_empty(), "{agent} step {step} has an action");
            assert!(!r["outcome"].as_str().unwrap().is_empty(), "{agent} step {step} has an outcome");
            assert_eq!(r["run"], run_id);
        }
        let alice = &records[&("Alice".to_owned(), step)];
        let desires = alice["desires"].as_object().expect("Alice's desires");
        let expected = alice["expected"].as_object().expect("Alice's expected values");
        assert_eq!(desires.len(), 10, "the ten outdoor dimensions");
        let lower_is_better = ["hunger", "thirst", "sleepiness"];
        let recomputed: f64 = desires
            .iter()
            .map(|(dim, v)| {
                let (v, e) = (v.as_f64().unwrap(), expected[dim].as_f64().unwrap());
                if lower_is_better.contains(&dim.as_str()) {
                    (v - e).max(0.0)
                } else {
                    (e - v).max(0.0)
                }
            })
            .sum();
        let reported = alice["dissatisfaction"].as_f64().expect("Alice's dissatisfaction");
        assert!((reported - recomputed).abs() < 1e-9, "dissatisfaction {reported} vs recomputed {recomputed}");
        assert!(alice["llm"]["calls"].as_u64().unwrap() > 0, "Alice's model use is accounted");
        assert!(records[&("Bob".to_owned(), step)].get("desires").is_none(), "NPCs have no desires");
    }
    // Alice addressed Charlie in step 1; Charlie perceives it as directed at him in step 2.
    let charlie2 = &records[&("Charlie".to_owned(), 2)];
    assert!(
        charlie2["perceived"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p.as_str().unwrap().contains("Alice turned to you (Charlie)")),
        "Charlie's perceptions: {}",
        charlie2["perceived"]
    );
    drop(router);
}

#[test]
fn an_action_needing_an_absent_facility_fails_and_says_so() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    // This time `d2a run` opens the router itself.
    let trace = read_jsonl(&run_party(&llm, out.path(), "party-failed", 1, &["--listen", &endpoint]));
    let records = by_agent_step(&trace);
    let bob = &records[&("Bob".to_owned(), 1)];
    assert!(bob["action"].as_str().unwrap().contains("swimming pool"), "the scripted Bob wants a swim: {bob}");
    assert_eq!(bob["failed"], true, "{bob}");
    assert!(bob["outcome"].as_str().unwrap().contains("swimming pool is not available"), "{}", bob["outcome"]);
    let alice = &records[&("Alice".to_owned(), 1)];
    assert_eq!(alice["failed"], false, "an action using the party's facilities succeeds: {alice}");
    // The resolver was shown the scenario's facility list.
    let resolve = llm.seen().into_iter().find(|s| s.schema == "resolve").expect("a resolve call");
    assert!(resolve.body.to_string().contains("Photo booths with fun props"), "facilities reach the resolver");
}

#[test]
fn a_party_through_the_ollama_api() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let url = llm.ollama_url();
    let trace = read_jsonl(&run_party_with(
        &["--llm", "ollama", "--base-url", &url],
        out.path(),
        "party-ollama",
        1,
        &["--listen", &free_endpoint()],
    ));
    assert_eq!(trace.len(), 3);
    assert!(trace.iter().all(|r| !r["action"].as_str().unwrap().is_empty()));
    assert!(llm.seen().iter().all(|s| s.body.get("ollama_options").is_some()), "every call went through /api/chat");
}

#[test]
fn a_typo_in_the_backend_is_refused_up_front() {
    let out = d2a().arg("run").arg(scenario_path()).args(["--llm", "olama"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("olama"));
}
