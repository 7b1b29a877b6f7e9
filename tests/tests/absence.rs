//! A participant that dies and is not restarted: the GM notices the departure at once, waits out the grace
//! period, marks it absent for the step (in the events and the trace), goes on with the others, and takes
//! it back when it returns.

use bus_schema::{decode, decode_sample, Action, RunKeys, StatusReply, StepEvents};
use std::time::{Duration, Instant};
use test_support::party::{HandMadeParty, OUTDOOR, STALL};
use test_support::procs::within_while;
use test_support::scripted_llm::ScriptedLlm;

async fn status(session: &zenoh::Session, keys: &RunKeys) -> StatusReply {
    let replies = session.get(keys.gm_status()).await.unwrap();
    let reply = replies.recv_async().await.expect("the GM answers gm/status");
    decode(&reply.result().expect("a status sample").payload().to_bytes()).unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_dead_member_is_absent_after_the_grace_period_and_taken_back_when_it_returns() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(50));
    let party = HandMadeParty::start("absence", OUTDOOR, llm.url(), 4);
    let session = party.session().await;
    let keys = party.keys();
    let events = session.declare_subscriber(keys.event()).await.unwrap();
    let bob_acts = session.declare_subscriber(keys.act(&"Bob".parse().unwrap())).await.unwrap();
    let mut gm = party.gm("gm", 5, &["--resend-ms", "200", "--grace-ms", "800"]);
    let gm_log = party.log("gm");
    let _alice = party.agent("Alice", "Alice", &[]);
    let _charlie = party.agent("Charlie", "Charlie", &[]);
    let mut bob = party.agent("Bob", "bob-1", &[]);

    // Bob answered step 1; kill him and keep him down.
    within_while(STALL, "Bob's step-1 action", &mut gm, &gm_log, async {
        loop {
            let a: Action = decode_sample(&bob_acts.recv_async().await.unwrap()).unwrap();
            if a.id.step == 1 {
                break;
            }
        }
    })
    .await;
    bob.0.kill().unwrap();
    bob.0.wait().unwrap();
    let killed = Instant::now();
    // Ask the GM until it reports him gone (each query is a round trip to the GM, not a sleep).
    within_while(STALL, "a GM status with Bob gone", &mut gm, &gm_log, async {
        loop {
            let s = status(&session, &keys).await;
            if s.members.iter().any(|m| m.name.as_str() == "Bob" && !m.alive) {
                break;
            }
        }
    })
    .await;
    let noticed = killed.elapsed();

    // A step goes by with Bob absent; then he comes back.
    let absent_step = within_while(STALL, "a step's events with Bob absent", &mut gm, &gm_log, async {
        loop {
            let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
            if ev.entries.iter().any(|e| e.agent.as_str() == "Bob" && e.absent) {
                break ev.step;
            }
        }
    })
    .await;
    let _bob2 = party.agent("Bob", "bob-2", &[]);
    let back_step = within_while(STALL, "a step's events with Bob back", &mut gm, &gm_log, async {
        loop {
            let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
            if ev.entries.iter().any(|e| e.agent.as_str() == "Bob" && !e.absent) {
                break ev.step;
            }
            assert!(!ev.finished, "Bob never came back");
        }
    })
    .await;
    assert!(back_step > absent_step);

    let status = party.exit_of(gm, "gm").await;
    assert!(status.success(), "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    let trace = party.trace();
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
    let log2 = std::fs::read_to_string(party.log("bob-2")).unwrap();
    assert!(log2.contains("resumed from the snapshot") && log2.contains("caught up from the GM's history"), "{log2}");
    eprintln!("MEASURED: SIGKILL of Bob to the GM reporting him gone: {} ms", noticed.as_millis());
}
