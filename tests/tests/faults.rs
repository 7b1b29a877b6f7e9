//! Fault injection: during a 6-step party, Alice, Bob, Charlie and the GM are each SIGKILLed in the middle
//! of a step (the GM twice: once while the agents wait for their turns, once while it resolves) and
//! restarted by `d2a run`'s supervisor. The trace must equal that of an uninterrupted run with the same seed:
//! same actions, outcomes and desire values per step, no step missing or duplicated.
//!
//! The scripted model double answers after a fixed latency, only so that steps last long enough for a kill
//! to land inside them; every wait in this test is for an event on the bus.

use bus_schema::{decode_sample, Action, RunId, RunKeys, StepEvents, Turn};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use test_support::party::STALL;
use test_support::procs::{d2a, exit_within, free_endpoint, output_within, within_while, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;
use test_support::trace::essentials;
use zenoh::sample::SampleKind;

const STEPS: u32 = 6;
const SEED: &str = "21";

fn scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml")
}

fn party(llm: &ScriptedLlm, out: &Path, run: &str, endpoint: &str) -> std::process::Command {
    let mut cmd = d2a();
    cmd.arg("run").arg(scenario());
    cmd.args(["--steps", &STEPS.to_string(), "--seed", SEED, "--run-id", run, "--listen", endpoint]);
    cmd.args(["--restart", "on-failure", "--restart-backoff-ms", "100", "--grace-ms", "120000", "--out"]).arg(out);
    cmd.args(["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"]);
    cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    cmd
}

/// `cmd` with the launcher's console in `out/launcher.log`: read when a stalled run fails the test, and never
/// a pipe nobody drains.
fn logged(mut cmd: std::process::Command, out: &Path) -> std::process::Command {
    cmd.stdout(std::process::Stdio::null()).stderr(std::fs::File::create(out.join("launcher.log")).unwrap());
    cmd
}

/// An uninterrupted run `run` in its own output directory (and so its own completion cache): the trace to match.
fn reference(llm: &ScriptedLlm, run: &str) -> BTreeMap<(String, u64), Value> {
    let out = tempfile::tempdir().unwrap();
    let output = output_within(&mut party(llm, out.path(), run, &free_endpoint()), STALL);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    essentials(&out.path().join(run).join("trace.jsonl"))
}

fn pid_of(out: &Path, run: &str, label: &str) -> i32 {
    let meta: Value = serde_json::from_slice(&std::fs::read(out.join(run).join("meta.json")).unwrap()).unwrap();
    meta["processes"][label].as_i64().unwrap_or_else(|| panic!("no pid for {label}: {meta}")) as i32
}

