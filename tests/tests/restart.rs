//! A participant killed with SIGKILL and started again resumes: from its own snapshot journal, or, when that
//! is gone (a participant moved to another host), from the GM's `gm/history/<agent>`. Either way it keeps its
//! memory and desire values and does not re-think a step it answered. A GM killed while the agents wait is
//! started again, replays its journal, and the run completes.
//! The GM and agents are started by hand here, one process each, as a user would on separate hosts.

use bus_schema::{decode_sample, Action, RunId, RunKeys, StatusReply, Turn};
use test_support::procs::{free_endpoint, participant, start_router};
use test_support::scripted_llm::ScriptedLlm;

const SCENARIO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");

#[tokio::test(flavor = "multi_thread")]
async fn a_killed_agent_resumes_from_its_journal_with_its_memory_and_values() {
    killed_alice_resumes(true).await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_killed_agent_without_its_journal_catches_up_from_the_gms_history() {
    killed_alice_resumes(false).await;
}

async fn killed_alice_resumes(keep_journal: bool) {
    let llm = ScriptedLlm::start();
    let dir = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let router = start_router(&endpoint);
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let keys = RunKeys::new(RunId::new("restart").unwrap());
    let alice_acts = session.declare_subscriber(keys.act(&"Alice".parse().unwrap())).await.unwrap();

    let state_dir = dir.path().join("agents");
    let out = dir.path().display().to_string();
    let state = state_dir.display().to_string();
    let elsewhere = dir.path().join("another-host").display().to_string();
    let common = [
        "--connect",
        &endpoint,
        "--run",
        "restart",
        "--scenario",
        SCENARIO,
        "--seed",
        "5",
        "--llm",
        "openai",
        "--base-url",
        llm.url(),
    ];
    let agent_args = |name: &'static str| -> Vec<&str> {
        let mut a = common.to_vec();
        a.extend(["--name", name, "--state-dir", &state]);
        a
    };
    let mut gm_args = common.to_vec();
    gm_args.extend(["--steps", "3", "--out", &out, "--resend-ms", "200"]);
    let mut gm = participant("d2a-gm", &gm_args, &dir.path().join("gm.log"));
    let _bob = participant("d2a-agent", &agent_args("Bob"), &dir.path().join("bob.log"));
    let _charlie = participant("d2a-agent", &agent_args("Charlie"), &dir.path().join("charlie.log"));
    let mut alice = participant("d2a-agent", &agent_args("Alice"), &dir.path().join("alice-1.log"));

    // Alice's first answer is on the bus: kill her (SIGKILL), then start her again.
    loop {
        let sample = alice_acts.recv_async().await.unwrap();
        if decode_sample::<Action>(&sample).unwrap().id.step == 1 {
            break;
        }
    }
    alice.0.kill().unwrap();
    alice.0.wait().unwrap();

    // While Alice is down the GM answers its status queryable: the run is under way, not finished.
    let replies = session.get(keys.gm_status()).await.unwrap();
    let reply = replies.recv_async().await.expect("the GM answers gm/status");
    let status: StatusReply =
        bus_schema::decode(&reply.result().expect("a status sample").payload().to_bytes()).unwrap();
    assert_eq!((status.total_steps, status.finished, status.members.len()), (3, false, 3));
    assert!((1..=2).contains(&status.step), "{status:?}");
    let mut alice2_args = agent_args("Alice");
    if !keep_journal {
        // Started where her journal is not: all she has is the GM's history.
        let last = alice2_args.len() - 1;
        alice2_args[last] = &elsewhere;
    }
    let _alice2 = participant("d2a-agent", &alice2_args, &dir.path().join("alice-2.log"));

    let status = tokio::task::spawn_blocking(move || gm.0.wait()).await.unwrap().unwrap();
    assert!(status.success(), "{}", std::fs::read_to_string(dir.path().join("gm.log")).unwrap());
    let trace: Vec<serde_json::Value> = std::fs::read_to_string(dir.path().join("restart/trace.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(trace.len(), 9, "no step of anyone is missing");

    let log2 = std::fs::read_to_string(dir.path().join("alice-2.log")).unwrap();
    if keep_journal {
        assert!(log2.contains("resumed from the snapshot"), "{log2}");
    } else {
        assert!(!log2.contains("resumed from the snapshot"), "{log2}");
        assert!(log2.contains("caught up from the GM's history") && log2.contains("replayed=1"), "{log2}");
    }
    let seen = llm.seen();
    let proposals =
        |at: &str| seen.iter().filter(|s| s.schema == "proposal" && s.body.to_string().contains(at)).count();
    assert_eq!(proposals("It is 09:00 AM"), 1, "step 1 was not re-thought after the restart");
    let step2 = seen.iter().find(|s| s.schema == "proposal" && s.body.to_string().contains("It is 09:20 AM")).unwrap();
    assert!(
        step2.body.to_string().contains("Alice chose to: Walk over to Charlie"),
        "the restarted Alice remembers her step-1 activity"
    );
    // Her values carried over: step 2 acted on the values settled from step 1, not on the initial ones.
    let a1 = trace.iter().find(|r| r["agent"] == "Alice" && r["step"] == 1).unwrap();
    let a2 = trace.iter().find(|r| r["agent"] == "Alice" && r["step"] == 2).unwrap();
    for (dim, settled) in a1["desires"].as_object().unwrap() {
        let acted = a2["desires_before"][dim].as_i64().unwrap();
        assert!(
            (acted - settled.as_i64().unwrap()).abs() <= 1,
            "{dim}: settled {settled}, acted on {acted} (decay moves 1 at most)"
        );
    }
    drop(router);
}

#[tokio::test(flavor = "multi_thread")]
async fn the_gm_killed_while_the_agents_wait_is_restarted_and_the_run_completes() {
    // Answers take a moment, so the GM is still resolving step 1 when it is killed.
    let llm = ScriptedLlm::start_with_latency(std::time::Duration::from_millis(150));
    let dir = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let _router = start_router(&endpoint);
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let keys = RunKeys::new(RunId::new("gmdown").unwrap());
    let acts = session.declare_subscriber(keys.act_all()).await.unwrap();
    let turns = session.declare_subscriber(keys.turn_all()).await.unwrap();
    let out = dir.path().display().to_string();
    let state = dir.path().join("agents").display().to_string();
    let common = [
        "--connect",
        &endpoint,
        "--run",
        "gmdown",
        "--scenario",
        SCENARIO,
        "--seed",
        "8",
        "--llm",
        "openai",
        "--base-url",
        llm.url(),
    ];
    let mut gm_args = common.to_vec();
    gm_args.extend(["--steps", "3", "--out", &out, "--resend-ms", "200"]);
    let mut gm = participant("d2a-gm", &gm_args, &dir.path().join("gm-1.log"));
    let mut agents = Vec::new();
    for name in ["Alice", "Bob", "Charlie"] {
        let mut a = common.to_vec();
        a.extend(["--name", name, "--state-dir", &state]);
        agents.push(participant("d2a-agent", &a, &dir.path().join(format!("{name}.log"))));
    }

    // Every step-1 action is in: the agents now wait while the GM resolves. Kill the GM.
    let mut step1 = std::collections::BTreeSet::new();
    while step1.len() < 3 {
        let a: Action = decode_sample(&acts.recv_async().await.unwrap()).unwrap();
        if a.id.step == 1 {
            step1.insert(a.id.agent.to_string());
        }
    }
    // A second GM on the same run directory (e.g. `d2a run --run-id` while an orphaned GM lives) is refused
    // before it touches the journal or the bus.
    let mut twin = participant("d2a-gm", &gm_args, &dir.path().join("gm-twin.log"));
    let twin_status = tokio::task::spawn_blocking(move || twin.0.wait()).await.unwrap().unwrap();
    let twin_log = std::fs::read_to_string(dir.path().join("gm-twin.log")).unwrap();
    assert!(!twin_status.success() && twin_log.contains("in use by another process"), "{twin_log}");
    gm.0.kill().unwrap();
    gm.0.wait().unwrap();

    // The agents are still there, waiting.
    let tokens = session.liveliness().get(keys.alive_role(bus_schema::Role::Agent)).await.unwrap();
    let mut alive = 0;
    while let Ok(reply) = tokens.recv_async().await {
        alive += usize::from(reply.result().is_ok());
    }
    assert_eq!(alive, 3, "all three agents wait for the GM");
    while turns.try_recv().ok().flatten().is_some() {}

    let restarted = std::time::Instant::now();
    let mut gm2 = participant("d2a-gm", &gm_args, &dir.path().join("gm-2.log"));
    let first_turn: Turn = decode_sample(&turns.recv_async().await.unwrap()).unwrap();
    let to_first_turn = restarted.elapsed();
    assert!(first_turn.step <= 2, "the new GM carries on where the old one was: {first_turn:?}");
    let status = tokio::task::spawn_blocking(move || gm2.0.wait()).await.unwrap().unwrap();
    let log2 = std::fs::read_to_string(dir.path().join("gm-2.log")).unwrap();
    assert!(status.success(), "{log2}");
    assert!(log2.contains("recovered from the journal"), "{log2}");

    let trace: Vec<serde_json::Value> = std::fs::read_to_string(dir.path().join("gmdown/trace.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let keys_seen: std::collections::BTreeSet<(String, u64)> =
        trace.iter().map(|r| (r["agent"].as_str().unwrap().to_owned(), r["step"].as_u64().unwrap())).collect();
    assert_eq!((trace.len(), keys_seen.len()), (9, 9), "3 steps x 3 agents, none twice");
    let proposals =
        llm.seen().iter().filter(|s| s.schema == "proposal" && s.body.to_string().contains("It is 09:00 AM")).count();
    assert_eq!(proposals, 1, "no agent re-thought step 1 for the new GM");
    drop(agents);
    eprintln!("MEASURED: GM restart to its first turn: {} ms", to_first_turn.as_millis());
}
