//! Liveness: a participant whose session to the router is lost comes back on its own, and a GM that lost
//! the router does not take everyone's vanished tokens for everyone leaving. SIGSTOP of the GM past the
//! 10 s lease (the router drops its session), then SIGCONT, ends with everyone present and the run
//! completing; so does a restart of the router in the middle of a run; a participant stopped past the lease
//! is absent while it is away and takes part again once it is continued; and a participant that comes back
//! while the GM resolves a long step is not marked absent for the next one. A participant that sees no live GM
//! for its whole `--gm-wait-secs` (the GM dead, or the router gone) leaves with an error saying so, and so
//! does a newcomer whose join request no GM answers (or only one whose replies do not read), and a
//! participant with no router behind its `--connect`.
//!
//! Every wait is for an event (a sample, a token going, a line in a log, a process exit); the guard only
//! turns a stall, the failure these used to cause, into a test failure instead of a hang.

use bus_schema::process::new_instance_id;
use bus_schema::{
    decode_sample, publish, query_gm, Action, ActionId, ParticipantName, Role, RunKeys, StatusReply, StepEvents, Turn,
};
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;
use test_support::party::{scripted_participant, HandMadeParty, OUTDOOR};
use test_support::procs::{log_says, within, KillOnDrop};
use test_support::scripted_llm::{Fault, ScriptedLlm};
use zenoh::sample::SampleKind;

/// Only a guard against a stalled run; never reached when things work.
const GUARD: Duration = Duration::from_secs(240);

fn signal(process: &KillOnDrop, signal: i32) {
    // SAFETY: kill(2) on a child this test spawned, with a valid signal number.
    assert_eq!(unsafe { libc::kill(process.0.id() as i32, signal) }, 0);
}

/// Waits until every agent of the scenario has answered `step`.
async fn all_acted(
    acts: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    step: u32,
) {
    let mut acted = BTreeSet::new();
    within(GUARD, &format!("every agent's action of step {step}"), async {
        while acted.len() < 3 {
            if let Ok(a) = decode_sample::<Action>(&acts.recv_async().await.unwrap()) {
                if a.id.step == step {
                    acted.insert(a.id.agent.to_string());
                }
            }
        }
    })
    .await;
}

/// Waits for a process to exit, failing the test if it never does (its log in the message).
async fn exit_of(process: KillOnDrop, log: &Path) -> std::process::ExitStatus {
    test_support::procs::exit_within(process, GUARD, log).await
}

/// Waits for the GM to exit and returns whether it succeeded, failing the test if the run stalls.
async fn gm_exit(gm: KillOnDrop, log: &Path) -> bool {
    exit_of(gm, log).await.success()
}

/// Each participant exits with an error saying it had no live GM for its whole `--gm-wait-secs 1`.
async fn each_leaves_for_want_of_a_gm(party: &HandMadeParty, agents: Vec<(KillOnDrop, &str)>) {
    for (agent, label) in agents {
        let log = party.log(label);
        let status = exit_of(agent, &log).await;
        let text = std::fs::read_to_string(&log).unwrap();
        assert_eq!(status.code(), Some(1), "{label} exits with an error a restart may mend: {status}\n{text}");
        assert!(text.contains("no live GM on the bus for 1 s"), "{label} says why:\n{text}");
    }
}

