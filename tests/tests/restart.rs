//! A participant killed with SIGKILL and started again resumes: from its own snapshot journal, or, when that
//! is gone (a participant moved to another host), from the GM's `gm/history/<agent>`. Either way it keeps its
//! memory and desire values and does not re-think a step it answered. A GM killed while the agents wait is
//! started again, replays its journal, and the run completes.
//! The GM and agents are started by hand here, one process each, as a user would on separate hosts.

use bus_schema::{decode_sample, Action, StatusReply, Turn};
use test_support::party::{HandMadeParty, OUTDOOR, STALL};
use test_support::procs::within_while;
use test_support::scripted_llm::ScriptedLlm;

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
    let party = HandMadeParty::start("restart", OUTDOOR, llm.url(), 5);
    let session = party.session().await;
    let keys = party.keys();
    let alice_acts = session.declare_subscriber(keys.act(&"Alice".parse().unwrap())).await.unwrap();
    let mut gm = party.gm("gm", 3, &["--resend-ms", "200"]);
    let gm_log = party.log("gm");
    let _bob = party.agent("Bob", "bob", &[]);
    let _charlie = party.agent("Charlie", "charlie", &[]);
    let mut alice = party.agent("Alice", "alice-1", &[]);

    // Alice's first answer is on the bus: kill her (SIGKILL), then start her again.
    within_while(STALL, "Alice's step-1 action", &mut gm, &gm_log, async {
        loop {
            let sample = alice_acts.recv_async().await.unwrap();
            if decode_sample::<Action>(&sample).unwrap().id.step == 1 {
                break;
            }
        }
    })
    .await;
    alice.0.kill().unwrap();
    alice.0.wait().unwrap();

    // While Alice is down the GM answers its status queryable: the run is under way, not finished.
    let replies = session.get(keys.gm_status()).await.unwrap();
    let reply = replies.recv_async().await.expect("the GM answers gm/status");
    let status: StatusReply =
        bus_schema::decode(&reply.result().expect("a status sample").payload().to_bytes()).unwrap();
    assert_eq!((status.total_steps, status.finished, status.members.len()), (3, false, 3));
    assert!((1..=2).contains(&status.step), "{status:?}");
    // Without her journal (started where it is not, as on another host) all she has is the GM's history.
    let state_dir = if keep_journal { party.state_dir() } else { party.dir.path().join("another-host") };
    // What the double served before the restart is alice-1's: her step-2 proposal may be among it.
    let before_restart = llm.served();
    let _alice2 = party.agent_in("Alice", "alice-2", &state_dir, &[]);

    let status = party.exit_of(gm, "gm").await;
    assert!(status.success(), "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    let trace = party.trace();
    assert_eq!(trace.len(), 9, "no step of anyone is missing");

    let log2 = std::fs::read_to_string(party.log("alice-2")).unwrap();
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
    let step2 = llm
        .seen_since(before_restart)
        .into_iter()
        .find(|s| s.schema == "proposal" && s.body.to_string().contains("It is 09:20 AM"))
        .expect("the restarted Alice's step-2 proposal");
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
}

#[tokio::test(flavor = "multi_thread")]
async fn the_gm_killed_while_the_agents_wait_is_restarted_and_the_run_completes() {
    // Answers take a moment, so the GM is still resolving step 1 when it is killed.
    let llm = ScriptedLlm::start_with_latency(std::time::Duration::from_millis(150));
    let party = HandMadeParty::start("gmdown", OUTDOOR, llm.url(), 8);
    let session = party.session().await;
    let keys = party.keys();
    let acts = session.declare_subscriber(keys.act_all()).await.unwrap();
    let turns = session.declare_subscriber(keys.turn_all()).await.unwrap();
    let gm_args = ["--resend-ms", "200"];
    let mut gm = party.gm("gm-1", 3, &gm_args);
    let agents: Vec<_> = ["Alice", "Bob", "Charlie"].iter().map(|n| party.agent(n, n, &[])).collect();

    // Every step-1 action is in: the agents now wait while the GM resolves. Kill the GM.
    let mut step1 = std::collections::BTreeSet::new();
    within_while(STALL, "every step-1 action", &mut gm, &party.log("gm-1"), async {
        while step1.len() < 3 {
            let a: Action = decode_sample(&acts.recv_async().await.unwrap()).unwrap();
            if a.id.step == 1 {
                step1.insert(a.id.agent.to_string());
            }
        }
    })
    .await;
    // A second GM on the same run directory (e.g. `d2a run --run-id` while an orphaned GM lives) is refused
    // before it touches the journal or the bus.
    let twin = party.gm("gm-twin", 3, &gm_args);
    let twin_status = party.exit_of(twin, "gm-twin").await;
    let twin_log = std::fs::read_to_string(party.log("gm-twin")).unwrap();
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
    let mut gm2 = party.gm("gm-2", 3, &gm_args);
    let first_turn: Turn = within_while(STALL, "the new GM's first turn", &mut gm2, &party.log("gm-2"), async {
        decode_sample(&turns.recv_async().await.unwrap()).unwrap()
    })
    .await;
    let to_first_turn = restarted.elapsed();
    assert!(first_turn.step <= 2, "the new GM carries on where the old one was: {first_turn:?}");
    let status = party.exit_of(gm2, "gm-2").await;
    let log2 = std::fs::read_to_string(party.log("gm-2")).unwrap();
    assert!(status.success(), "{log2}");
    assert!(log2.contains("recovered from the journal"), "{log2}");

    let trace = party.trace();
    let keys_seen: std::collections::BTreeSet<(String, u64)> =
        trace.iter().map(|r| (r["agent"].as_str().unwrap().to_owned(), r["step"].as_u64().unwrap())).collect();
    assert_eq!((trace.len(), keys_seen.len()), (9, 9), "3 steps x 3 agents, none twice");
    let proposals =
        llm.seen().iter().filter(|s| s.schema == "proposal" && s.body.to_string().contains("It is 09:00 AM")).count();
    assert_eq!(proposals, 1, "no agent re-thought step 1 for the new GM");
    drop(agents);
    eprintln!("MEASURED: GM restart to its first turn: {} ms", to_first_turn.as_millis());
}
