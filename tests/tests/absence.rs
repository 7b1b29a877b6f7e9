//! A participant that dies and is not restarted: the GM notices the departure at once, waits out the grace
//! period, marks it absent for the step (in the events and the trace), goes on with the others, and takes
//! it back when it returns.

use bus_schema::{decode, decode_sample, Action, RunId, RunKeys, StatusReply, StepEvents};
use std::time::{Duration, Instant};
use test_support::procs::{free_endpoint, participant, start_router};
use test_support::scripted_llm::ScriptedLlm;

const SCENARIO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");

async fn status(session: &zenoh::Session, keys: &RunKeys) -> StatusReply {
    let replies = session.get(keys.gm_status()).await.unwrap();
    let reply = replies.recv_async().await.expect("the GM answers gm/status");
    decode(&reply.result().expect("a status sample").payload().to_bytes()).unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_dead_member_is_absent_after_the_grace_period_and_taken_back_when_it_returns() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(50));
    let dir = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let _router = start_router(&endpoint);
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let keys = RunKeys::new(RunId::new("absence").unwrap());
    let events = session.declare_subscriber(keys.event()).await.unwrap();
    let bob_acts = session.declare_subscriber(keys.act(&"Bob".parse().unwrap())).await.unwrap();
    let out = dir.path().display().to_string();
    let state = dir.path().join("agents").display().to_string();
    let common = [
        "--connect",
        &endpoint,
        "--run",
        "absence",
        "--scenario",
        SCENARIO,
        "--seed",
        "4",
        "--llm",
        "openai",
        "--base-url",
        llm.url(),
    ];
    let mut gm_args = common.to_vec();
    gm_args.extend(["--steps", "5", "--out", &out, "--resend-ms", "200", "--grace-ms", "800"]);
    let mut gm = participant("d2a-gm", &gm_args, &dir.path().join("gm.log"));
    let agent_args = |name: &'static str| {
        let mut a = common.to_vec();
        a.extend(["--name", name, "--state-dir", &state]);
        a
    };
    let _alice = participant("d2a-agent", &agent_args("Alice"), &dir.path().join("alice.log"));
    let _charlie = participant("d2a-agent", &agent_args("Charlie"), &dir.path().join("charlie.log"));
    let mut bob = participant("d2a-agent", &agent_args("Bob"), &dir.path().join("bob-1.log"));

    // Bob answered step 1; kill him and keep him down.
    loop {
        let a: Action = decode_sample(&bob_acts.recv_async().await.unwrap()).unwrap();
        if a.id.step == 1 {
            break;
        }
    }
    bob.0.kill().unwrap();
    bob.0.wait().unwrap();
    let killed = Instant::now();
    // Ask the GM until it reports him gone (each query is a round trip to the GM, not a sleep).
    loop {
        let s = status(&session, &keys).await;
        if s.members.iter().any(|m| m.name.as_str() == "Bob" && !m.alive) {
            break;
        }
    }
    let noticed = killed.elapsed();

    // A step goes by with Bob absent; then he comes back.
    let absent_step = loop {
        let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
        if ev.entries.iter().any(|e| e.agent.as_str() == "Bob" && e.absent) {
            break ev.step;
        }
    };
    let _bob2 = participant("d2a-agent", &agent_args("Bob"), &dir.path().join("bob-2.log"));
    let back_step = loop {
        let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
        if ev.entries.iter().any(|e| e.agent.as_str() == "Bob" && !e.absent) {
            break ev.step;
        }
        assert!(!ev.finished, "Bob never came back");
    };
    assert!(back_step > absent_step);

    let status = tokio::task::spawn_blocking(move || gm.0.wait()).await.unwrap().unwrap();
    assert!(status.success(), "{}", std::fs::read_to_string(dir.path().join("gm.log")).unwrap());
    let trace: Vec<serde_json::Value> = std::fs::read_to_string(dir.path().join("absence/trace.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(trace.len(), 15, "5 steps x 3 participants, absent ones included");
    let bob = |step: u64| trace.iter().find(|r| r["agent"] == "Bob" && r["step"] == step).unwrap();
    assert_eq!(bob(absent_step as u64)["absent"], true);
    assert_eq!(bob(absent_step as u64)["action"], "");
    assert_eq!(bob(back_step as u64)["absent"], false);
    assert!(!bob(back_step as u64)["action"].as_str().unwrap().is_empty());
    for agent in ["Alice", "Charlie"] {
        assert!(trace.iter().filter(|r| r["agent"] == agent).all(|r| r["absent"] == false), "{agent} was never absent");
    }
    let perceived_away = trace.iter().any(|r| {
        r["agent"] != "Bob"
            && r["perceived"].as_array().unwrap().iter().any(|p| p.as_str().unwrap().contains("Bob was away"))
    });
    assert!(perceived_away, "the others perceive that Bob was away");
    let log2 = std::fs::read_to_string(dir.path().join("bob-2.log")).unwrap();
    assert!(log2.contains("resumed from the snapshot") && log2.contains("caught up from the GM's history"), "{log2}");
    eprintln!("MEASURED: SIGKILL of Bob to the GM reporting him gone: {} ms", noticed.as_millis());
}
