//! One misbehaving client per hazard, without `--secure`: a turn from the future, a departure and telemetry
//! on another's key, a case-variant name, a newcomer that never comes, an oversized action, overflowing
//! usage counters and NaN desires. Each time the run completes, no process crashes or restarts, and the
//! hazard is refused or contained (for the future turn and the departure the trace equals an undisturbed
//! run's). And the durability checks: a resume with another seed, scenario or step count is refused with the
//! run directory byte-identical, `--run-id` without `--seed` takes the journal's, and a GM journal holding a
//! record of an unknown format version is refused and left byte-identical.
//!
//! Every wait is for an event (a sample on the bus, a process exit); the only timeout turns a stalled run,
//! the failure the hazards used to cause, into a test failure instead of a hang.

use bus_schema::process::new_instance_id;
use bus_schema::{
    decode_sample, publish, query_gm, Action, ActionId, AgentState, Departure, DesireReading, DesireReport, JoinReply,
    JoinRequest, NpcProfile, ParticipantName, PurposeUsage, Role, RunId, RunKeys, StepEvents, Turn,
};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Duration;
use test_support::party::{HandMadeParty, OUTDOOR};
use test_support::procs::{bin_dir, free_endpoint, log_says, start_router, within, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;
use test_support::trace::essentials;
use zenoh::sample::SampleKind;

const STEPS: u32 = 3;
const SEED: &str = "31";
/// Only a guard against a stalled run (what these hazards caused); never reached when things work.
const STALL: Duration = Duration::from_secs(300);

fn name(n: &str) -> ParticipantName {
    ParticipantName::new(n).unwrap()
}

fn scenario() -> PathBuf {
    PathBuf::from(OUTDOOR)
}

fn run_cmd(
    llm: &ScriptedLlm,
    out: &Path,
    run: &str,
    endpoint: Option<&str>,
    extra: &[&str],
) -> tokio::process::Command {
    let mut cmd = tokio::process::Command::new(bin_dir().join("d2a"));
    cmd.arg("run").arg(scenario());
    cmd.args(["--run-id", run, "--out"]).arg(out);
    cmd.args(["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"]);
    match endpoint {
        Some(e) => cmd.args(["--connect", e]),
        None => cmd.args(["--listen", &free_endpoint()]),
    };
    cmd.args(extra);
    cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).kill_on_drop(true);
    cmd
}

/// Waits for `d2a run` to end, failing the test if the run stalls.
async fn finish(child: tokio::process::Child) -> Output {
    match tokio::time::timeout(STALL, child.wait_with_output()).await {
        Ok(output) => output.unwrap(),
        Err(_) => panic!("the run stalled"),
    }
}

/// An undisturbed run of the same seed in its own directory: the trace a disturbed run must equal.
async fn reference(llm: &ScriptedLlm, run: &str) -> BTreeMap<(String, u64), Value> {
    let out = tempfile::tempdir().unwrap();
    let output = finish(run_cmd(llm, out.path(), run, None, &["--steps", "3", "--seed", SEED]).spawn().unwrap()).await;
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    essentials(&out.path().join(run).join("trace.jsonl"))
}