fn sigkill(pid: i32) {
    // SAFETY: kill(2) on a pid this test's child spawned, with a valid signal number.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0, "kill {pid}");
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Trigger {
    /// When this agent starts thinking about this step.
    Thinking(&'static str, u32),
    /// When the turns of this step are out (the agents think, then wait for the GM).
    TurnsOut(u32),
    /// When every action of this step is in (the GM resolves).
    AllActed(u32),
}

#[tokio::test(flavor = "multi_thread")]
async fn every_participant_and_the_gm_killed_mid_step_leave_the_trace_unchanged() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(60));

    let expected = reference(&llm, "reference");
    assert_eq!(expected.len(), 3 * STEPS as usize);

    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let run = "faulty";
    let mut launcher = KillOnDrop(logged(party(&llm, out.path(), run, &endpoint), out.path()).spawn().unwrap());
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let keys = RunKeys::new(RunId::new(run).unwrap());
    let bus = session.declare_subscriber(keys.all()).await.unwrap();
    let gm_alive = session.liveliness().declare_subscriber(keys.alive_role(bus_schema::Role::Gm)).await.unwrap();

    let plan = [
        ("Alice", Trigger::Thinking("Alice", 2)),
        ("Bob", Trigger::Thinking("Bob", 3)),
        ("gm", Trigger::TurnsOut(4)),
        ("Charlie", Trigger::Thinking("Charlie", 5)),
        ("gm", Trigger::AllActed(5)),
    ];
    let mut next = 0;
    let mut acted: BTreeMap<u32, Vec<String>> = BTreeMap::new();
    let mut instances: BTreeMap<String, String> = BTreeMap::new();
    // A kill in progress: who, its old instance, when.
    let mut down: Option<(&str, Option<String>, Instant)> = None;
    let mut gm_back = false;
    let mut recovered: Vec<(String, Duration)> = Vec::new();
    let mut finished = false;
    let launcher_log = out.path().join("launcher.log");
    within_while(STALL, "the end of the run with every planned kill", &mut launcher, &launcher_log, async {
    while !finished {
        tokio::select! {
            token = gm_alive.recv_async() => {
                if token.unwrap().kind() == SampleKind::Put { gm_back = true; }
                continue;
            }
            sample = bus.recv_async() => {
                let sample = sample.unwrap();
                let key = sample.key_expr().as_str().to_owned();
                let mut fired = None;
                if key.contains("/state/") {
                    if let Ok(s) = decode_sample::<bus_schema::AgentState>(&sample) {
                        if s.phase == bus_schema::AgentState::THINKING {
                            fired = Some(Trigger::Thinking(match s.agent.as_str() { "Alice" => "Alice", "Bob" => "Bob", _ => "Charlie" }, s.step));
                        }
                    }
                } else if key.contains("/turn/") {
                    if let Ok(t) = decode_sample::<Turn>(&sample) {
                        if let Some(("gm", _, at)) = down { if gm_back { recovered.push(("gm".into(), at.elapsed())); down = None; } }
                        fired = Some(Trigger::TurnsOut(t.step));
                    }
                } else if key.contains("/act/") {
                    if let Ok(a) = decode_sample::<Action>(&sample) {
                        let agent = a.id.agent.to_string();
                        if let Some((who, old, at)) = &down {
                            if *who == agent && old.as_deref() != Some(a.instance.as_str()) {
                                recovered.push((agent.clone(), at.elapsed()));
                                down = None;
                            }
                        }
                        instances.insert(agent.clone(), a.instance.to_string());
                        let list = acted.entry(a.id.step).or_default();
                        if !list.contains(&agent) { list.push(agent); }
                        if list.len() == 3 { fired = Some(Trigger::AllActed(a.id.step)); }
                    }
                } else if key.ends_with("/event") {
                    if let Ok(ev) = decode_sample::<StepEvents>(&sample) {
                        if let Some(("gm", _, at)) = down { if gm_back { recovered.push(("gm".into(), at.elapsed())); down = None; } }
                        finished = ev.finished;
                    }
                }
                if let (Some(f), Some((label, trigger))) = (fired, plan.get(next)) {
                    if f == *trigger && down.is_none() {
                        sigkill(pid_of(out.path(), run, label));
                        eprintln!("SIGKILLed {label} at {trigger:?}");
                        if *label == "gm" { gm_back = false; }
                        down = Some((label, instances.get(*label).cloned(), Instant::now()));
                        next += 1;
                    }
                }
            }
        }
    }
    })
    .await;
    assert_eq!(next, plan.len(), "every planned kill happened");
    let status = exit_within(launcher, STALL, &out.path().join("launcher.log")).await;
    assert!(status.success(), "d2a run failed after the kills");

    let meta: Value = serde_json::from_slice(&std::fs::read(out.path().join(run).join("meta.json")).unwrap()).unwrap();
    let restarts = meta["restarts"].as_array().unwrap();
    for label in ["Alice", "Bob", "Charlie", "gm"] {
        assert!(restarts.iter().any(|r| r["participant"] == label), "{label} was restarted: {}", meta["restarts"]);
    }
    assert_eq!(restarts.len(), plan.len(), "one restart per kill: {}", meta["restarts"]);
    let gm_log = std::fs::read_to_string(out.path().join(run).join("logs/gm.log")).unwrap();
    assert!(gm_log.contains("recovered from the journal"), "the restarted GM replayed its journal");

    let actual = essentials(&out.path().join(run).join("trace.jsonl"));
    assert_eq!(actual.len(), expected.len(), "no step missing or duplicated");
    for (key, want) in &expected {
        assert_eq!(actual.get(key), Some(want), "{key:?} differs from the uninterrupted run");
    }
    for (who, took) in &recovered {
        eprintln!("MEASURED: SIGKILL of {who} to acting again: {} ms", took.as_millis());
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn an_interrupted_run_resumes_under_its_run_id_with_the_same_trace() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(60));
    let expected = reference(&llm, "whole");

    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let mut first = KillOnDrop(logged(party(&llm, out.path(), "cut", &endpoint), out.path()).spawn().unwrap());
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let events = session.declare_subscriber(RunKeys::new(RunId::new("cut").unwrap()).event()).await.unwrap();
    within_while(STALL, "step 3's events", &mut first, &out.path().join("launcher.log"), async {
        loop {
            let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
            if ev.step == 3 {
                break;
            }
        }
    })
    .await;
    // Ctrl-C on the launcher: every process stops, the journals stay.
    // SAFETY: kill(2) on a pid this test spawned, with a valid signal number.
    assert_eq!(unsafe { libc::kill(first.0.id() as i32, libc::SIGINT) }, 0);
    let status = exit_within(first, STALL, &out.path().join("launcher.log")).await;
    assert!(!status.success(), "an interrupted run says so");
    let _ = session.close().await;
    let partial = std::fs::read_to_string(out.path().join("cut/trace.jsonl")).unwrap();
    assert!(partial.lines().count() < expected.len(), "the run was cut short");

    let again = output_within(&mut party(&llm, out.path(), "cut", &free_endpoint()), STALL);
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    let actual = essentials(&out.path().join("cut/trace.jsonl"));
    assert_eq!(actual.len(), expected.len(), "no step missing or duplicated");
    for (key, want) in &expected {
        assert_eq!(actual.get(key), Some(want), "{key:?} differs from the uninterrupted run");
    }
}