/// `steps` x 3 records, nobody absent.
fn assert_everyone_present(trace: &[Value], steps: usize) {
    assert_eq!(trace.len(), steps * 3, "every step of every participant is in the trace");
    let absent: Vec<String> =
        trace.iter().filter(|r| r["absent"] == true).map(|r| format!("{} at step {}", r["agent"], r["step"])).collect();
    assert!(absent.is_empty(), "nobody was absent, but: {absent:?}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_gm_stopped_past_the_lease_and_continued_finishes_the_run_with_everyone_present() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(20));
    let party = HandMadeParty::start("gm-stopped", OUTDOOR, llm.url(), 5);
    let session = party.session().await;
    let keys = party.keys();
    let acts = session.declare_subscriber(keys.act_all()).await.unwrap();
    let gm_alive = session.liveliness().declare_subscriber(keys.alive_role(Role::Gm)).history(true).await.unwrap();
    let gm = party.gm("gm", 4, &["--resend-ms", "200", "--grace-ms", "800"]);
    let _agents: Vec<KillOnDrop> = ["Alice", "Bob", "Charlie"].map(|n| party.agent(n, n, &[])).into();

    all_acted(&acts, 1).await;
    signal(&gm, libc::SIGSTOP);
    // The router drops the stopped GM's session once its lease runs out: its token goes.
    within(GUARD, "the stopped GM's token going", async {
        loop {
            if gm_alive.recv_async().await.unwrap().kind() == SampleKind::Delete {
                break;
            }
        }
    })
    .await;
    signal(&gm, libc::SIGCONT);

    assert!(gm_exit(gm, &party.log("gm")).await, "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    assert_everyone_present(&party.trace(), 4);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_router_restart_in_the_middle_of_a_run_ends_with_the_run_completing() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(20));
    let mut party = HandMadeParty::start("router-restart", OUTDOOR, llm.url(), 6);
    let keys = party.keys();
    let gm = party.gm("gm", 4, &["--resend-ms", "200", "--grace-ms", "3000"]);
    let _agents: Vec<KillOnDrop> = ["Alice", "Bob", "Charlie"].map(|n| party.agent(n, n, &[])).into();
    {
        // Its own session, closed before the router goes: the test's view must not outlive the router.
        let session = party.session().await;
        let acts = session.declare_subscriber(keys.act_all()).await.unwrap();
        all_acted(&acts, 2).await;
        session.close().await.unwrap();
    }
    let gm_log = party.log("gm");
    // Down until the GM has noticed, so the run really goes through a GM without a router.
    party.restart_router(log_says(&gm_log, "lost the router", GUARD)).await;

    assert!(gm_exit(gm, &gm_log).await, "{}", std::fs::read_to_string(&gm_log).unwrap());
    assert!(std::fs::read_to_string(&gm_log).unwrap().contains("the router is back"));
    assert_everyone_present(&party.trace(), 4);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_participant_with_no_live_gm_for_its_wait_leaves_whether_the_gm_or_the_router_is_gone_and_stays_with_one() {
    let names = ["Alice", "Bob", "Charlie"];
    let wait = ["--gm-wait-secs", "1"];

    // With the GM live the whole time, a run much longer than the wait ends with everyone there: at 300 ms
    // a call, Alice's chain of 9 dependent calls makes each of the 3 steps last nearly 3 s, so her thinking
    // alone outlasts the wait three times (it must not count as time without a GM).
    let slow = ScriptedLlm::start_with_latency(Duration::from_millis(300));
    let party = HandMadeParty::start("gm-all-along", OUTDOOR, slow.url(), 6);
    let gm = party.gm("gm", 3, &[]);
    // Started once the GM's token is up, so that a slow GM start-up is not a GM missing for the wait.
    log_says(&party.log("gm"), "game master up", GUARD).await;
    let agents: Vec<(KillOnDrop, &str)> = names.map(|n| (party.agent(n, n, &wait), n)).into();
    assert!(gm_exit(gm, &party.log("gm")).await, "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    assert_everyone_present(&party.trace(), 3);
    for (agent, label) in agents {
        let status = exit_of(agent, &party.log(label)).await;
        assert!(status.success(), "{label}: {status}\n{}", std::fs::read_to_string(party.log(label)).unwrap());
    }

    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(20));
    // The GM dies and nobody restarts it.
    let party = HandMadeParty::start("no-gm", OUTDOOR, llm.url(), 6);
    let keys = party.keys();
    let session = party.session().await;
    let acts = session.declare_subscriber(keys.act_all()).await.unwrap();
    let mut gm = party.gm("gm", 4, &[]);
    log_says(&party.log("gm"), "game master up", GUARD).await;
    let agents: Vec<(KillOnDrop, &str)> = names.map(|n| (party.agent(n, n, &wait), n)).into();
    all_acted(&acts, 1).await;
    let _ = gm.0.kill();
    let _ = gm.0.wait();
    each_leaves_for_want_of_a_gm(&party, agents).await;
    session.close().await.unwrap();

    // The router goes (the GM is alive, out of reach): the same, while it is down.
    let mut party = HandMadeParty::start("no-router", OUTDOOR, llm.url(), 6);
    let keys = party.keys();
    let _gm = party.gm("gm", 4, &[]);
    log_says(&party.log("gm"), "game master up", GUARD).await;
    let agents: Vec<(KillOnDrop, &str)> = names.map(|n| (party.agent(n, n, &wait), n)).into();
    {
        let session = party.session().await;
        let acts = session.declare_subscriber(keys.act_all()).await.unwrap();
        all_acted(&acts, 1).await;
        session.close().await.unwrap();
    }
    let logs: Vec<_> = names.map(|n| party.log(n)).into();
    let left = async {
        for log in &logs {
            log_says(log, "no live GM on the bus for the whole wait", GUARD).await;
        }
    };
    party.restart_router(left).await;
    each_leaves_for_want_of_a_gm(&party, agents).await;

    // A newcomer asking to join a run whose GM never answers gives up the same way.
    let party = HandMadeParty::start("no-gm-to-join", OUTDOOR, llm.url(), 6);
    let dave = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/npcs/dave.toml");
    let args = ["--connect", &party.endpoint, "--run", "no-gm-to-join", "--join", dave, "--gm-wait-secs", "1"];
    let newcomer = test_support::procs::participant(
        "d2a-agent",
        &[&args[..], &["--llm", "openai", "--base-url", llm.url()]].concat(),
        &party.log("Dave"),
    );
    each_leaves_for_want_of_a_gm(&party, vec![(newcomer, "Dave")]).await;

    // A live GM token whose gm/join replies do not decode (a GM of another version): the newcomer says that,
    // not that there is no GM.
    let party = HandMadeParty::start("unreadable-gm", OUTDOOR, llm.url(), 6);
    let keys = party.keys();
    let impostor = party.session().await;
    let _token = impostor.liveliness().declare_token(keys.alive(Role::Gm, "gm", &new_instance_id())).await.unwrap();
    let joins = impostor.declare_queryable(keys.gm_join()).await.unwrap();
    // The newcomer starts once the token is on the router, so that its wait is spent on the bad replies.
    let deadline = tokio::time::Instant::now() + GUARD;
    while bus_schema::live_gm_instances(&impostor, &keys).await.unwrap().is_empty() {
        assert!(tokio::time::Instant::now() < deadline, "the impostor's token never reached the router");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let answering = tokio::spawn(async move {
        while let Ok(query) = joins.recv_async().await {
            let _ = query.reply(query.key_expr().clone(), b"not a JoinReply".to_vec()).await;
        }
    });
    let args = ["--connect", &party.endpoint, "--run", "unreadable-gm", "--join", dave, "--gm-wait-secs", "1"];
    let newcomer = test_support::procs::participant(
        "d2a-agent",
        &[&args[..], &["--llm", "openai", "--base-url", llm.url()]].concat(),
        &party.log("Dave"),
    );
    let status = exit_of(newcomer, &party.log("Dave")).await;
    let text = std::fs::read_to_string(party.log("Dave")).unwrap();
    assert_eq!(status.code(), Some(1), "{status}\n{text}");
    assert!(text.contains("a live GM is on the bus but no usable reply of it to the join request came"), "{text}");
    assert!(text.contains("ignoring an unreadable reply"), "{text}");
    answering.abort();
    impostor.close().await.unwrap();

    // No router behind --connect, only a socket that takes connections and never answers (held for the
    // whole case, so no other test's router can take the port): a participant gives up after the same wait,
    // naming the endpoint.
    let silent = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let nowhere = format!("tcp/{}", silent.local_addr().unwrap());
    let log = party.log("nowhere");
    let args =
        ["--connect", &nowhere, "--scenario", OUTDOOR, "--name", "Bob", "--run", "nowhere", "--gm-wait-secs", "1"];
    let lost = test_support::procs::participant(
        "d2a-agent",
        &[&args[..], &["--llm", "openai", "--base-url", llm.url()]].concat(),
        &log,
    );
    let status = exit_of(lost, &log).await;
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(status.code(), Some(1), "{status}\n{text}");
    assert!(text.contains(&format!("no router at {nowhere} accepted this participant's session within 1 s")), "{text}");
    drop(silent);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_participant_stopped_past_the_lease_is_absent_meanwhile_and_takes_part_again_when_continued() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(50));
    let party = HandMadeParty::start("agent-stopped", OUTDOOR, llm.url(), 7);
    let session = party.session().await;
    let keys = party.keys();
    let acts = session.declare_subscriber(keys.act_all()).await.unwrap();
    let events = session.declare_subscriber(keys.event()).await.unwrap();
    let agents_alive =
        session.liveliness().declare_subscriber(keys.alive_role(Role::Agent)).history(true).await.unwrap();
    let gm = party.gm("gm", 10, &["--resend-ms", "200", "--grace-ms", "800"]);
    let bob = party.agent("Bob", "Bob", &[]);
    let _others: Vec<KillOnDrop> = ["Alice", "Charlie"].map(|n| party.agent(n, n, &[])).into();

    all_acted(&acts, 1).await;
    signal(&bob, libc::SIGSTOP);
    // Stopped past the lease: his token goes, and a step goes by with him absent.
    within(GUARD, "the stopped Bob's token going", async {
        loop {
            let s = agents_alive.recv_async().await.unwrap();
            if s.kind() == SampleKind::Delete && s.key_expr().as_str().contains("/Bob/") {
                break;
            }
        }
    })
    .await;
    within(GUARD, "a step's events with Bob absent", async {
        loop {
            let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
            if ev.entries.iter().any(|e| e.agent.as_str() == "Bob" && e.absent) {
                break;
            }
            assert!(!ev.finished, "Bob was never marked absent");
        }
    })
    .await;
    signal(&bob, libc::SIGCONT);

    assert!(gm_exit(gm, &party.log("gm")).await, "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    let trace = party.trace();
    let bob_steps: Vec<(u64, bool)> = trace
        .iter()
        .filter(|r| r["agent"] == "Bob")
        .map(|r| (r["step"].as_u64().unwrap(), r["absent"] == true))
        .collect();
    let first_absent = bob_steps.iter().find(|(_, absent)| *absent).expect("Bob was absent once").0;
    assert!(
        bob_steps.iter().any(|&(step, absent)| step > first_absent && !absent),
        "Bob took part again after he was continued: {bob_steps:?}"
    );
    drop(bob);
}

/// TEST DOUBLE of a participant that answers exactly one turn, of step 1, on its own session; the session
/// (and its liveliness token) is returned so the test decides when the participant goes away.
async fn answer_step_one(endpoint: &str, keys: &RunKeys, name: &str) -> zenoh::Session {
    let session = bus_schema::open_client(&[endpoint.to_owned()]).await.unwrap();
    let me = ParticipantName::new(name).unwrap();
    let turns = session.declare_subscriber(keys.turn(&me)).await.unwrap();
    let instance = new_instance_id();
    let token = session.liveliness().declare_token(keys.alive(Role::Agent, name, &instance)).await.unwrap();
    std::mem::forget(token); // lives as long as the session
    within(GUARD, &format!("{name}'s turn of step 1"), async {
        loop {
            let turn: Turn = decode_sample(&turns.recv_async().await.unwrap()).unwrap();
            if turn.step == 1 {
                break;
            }
        }
    })
    .await;
    let action = Action {
        id: ActionId { run: keys.run().clone(), agent: me, step: 1 },
        instance,
        text: format!("{name} looks around"),
        settled: None,
        acted_on: None,
        usage: Vec::new(),
        reasoning: None,
    };
    publish(&session, &keys.act(&action.id.agent), &action).await.unwrap();
    session
}

/// Asks the live GM until `check` holds of its status (each query is a round trip to the GM, not a sleep).
async fn until_status(session: &zenoh::Session, keys: &RunKeys, check: impl Fn(&StatusReply) -> bool) {
    let deadline = tokio::time::Instant::now() + GUARD;
    loop {
        if query_gm::<StatusReply>(session, keys, &keys.gm_status(), None).await.is_some_and(|s| check(&s)) {
            return;
        }
        assert!(tokio::time::Instant::now() < deadline, "the GM never reached the state awaited");
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_member_back_during_a_long_resolution_is_not_marked_absent_for_the_next_step() {
    let llm = ScriptedLlm::start();
    // Every participant is a scripted double: only the GM asks the model, so a fault lands on a resolution.
    let party = HandMadeParty::start("back-in-time", OUTDOOR, llm.url(), 8);
    let keys = party.keys();
    let session = party.session().await;
    let gm = party.gm("gm", 2, &["--resend-ms", "200", "--grace-ms", "500"]);

    // Bob answers step 1 and goes away; the GM notices while it still waits for the others.
    let bob = answer_step_one(&party.endpoint, &keys, "Bob").await;
    bob.close().await.unwrap();
    until_status(&session, &keys, |s| s.members.iter().any(|m| m.name.as_str() == "Bob" && !m.alive)).await;

    // The step's resolution then takes far longer than the grace period...
    llm.inject([Fault::Hang(Duration::from_secs(3))]);
    let _alice = answer_step_one(&party.endpoint, &keys, "Alice").await;
    let _charlie = answer_step_one(&party.endpoint, &keys, "Charlie").await;
    let llm = std::sync::Arc::new(llm);
    let waiting = llm.clone();
    let resolving = tokio::task::spawn_blocking(move || waiting.wait_served(1, GUARD)).await.unwrap();
    assert!(resolving, "the GM never resolved step 1");
    // ...and Bob comes back during it: his token is queued while the GM waits for the model.
    let tokens = session.liveliness().declare_subscriber(keys.alive_role(Role::Agent)).await.unwrap();
    let endpoint = party.endpoint.clone();
    let script = |n: &'static str| move |step: u32| format!("{n} chats at step {step}");
    let bob_back = tokio::spawn({
        let e = endpoint.clone();
        async move { scripted_participant(&e, "back-in-time", "Bob", script("Bob")).await }
    });
    within(GUARD, "Bob's new token", async {
        loop {
            let s = tokens.recv_async().await.unwrap();
            if s.kind() == SampleKind::Put && s.key_expr().as_str().contains("/Bob/") {
                break;
            }
        }
    })
    .await;
    // He is back while the resolution is still unanswered (else this test would not be about a return
    // during a long resolution).
    let seen = llm.seen();
    let resolution = &seen[0];
    assert_eq!(resolution.schema, "resolve");
    assert!(resolution.answered.is_none(), "Bob came back only after the resolution: {:?}", resolution.answered);
    let others: Vec<_> = ["Alice", "Charlie"]
        .map(|n| {
            let e = endpoint.clone();
            tokio::spawn(async move { scripted_participant(&e, "back-in-time", n, script(n)).await })
        })
        .into();

    assert!(gm_exit(gm, &party.log("gm")).await, "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    within(GUARD, "Bob's stand-in to end", bob_back).await.unwrap();
    for o in others {
        within(GUARD, "a stand-in to end", o).await.unwrap();
    }
    let trace = party.trace();
    let bob2 = trace.iter().find(|r| r["agent"] == "Bob" && r["step"] == 2).expect("Bob's step 2");
    assert_eq!(bob2["absent"], false, "Bob, back before step 2 began, takes part in it: {bob2}");
    assert_eq!(bob2["action"], "Bob chats at step 2");
}