/// The run completed, nothing was restarted, nothing panicked.
fn assert_clean(output: &Output, out: &Path, run: &str) {
    assert!(output.status.success(), "the run completed: {}", String::from_utf8_lossy(&output.stderr));
    let meta: Value = serde_json::from_slice(&std::fs::read(out.join(run).join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["restarts"], serde_json::json!([]), "no process crashed or was restarted");
    for log in std::fs::read_dir(out.join(run).join("logs")).unwrap() {
        let text = std::fs::read_to_string(log.unwrap().path()).unwrap();
        assert!(!text.contains("panicked"), "{text}");
    }
}

/// What a hazard's run needs around it: its output directory, a router of its own, and a session on that
/// router through which the test plays the misbehaving client.
struct Bus {
    out: tempfile::TempDir,
    endpoint: String,
    _router: KillOnDrop,
    session: zenoh::Session,
    keys: RunKeys,
}

async fn bus(run: &str) -> Bus {
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let _router = start_router(&endpoint);
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    Bus { out, endpoint, _router, session, keys: RunKeys::new(RunId::new(run).unwrap()) }
}

fn log(out: &Path, run: &str, label: &str) -> String {
    std::fs::read_to_string(out.join(run).join("logs").join(format!("{label}.log"))).unwrap()
}

/// Waits until `session` sees a live GM the way `query_gm` looks for one (a liveliness query). A liveliness
/// subscriber would be the event to await, but in zenoh 1.10.2 one declared in the session that then queries
/// can leave that query without the GM's token (seen here: `gm/join` once went unanswered after it).
async fn wait_for_gm(session: &zenoh::Session, keys: &RunKeys) {
    let deadline = tokio::time::Instant::now() + STALL;
    while !bus_schema::live_gm_instances(session, keys).await.is_ok_and(|live| !live.is_empty()) {
        assert!(tokio::time::Instant::now() < deadline, "no GM came up");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_turn_from_the_future_is_not_answered_and_the_trace_is_undisturbed() {
    // The double holds every call from the GM's first resolution on: Alice has answered step 1 and waits
    // for her next turn, the run cannot move past step 1, and the forgery of the last step's turn reaches her
    // then, whatever the machine's speed (it once landed after her real step 3).
    let llm = ScriptedLlm::start();
    let expected = reference(&llm, "calm-future").await;

    let run = "future";
    let Bus { out, endpoint, _router, session, keys } = bus(run).await;
    let turns = session.declare_subscriber(keys.turn(&name("Alice"))).await.unwrap();
    llm.hold_from("resolve");
    let child = run_cmd(&llm, out.path(), run, Some(&endpoint), &["--steps", "3", "--seed", SEED]).spawn().unwrap();

    let first: Turn =
        within(STALL, "Alice's first turn", async { decode_sample(&turns.recv_async().await.unwrap()).unwrap() }).await;
    assert_eq!(first.step, 1);
    within(STALL, "the GM resolving step 1", llm.until_held()).await;
    let forged = Turn { step: STEPS, perceptions: vec!["[09:00 AM] A forged turn.".into()], ..first };
    publish(&session, &keys.turn(&name("Alice")), &forged).await.unwrap();
    let alice_log = out.path().join(run).join("logs").join("Alice.log");
    log_says(&alice_log, "ignoring a turn the live GM has not issued", STALL).await;
    llm.release();

    let output = finish(child).await;
    assert_clean(&output, out.path(), run);
    assert_eq!(essentials(&out.path().join(run).join("trace.jsonl")), expected, "the trace is undisturbed");
    // None of her saved states (every step's memory) holds what the forgery told her.
    let journal = std::fs::read(out.path().join(run).join("agents").join("Alice.journal")).unwrap();
    let forged_text = forged.perceptions[0].as_bytes();
    assert!(!journal.windows(forged_text.len()).any(|w| w == forged_text), "a forgery reached Alice's memory");
    assert!(journal.windows(4).any(|w| w == b"[09:"), "the journal holds her memories (the check can fail)");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_forged_turn_of_the_next_step_is_dropped_while_thought_and_the_trace_is_undisturbed() {
    // Alice thinks a turn of her next step through on a copy of her mind while she asks the GM whether it
    // sent it; a forgery must leave that copy behind. The double holds every call from the GM's first
    // resolution on: every action of step 1 is in (hers too), step 2's real turn cannot come, and the
    // forged step 2 is the one she answers next, whatever the machine's speed.
    let llm = ScriptedLlm::start();
    let expected = reference(&llm, "calm-next").await;

    let run = "next";
    let Bus { out, endpoint, _router, session, keys } = bus(run).await;
    let turns = session.declare_subscriber(keys.turn(&name("Alice"))).await.unwrap();
    let bob_turns = session.declare_subscriber(keys.turn(&name("Bob"))).await.unwrap();
    llm.hold_from("resolve");
    let child = run_cmd(&llm, out.path(), run, Some(&endpoint), &["--steps", "3", "--seed", SEED]).spawn().unwrap();

    let first: Turn =
        within(STALL, "Alice's first turn", async { decode_sample(&turns.recv_async().await.unwrap()).unwrap() }).await;
    assert_eq!(first.step, 1);
    within(STALL, "the GM resolving step 1", llm.until_held()).await;
    let forged = Turn { step: 2, perceptions: vec!["[09:00 AM] A forged turn.".into()], ..first };
    publish(&session, &keys.turn(&name("Alice")), &forged).await.unwrap();
    // And Bob's next turn with the outcome of a step no clock can reach: it once overflowed the time of day.
    let bob_first: Turn =
        within(STALL, "Bob's first turn", async { decode_sample(&bob_turns.recv_async().await.unwrap()).unwrap() })
            .await;
    let outcome = bus_schema::Outcome {
        step: u32::MAX,
        agent: name("Bob"),
        action: "Wait".into(),
        text: "Bob waits.".into(),
        failed: false,
    };
    let poisoned = Turn { step: 2, last_outcome: Some(outcome), ..bob_first };
    publish(&session, &keys.turn(&name("Bob")), &poisoned).await.unwrap();
    let bob_log = out.path().join(run).join("logs").join("Bob.log");
    log_says(&bob_log, "ignoring a turn the live GM has not issued", STALL).await;
    let alice_log = out.path().join(run).join("logs").join("Alice.log");
    // Said only where a copy thought the turn through while the GM was asked.
    log_says(&alice_log, "dropping the thinking of a turn the live GM has not issued", STALL).await;
    llm.release();

    let output = finish(child).await;
    assert_clean(&output, out.path(), run);
    assert_eq!(essentials(&out.path().join(run).join("trace.jsonl")), expected, "the trace is undisturbed");
    let journal = std::fs::read(out.path().join(run).join("agents").join("Alice.journal")).unwrap();
    let forged_text = forged.perceptions[0].as_bytes();
    assert!(!journal.windows(forged_text.len()).any(|w| w == forged_text), "a forgery reached Alice's memory");
    assert!(journal.windows(4).any(|w| w == b"[09:"), "the journal holds her memories (the check can fail)");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_live_gm_confirms_only_the_turn_it_sent_not_one_of_its_step_that_says_otherwise() {
    // Every call is held until the questions are asked: the GM is still collecting step 1 meanwhile.
    let llm = ScriptedLlm::start();
    let run = "forged-now";
    let Bus { out, endpoint, _router, session, keys } = bus(run).await;
    let turns = session.declare_subscriber(keys.turn(&name("Alice"))).await.unwrap();
    llm.hold();
    let child = run_cmd(&llm, out.path(), run, Some(&endpoint), &["--steps", "2", "--seed", SEED]).spawn().unwrap();

    let real: Turn =
        within(STALL, "Alice's first turn", async { decode_sample(&turns.recv_async().await.unwrap()).unwrap() }).await;
    assert_eq!(real.step, 1);
    let alice = name("Alice");
    assert!(agents::runner::gm_issued(&session, &keys, &alice, &real).await, "the GM confirms the turn it sent");
    let same_step = Turn { perceptions: vec!["[09:00 AM] A forged turn.".into()], ..real.clone() };
    assert!(!agents::runner::gm_issued(&session, &keys, &alice, &same_step).await, "a forgery of its step");
    let next_step = Turn { step: 2, ..real.clone() };
    assert!(!agents::runner::gm_issued(&session, &keys, &alice, &next_step).await, "a forgery of another step");
    assert!(!agents::runner::gm_issued(&session, &keys, &name("Bob"), &real).await, "Alice's turn is not Bob's");
    llm.release();

    let output = finish(child).await;
    assert_clean(&output, out.path(), run);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_departure_and_telemetry_on_another_key_are_ignored_and_the_trace_is_undisturbed() {
    let llm = ScriptedLlm::start();
    let expected = reference(&llm, "calm-leave").await;

    let run = "leave";
    let Bus { out, endpoint, _router, session, keys } = bus(run).await;
    let alive = session.liveliness().declare_subscriber(keys.alive_role(Role::Agent)).history(true).await.unwrap();
    // The run stops in step 2 (at Alice's first rating, made only from step 2 on) with the GM collecting
    // its actions, until the GM has read the forgeries: on an instant double the run could end first.
    llm.hold_from("value_update");
    let child = run_cmd(&llm, out.path(), run, Some(&endpoint), &["--steps", "3", "--seed", SEED]).spawn().unwrap();

    // Alice's live incarnation, as anyone on the bus can see it.
    let alice = within(STALL, "Alice's liveliness token", async {
        loop {
            let sample = alive.recv_async().await.unwrap();
            if let Some((_, _, who, instance)) = RunKeys::parse_alive(sample.key_expr().as_str()) {
                if who.as_str() == "Alice" && sample.kind() == SampleKind::Put {
                    break instance;
                }
            }
        }
    })
    .await;
    within(STALL, "the run held in step 2", llm.until_held()).await;
    // Bob's process (or a buggy one) announcing Alice's departure and Alice's telemetry on its own keys.
    let departure = Departure { agent: name("Alice"), instance: alice, last_step: 1 };
    let telemetry = AgentState {
        agent: name("Alice"),
        step: 2,
        phase: AgentState::THINKING.into(),
        desires: None,
        usage: Vec::new(),
    };
    for _ in 0..3 {
        publish(&session, &keys.leave(&name("Bob")), &departure).await.unwrap();
        publish(&session, &keys.state(&name("Bob")), &telemetry).await.unwrap();
    }
    let gm_log = out.path().join(run).join("logs").join("gm.log");
    log_says(&gm_log, "ignoring a departure sent under another's key", STALL).await;
    log_says(&gm_log, "ignoring telemetry sent under another's key", STALL).await;
    llm.release();

    let output = finish(child).await;
    assert_clean(&output, out.path(), run);
    assert_eq!(essentials(&out.path().join(run).join("trace.jsonl")), expected, "the trace is undisturbed");
    let gm = log(out.path(), run, "gm");
    assert!(!gm.contains("a participant left the party"), "{gm}");
}

fn join_request(n: &str) -> JoinRequest {
    JoinRequest {
        name: name(n),
        instance: new_instance_id(),
        profile: NpcProfile { goal: "enjoy the party".into(), profile: format!("{n} is a guest."), backstory: vec![] },
    }
}

/// Asks the GM of a run whose model calls `llm` holds to admit `n`, then lets the run go on: without the
/// hold, a run on an instant double could finish before the request reaches its GM.
async fn join(session: &zenoh::Session, keys: &RunKeys, llm: &ScriptedLlm, n: &str) -> JoinReply {
    wait_for_gm(session, keys).await;
    let request = bus_schema::encode(&join_request(n));
    let reply = query_gm::<JoinReply>(session, keys, &keys.gm_join(), Some(request)).await;
    llm.release();
    reply.expect("the GM answers gm/join")
}

#[tokio::test(flavor = "multi_thread")]
async fn a_name_that_differs_only_in_case_is_refused() {
    let llm = ScriptedLlm::start();
    let run = "case";
    let Bus { out, endpoint, _router, session, keys } = bus(run).await;
    llm.hold();
    let child = run_cmd(&llm, out.path(), run, Some(&endpoint), &["--steps", "2", "--seed", SEED]).spawn().unwrap();

    let reply = join(&session, &keys, &llm, "alice").await;
    assert!(!reply.accepted, "{reply:?}");
    assert!(reply.reason.contains("only in case"), "{reply:?}");

    let output = finish(child).await;
    assert_clean(&output, out.path(), run);
    let trace = essentials(&out.path().join(run).join("trace.jsonl"));
    assert!(trace.keys().all(|(agent, _)| agent != "alice"), "no 'alice' took part: {trace:?}");
    assert_eq!(trace.len(), 6, "2 steps x 3 participants");
}

#[tokio::test(flavor = "multi_thread")]
async fn an_admitted_newcomer_that_never_comes_is_absent_after_the_grace_period() {
    let llm = ScriptedLlm::start();
    let run = "no-show";
    let Bus { out, endpoint, _router, session, keys } = bus(run).await;
    let extra = ["--steps", "3", "--seed", SEED, "--grace-ms", "300"];
    llm.hold();
    let child = run_cmd(&llm, out.path(), run, Some(&endpoint), &extra).spawn().unwrap();

    let reply = join(&session, &keys, &llm, "Dave").await;
    assert!(reply.accepted, "{reply:?}");
    let first = reply.first_step;

    let output = finish(child).await;
    assert_clean(&output, out.path(), run);
    let trace = essentials(&out.path().join(run).join("trace.jsonl"));
    let dave: Vec<_> = trace.iter().filter(|((agent, _), _)| agent == "Dave").collect();
    assert_eq!(dave.len() as u32, STEPS + 1 - first, "Dave has a record for every step from his first: {dave:?}");
    assert!(dave.iter().all(|(_, r)| r["absent"] == true), "Dave never came, so he is absent: {dave:?}");
}

/// TEST DOUBLE of Bob's process that answers every turn with a well-formed action `tweak` makes unusual.
async fn odd_bob(endpoint: &str, run: &str, tweak: impl Fn(&mut Action)) {
    let session = bus_schema::open_client(&[endpoint.to_owned()]).await.unwrap();
    let keys = RunKeys::new(RunId::new(run).unwrap());
    let bob = name("Bob");
    let turns = session.declare_subscriber(keys.turn(&bob)).await.unwrap();
    let instance = new_instance_id();
    let _token = session.liveliness().declare_token(keys.alive(Role::Agent, "Bob", &instance)).await.unwrap();
    loop {
        let turn: Turn = decode_sample(&turns.recv_async().await.unwrap()).unwrap();
        let mut action = Action {
            id: ActionId { run: keys.run().clone(), agent: bob.clone(), step: turn.step },
            instance: instance.clone(),
            text: if turn.closing { String::new() } else { "Bob tidies the buffet table".into() },
            settled: None,
            acted_on: None,
            usage: Vec::new(),
            reasoning: None,
        };
        tweak(&mut action);
        publish(&session, &keys.act(&bob), &action).await.unwrap();
        if turn.closing {
            break;
        }
    }
    let _ = session.close().await;
}

/// A hand-made 2-step party: the GM, Alice and Charlie as processes, Bob as `odd_bob(tweak)`. Returns the
/// party (its logs) and the trace, after checking that every process ended well.
async fn party_with_odd_bob(run: &str, tweak: impl Fn(&mut Action)) -> (HandMadeParty, Vec<Value>) {
    let llm = ScriptedLlm::start();
    let party = HandMadeParty::start(run, OUTDOOR, llm.url(), 5);
    let procs: Vec<KillOnDrop> =
        vec![party.gm("gm", 2, &[]), party.agent("Alice", "Alice", &[]), party.agent("Charlie", "Charlie", &[])];
    tokio::time::timeout(STALL, odd_bob(&party.endpoint, run, tweak)).await.expect("the run stalled");
    for (label, p) in ["gm", "Alice", "Charlie"].into_iter().zip(procs) {
        let status = test_support::procs::exit_within(p, STALL, &party.log(label)).await;
        let text = std::fs::read_to_string(party.log(label)).unwrap();
        assert!(status.success(), "{label} ended well: {text}");
        assert!(!text.contains("panicked"), "{text}");
    }
    let trace = party.trace();
    assert_eq!(trace.len(), 6, "2 steps x 3 participants");
    (party, trace)
}

fn bob(trace: &[Value]) -> Vec<&Value> {
    trace.iter().filter(|r| r["agent"] == "Bob").collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn an_oversized_action_is_truncated_and_the_log_says_so() {
    let long = format!("Bob hums {}", "la ".repeat(40_000));
    let (party, trace) = party_with_odd_bob("oversized", |a| {
        if !a.text.is_empty() {
            a.text = long.clone();
        }
    })
    .await;
    for r in bob(&trace) {
        let action = r["action"].as_str().unwrap();
        assert!(action.starts_with("Bob hums la la"), "{action:.80}");
        assert_eq!(action.chars().count(), bus_schema::limits::MAX_ACTION_CHARS, "truncated to the limit");
    }
    let gm = std::fs::read_to_string(party.log("gm")).unwrap();
    assert!(gm.contains("truncated to 1000"), "{gm}");
}

#[tokio::test(flavor = "multi_thread")]
async fn overflowing_usage_counters_saturate() {
    let huge = |purpose: &str| PurposeUsage {
        purpose: purpose.into(),
        calls: u64::MAX,
        prompt_tokens: u64::MAX,
        completion_tokens: u64::MAX,
        millis: u64::MAX,
        ..Default::default()
    };
    let (_party, trace) = party_with_odd_bob("overflow", |a| a.usage = vec![huge("npc-act"), huge("reflect")]).await;
    for r in bob(&trace) {
        assert_eq!(r["llm"]["calls"], serde_json::json!(u64::MAX), "the sum saturates: {}", r["llm"]);
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn nan_and_off_scale_desires_are_refused() {
    let unsound = DesireReport {
        readings: vec![DesireReading {
            dimension: "hunger".into(),
            value: 99,
            expected: f64::NAN,
            lower_is_better: true,
            description: "starving".into(),
        }],
        dissatisfaction: f64::NAN,
    };
    let (party, trace) = party_with_odd_bob("nan", |a| {
        a.settled = Some(unsound.clone());
        a.acted_on = Some(unsound.clone());
    })
    .await;
    for r in bob(&trace) {
        assert!(r.get("desires").is_none() && r.get("desires_before").is_none(), "no unsound desires kept: {r}");
        assert!(r.get("initial_desires").is_none(), "{r}");
    }
    let gm = std::fs::read_to_string(party.log("gm")).unwrap();
    assert!(gm.contains("desires refused"), "{gm}");
}

/// Every file under `dir` with its bytes.
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                out.insert(path.clone(), std::fs::read(&path).unwrap());
            }
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread")]
async fn a_resume_with_another_seed_scenario_or_length_is_refused_and_changes_nothing() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let run = "resumed";
    let first = finish(run_cmd(&llm, out.path(), run, None, &["--steps", "2", "--seed", "5"]).spawn().unwrap()).await;
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let run_dir = out.path().join(run);
    let before = files(&run_dir);

    let indoor = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/indoor-house.toml");
    for (extra, what) in [
        (vec!["--steps", "2", "--seed", "6"], "seed 5"),
        (vec!["--steps", "3", "--seed", "5"], "2 steps"),
        (vec!["--steps", "2"], "2 steps"), // no --seed: the journal's is taken, the scenario is checked next
    ] {
        let output = finish(run_cmd(&llm, out.path(), run, None, &extra).spawn().unwrap()).await;
        if extra.len() == 2 {
            // Same seed, steps and scenario: a resume of the finished run, which is allowed.
            assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert!(stderr.contains("seed 5"), "the journal's seed is taken: {stderr}");
            assert_eq!(files(&run_dir).get(&run_dir.join("trace.jsonl")), before.get(&run_dir.join("trace.jsonl")));
            continue;
        }
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{extra:?} was refused");
        assert!(stderr.contains(what), "{extra:?}: {stderr}");
        assert_eq!(files(&run_dir), before, "{extra:?} changed nothing in the run directory");
    }

    let mut other = tokio::process::Command::new(bin_dir().join("d2a"));
    other.arg("run").arg(&indoor).args(["--run-id", run, "--steps", "2", "--seed", "5", "--out"]).arg(out.path());
    other.args(["--llm", "openai", "--base-url", llm.url(), "--listen", &free_endpoint()]);
    let output = other.output().await.unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success() && stderr.contains("another scenario"), "{stderr}");
    let after = files(&run_dir);
    let changed: Vec<_> = after.keys().filter(|p| before.get(*p) != after.get(*p)).collect();
    // The allowed resume above rewrote meta.json and the logs; nothing else may differ.
    assert!(changed.iter().all(|p| p.ends_with("meta.json") || p.to_string_lossy().contains("/logs/")), "{changed:?}");
}

/// The same shape as any record, under a format version no build writes.
#[derive(serde::Serialize, serde::Deserialize)]
struct FromTheFuture(String);

impl journal::Record for FromTheFuture {
    const FORMAT: u16 = 99;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_gm_journal_with_a_record_of_an_unknown_version_is_refused_and_left_untouched() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let run = "versioned";
    let first = finish(run_cmd(&llm, out.path(), run, None, &["--steps", "1", "--seed", "5"]).spawn().unwrap()).await;
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let path = out.path().join(run).join("gm.journal");

    // What a later build would append: a record of format 99.
    let later = out.path().join("later.journal");
    let (mut j, _, _) = journal::Journal::<FromTheFuture>::open(&later).unwrap();
    j.append(&FromTheFuture("a later build's record".into())).unwrap();
    drop(j);
    let mut bytes = std::fs::read(&path).unwrap();
    bytes.extend(std::fs::read(&later).unwrap());
    std::fs::write(&path, &bytes).unwrap();

    let mut gm = std::process::Command::new(bin_dir().join("d2a-gm"));
    gm.args(["--connect", &free_endpoint(), "--run", run, "--steps", "1", "--seed", "5", "--scenario", OUTDOOR]);
    gm.args(["--llm", "openai", "--base-url", llm.url(), "--out"]).arg(out.path());
    let output = gm.output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "the GM refuses the journal: {stderr}");
    assert!(stderr.contains("format 99") && stderr.contains("format 3"), "{stderr}");
    assert_eq!(std::fs::read(&path).unwrap(), bytes, "the journal is byte-identical");
}

/// TEST DOUBLE of a stale or buggy process serving the GM's `gm/status`: it says the run is finished.
async fn rogue_status(session: zenoh::Session, keys: RunKeys) {
    let queryable = session.declare_queryable(keys.gm_status()).await.unwrap();
    while let Ok(query) = queryable.recv_async().await {
        let reply = bus_schema::StatusReply {
            step: STEPS,
            total_steps: STEPS,
            finished: true,
            members: Vec::new(),
            gm: bus_schema::InstanceId::new("not-the-gm").unwrap(),
        };
        let _ = query
            .reply(keys.gm_status(), bus_schema::encode(&reply))
            .encoding(<bus_schema::StatusReply as bus_schema::WireMessage>::encoding())
            .await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_forged_end_of_run_and_a_rogue_status_are_ignored_and_the_trace_is_undisturbed() {
    let llm = ScriptedLlm::start();
    let expected = reference(&llm, "calm-end").await;

    let run = "forged-end";
    let Bus { out, endpoint, _router, session, keys } = bus(run).await;
    let rogue = tokio::spawn(rogue_status(session.clone(), keys.clone()));
    // The double holds every call from the GM's first resolution on: Alice has answered step 1 and reads
    // her events while she waits, and cannot leave before the forgery reaches her (on an instant double
    // she once could).
    llm.hold_from("resolve");
    let child = run_cmd(&llm, out.path(), run, Some(&endpoint), &["--steps", "3", "--seed", SEED]).spawn().unwrap();
    within(STALL, "the GM resolving step 1", llm.until_held()).await;

    // "The run is finished", from someone who is not the GM.
    let forged = StepEvents {
        step: 1,
        total_steps: STEPS,
        start: "09:00 AM".into(),
        end: "09:20 AM".into(),
        entries: Vec::new(),
        finished: true,
    };
    for _ in 0..3 {
        publish(&session, &keys.event(), &forged).await.unwrap();
    }
    let alice_log = out.path().join(run).join("logs").join("Alice.log");
    log_says(&alice_log, "ignoring an end of run the live GM does not confirm", STALL).await;
    log_says(&alice_log, "ignoring a reply from a process that is not the live GM", STALL).await;
    llm.release();

    let output = finish(child).await;
    rogue.abort();
    assert_clean(&output, out.path(), run);
    assert_eq!(essentials(&out.path().join(run).join("trace.jsonl")), expected, "the trace is undisturbed");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_gm_itself_refuses_a_journal_of_another_seed_and_leaves_it_untouched() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let run = "gm-seed";
    let first = finish(run_cmd(&llm, out.path(), run, None, &["--steps", "1", "--seed", "5"]).spawn().unwrap()).await;
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    let before = files(&out.path().join(run));

    // Started by hand, past the launcher's check.
    let mut gm = std::process::Command::new(bin_dir().join("d2a-gm"));
    gm.args(["--connect", &free_endpoint(), "--run", run, "--steps", "1", "--seed", "6", "--scenario", OUTDOOR]);
    gm.args(["--llm", "openai", "--base-url", llm.url(), "--out"]).arg(out.path());
    let output = gm.output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success() && stderr.contains("seed 5, but --seed is 6"), "{stderr}");
    assert_eq!(files(&out.path().join(run)), before, "the run directory is byte-identical");
}

#[tokio::test(flavor = "multi_thread")]
async fn an_oversized_join_request_is_refused() {
    let llm = ScriptedLlm::start();
    let run = "big-join";
    let Bus { out, endpoint, _router, session, keys } = bus(run).await;
    // Held as in `join`: on an instant double the run could end before the request reaches its GM.
    llm.hold();
    let child = run_cmd(&llm, out.path(), run, Some(&endpoint), &["--steps", "2", "--seed", SEED]).spawn().unwrap();

    wait_for_gm(&session, &keys).await;
    let mut request = join_request("Dave");
    request.profile.profile = "Dave talks a lot. ".repeat(1_000);
    let reply = query_gm::<JoinReply>(&session, &keys, &keys.gm_join(), Some(bus_schema::encode(&request))).await;
    llm.release();
    let reply = reply.expect("the GM answers gm/join");
    assert!(!reply.accepted && reply.reason.contains("over the limits"), "{reply:?}");

    let output = finish(child).await;
    assert_clean(&output, out.path(), run);
    assert_eq!(essentials(&out.path().join(run).join("trace.jsonl")).len(), 6, "2 steps x 3 participants");
}

/// Reads `d2a run`'s stderr line by line, keeping every line, until one contains `needle`.
async fn read_until(
    lines: &mut tokio::io::Lines<tokio::io::BufReader<tokio::process::ChildStderr>>,
    seen: &mut Vec<String>,
    needle: &str,
) {
    loop {
        let line = tokio::time::timeout(STALL, lines.next_line())
            .await
            .unwrap_or_else(|_| panic!("the run stalled before {needle:?}"))
            .unwrap()
            .unwrap_or_else(|| panic!("d2a run ended before {needle:?}:\n{}", seen.join("\n")));
        seen.push(line.clone());
        if line.contains(needle) {
            return;
        }
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_forged_end_of_run_does_not_make_the_launcher_take_the_run_for_finished() {
    use tokio::io::AsyncBufReadExt;
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(50));
    let run = "forged-end-launcher";
    let Bus { out, endpoint, _router, session, keys } = bus(run).await;
    let events = session.declare_subscriber(keys.event()).await.unwrap();
    let args = ["--steps", "5", "--seed", SEED, "--restart", "always", "--restart-backoff-ms", "1"];
    let mut child = run_cmd(&llm, out.path(), run, Some(&endpoint), &args).spawn().unwrap();
    let mut lines = tokio::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let mut seen = Vec::new();

    let first = within(STALL, "step 1's events", async {
        loop {
            let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
            if ev.step == 1 && !ev.finished {
                break ev;
            }
        }
    })
    .await;
    // "The run is finished", from someone who is not the GM.
    let forged = StepEvents { finished: true, ..first };
    for _ in 0..3 {
        publish(&session, &keys.event(), &forged).await.unwrap();
    }
    // The launcher's tap gets samples in the order the router forwards them: once it tells of step 3,
    // which the GM began after the forgery went out, it has read the forged events.
    read_until(&mut lines, &mut seen, "step 3/5 begins").await;

    // Alice leaves cleanly in the middle of the run. Were the run finished she would stay down; it is not,
    // and `--restart always` brings her back.
    let meta: Value = serde_json::from_slice(&std::fs::read(out.path().join(run).join("meta.json")).unwrap()).unwrap();
    let alice = meta["processes"]["Alice"].as_i64().unwrap() as libc::pid_t;
    // SAFETY: kill(2) on a grandchild this test started through `d2a run`, with a valid signal number.
    assert_eq!(unsafe { libc::kill(alice, libc::SIGTERM) }, 0);

    within(STALL, "the end of d2a run's output", async {
        while let Ok(Some(line)) = lines.next_line().await {
            seen.push(line);
        }
    })
    .await;
    let output = finish(child).await;
    let stderr = seen.join("\n");
    assert!(output.status.success(), "the run completed: {stderr}");
    let meta: Value = serde_json::from_slice(&std::fs::read(out.path().join(run).join("meta.json")).unwrap()).unwrap();
    let restarted: Vec<&Value> = meta["restarts"].as_array().unwrap().iter().collect();
    assert!(
        restarted.iter().any(|r| r["participant"] == "Alice"),
        "Alice's clean exit before the real end was restarted: {meta}\n{stderr}"
    );
}
