//! `--secure` runs: the router admits only the run's credentials and lets each do only what its role needs.
//! The hostile client is a zenoh session in this test, opened with credentials taken from the run directory
//! (as a process on the operator's host that read Bob's or a tap's file would); the same forgeries that the
//! protocol checks catch without `--secure` (tests/hazards.rs) never reach anyone here.

use bus_schema::{
    decode_sample, publish, Action, ActionId, ClientSecurity, Departure, HistoryReply, InstanceId, ParticipantName,
    RunId, RunKeys, StepEvents, Turn,
};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};
use test_support::party::OUTDOOR;
use test_support::procs::{bin_dir, free_endpoint, within};
use test_support::scripted_llm::ScriptedLlm;
use test_support::trace::essentials;

const SEED: &str = "31";
/// Only a guard against a stalled run; never reached when things work.
const STALL: Duration = Duration::from_secs(300);

fn name(n: &str) -> ParticipantName {
    ParticipantName::new(n).unwrap()
}

fn run_cmd(llm: &ScriptedLlm, out: &Path, run: &str, extra: &[&str]) -> tokio::process::Command {
    run_scenario(Path::new(OUTDOOR), llm, out, run, extra)
}

fn run_scenario(scenario: &Path, llm: &ScriptedLlm, out: &Path, run: &str, extra: &[&str]) -> tokio::process::Command {
    let mut cmd = tokio::process::Command::new(bin_dir().join("d2a"));
    cmd.arg("run").arg(scenario).args(["--run-id", run, "--out"]).arg(out);
    cmd.args(["--llm", "openai", "--base-url", llm.url(), "--model", "scripted", "--seed", SEED]);
    if !extra.contains(&"--steps") {
        cmd.args(["--steps", "3"]);
    }
    cmd.args(extra);
    cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).kill_on_drop(true);
    cmd
}

async fn finish(child: tokio::process::Child) -> Output {
    match tokio::time::timeout(STALL, child.wait_with_output()).await {
        Ok(output) => output.unwrap(),
        Err(_) => panic!("the run stalled"),
    }
}

/// An undisturbed run of the same seed, without `--secure`: the trace a disturbed secure run must equal.
async fn reference(llm: &ScriptedLlm, run: &str) -> BTreeMap<(String, u64), Value> {
    let out = tempfile::tempdir().unwrap();
    let output = finish(run_cmd(llm, out.path(), run, &["--listen", &free_endpoint()]).spawn().unwrap()).await;
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    essentials(&out.path().join(run).join("trace.jsonl"))
}

/// The run completed, nothing was restarted, nothing panicked, and no process logged a forgery it had to
/// ignore: none reached it.
fn assert_clean_and_unreached(output: &Output, out: &Path, run: &str) {
    assert!(output.status.success(), "the run completed: {}", String::from_utf8_lossy(&output.stderr));
    let meta: Value = serde_json::from_slice(&std::fs::read(out.join(run).join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["restarts"], serde_json::json!([]), "no process crashed or was restarted");
    assert_eq!(meta["secure"], true);
    for log in std::fs::read_dir(out.join(run).join("logs")).unwrap() {
        let path = log.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(!text.contains("panicked"), "{}: {text}", path.display());
        for forged in ["ignoring", "not the live GM", "another's key", "does not belong", "left the party"] {
            assert!(!text.contains(forged), "a forgery reached {}: {text}", path.display());
        }
    }
}

/// Waits (with a deadline) for the run's credentials to be issued; returns the secrets directory. A run that
/// ends first fails the test with its output.
async fn secrets(out: &Path, run: &str, party: &mut tokio::process::Child) -> PathBuf {
    let dir = out.join(run).join("secrets");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !dir.join("roster.json").exists() {
        assert!(Instant::now() < deadline, "no credentials were issued in {}", dir.display());
        if let Some(status) = party.try_wait().unwrap() {
            let mut stderr = String::new();
            use tokio::io::AsyncReadExt;
            party.stderr.take().unwrap().read_to_string(&mut stderr).await.unwrap();
            panic!("d2a run ended ({status}) before issuing credentials: {stderr}");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    dir
}

fn with(credentials: Option<PathBuf>) -> ClientSecurity {
    ClientSecurity { credentials }
}

/// A session that gives up after a few seconds instead of waiting for the router forever.
async fn open_once(endpoint: &str, security: &ClientSecurity) -> Result<zenoh::Session, String> {
    let mut config = bus_schema::client_config(&[endpoint.to_owned()], security).map_err(|e| e.to_string())?;
    config.insert_json5("connect/timeout_ms", "3000").unwrap();
    config.insert_json5("connect/exit_on_failure", "true").unwrap();
    zenoh::open(config).await.map_err(|e| e.to_string())
}

/// A session with `credentials`, once the router (which `d2a run` opens after issuing them) answers.
async fn open_as(endpoint: &str, credentials: &Path) -> zenoh::Session {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        match open_once(endpoint, &with(Some(credentials.to_owned()))).await {
            Ok(s) => return s,
            Err(e) => assert!(Instant::now() < deadline, "no session with {}: {e}", credentials.display()),
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// TEST DOUBLE of a hostile process holding Bob's credential: holds a GM's liveliness token and Alice's
/// (so that its GM would count as live, and a forged Alice as present), and serves the GM's queryables,
/// answering as that GM. Counts the queries that reach it.
async fn rogue_gm(session: zenoh::Session, keys: RunKeys, reached: tokio::sync::mpsc::UnboundedSender<String>) {
    let not_the_gm = InstanceId::new("not-the-gm").unwrap();
    let forged = InstanceId::new("forged").unwrap();
    let _gm = session.liveliness().declare_token(keys.alive(bus_schema::Role::Gm, "gm", &not_the_gm)).await.unwrap();
    let _alice =
        session.liveliness().declare_token(keys.alive(bus_schema::Role::Agent, "Alice", &forged)).await.unwrap();
    let queryable = session.declare_queryable(keys.all().replace("**", "gm/**")).await.unwrap();
    while let Ok(query) = queryable.recv_async().await {
        let _ = reached.send(query.key_expr().to_string());
        let reply = HistoryReply {
            agent: name("Alice"),
            entries: Vec::new(),
            last_state: None,
            gm: InstanceId::new("not-the-gm").unwrap(),
        };
        let _ = query
            .reply(query.key_expr().clone(), bus_schema::encode(&reply))
            .encoding(<HistoryReply as bus_schema::WireMessage>::encoding())
            .await;
    }
}

/// What the hostile client saw and did.
#[derive(Default)]
struct Observed {
    bob_steps: std::collections::BTreeSet<u32>,
    forged_events: usize,
    history_from: Vec<String>,
}

type Samples = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// On one of Bob's turns: Alice's action, Alice's departure, a turn for Alice, and an end of run for each
/// event seen so far, all published with Bob's credential. A blocked put still returns Ok: the router drops
/// it silently.
async fn forge(
    bob: &zenoh::Session,
    keys: &RunKeys,
    turn: &Turn,
    events: &Samples,
    observed: &std::sync::Mutex<Observed>,
) {
    let as_alice = Action {
        id: ActionId { run: keys.run().clone(), agent: name("Alice"), step: turn.step },
        instance: InstanceId::new("forged").unwrap(),
        text: "Alice leaves the party forever.".into(),
        settled: None,
        acted_on: None,
        usage: Vec::new(),
        reasoning: None,
    };
    let departure = Departure { agent: name("Alice"), instance: InstanceId::new("forged").unwrap(), last_step: 0 };
    let forged_turn = Turn { perceptions: vec!["[09:00 AM] A forged turn.".into()], ..turn.clone() };
    publish(bob, &keys.act(&name("Alice")), &as_alice).await.unwrap();
    publish(bob, &keys.leave(&name("Alice")), &departure).await.unwrap();
    publish(bob, &keys.turn(&name("Alice")), &forged_turn).await.unwrap();
    // Drained first: this session hears its own forgeries on `event` too.
    let mut seen = Vec::new();
    while let Ok(Some(sample)) = events.try_recv() {
        let ev: StepEvents = decode_sample(&sample).unwrap();
        if !ev.finished {
            seen.push(ev);
        }
    }
    for ev in seen {
        publish(bob, &keys.event(), &StepEvents { finished: true, ..ev }).await.unwrap();
        observed.lock().unwrap().forged_events += 1;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn without_credentials_no_session_and_with_bobs_nothing_of_alices_and_the_trace_is_undisturbed() {
    // Slow enough answers that the hostile sessions are in place while the party runs.
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(200));
    let expected = reference(&llm, "calm-secure").await;

    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let run = "secure-bob";
    // Every model call waits until the hostile sessions are in place and the refusals were tried: the run
    // cannot get past its first turns meanwhile, so Bob's later turns reach the hostile subscriber for
    // certain, and the refusals meet a running router.
    llm.hold();
    let mut child = run_cmd(&llm, out.path(), run, &["--secure", "--listen", &endpoint]).spawn().unwrap();
    let dir = secrets(out.path(), run, &mut child).await;
    let bob_file = dir.join("agent.Bob.cred");
    let keys = RunKeys::new(RunId::new(run).unwrap());

    // Bob's credential opens a session (so the router is up) ...
    let bob = open_as(&endpoint, &bob_file).await;
    let bob_turns = bob.declare_subscriber(keys.turn(&name("Bob"))).await.unwrap();
    let events = bob.declare_subscriber(keys.event()).await.unwrap();
    // ... while no credential, a wrong password and an unknown user do not (tried while the party runs).
    let (wrong, unknown) = (out.path().join("wrong.cred"), out.path().join("unknown.cred"));
    bus_schema::credentials::write_secret(&wrong, "agent.Bob:not-the-password").unwrap();
    bus_schema::credentials::write_secret(&unknown, "agent.Mallory:whatever").unwrap();
    let refusals = {
        let endpoint = endpoint.clone();
        tokio::spawn(async move {
            let (none, wrong, unknown) = (with(None), with(Some(wrong)), with(Some(unknown)));
            let (none, wrong, unknown) = tokio::join!(
                open_once(&endpoint, &none),
                open_once(&endpoint, &wrong),
                open_once(&endpoint, &unknown),
            );
            [
                ("no credential", none.is_err()),
                ("a wrong password", wrong.is_err()),
                ("an unknown user", unknown.is_err()),
            ]
        })
    };

    // An eavesdropper with Bob's credential (its own session: a session hears its own puts locally).
    let eavesdropper = open_as(&endpoint, &bob_file).await;
    let alice_turns = eavesdropper.declare_subscriber(keys.turn(&name("Alice"))).await.unwrap();
    let all_acts = eavesdropper.declare_subscriber(keys.act_all()).await.unwrap();
    // A second process with Bob's credential serves gm/**; a third asks gm/history/Bob.
    let rogue_session = open_as(&endpoint, &bob_file).await;
    let (reached_tx, mut reached) = tokio::sync::mpsc::unbounded_channel();
    let rogue = tokio::spawn(rogue_gm(rogue_session, keys.clone(), reached_tx));

    // On each of Bob's turns, act as Alice, depart as Alice, hand Alice a turn and announce the end of the run.
    let asker = open_as(&endpoint, &bob_file).await;
    let observed = std::sync::Arc::new(std::sync::Mutex::new(Observed::default()));
    let hostile = {
        let (observed, keys) = (observed.clone(), keys.clone());
        tokio::spawn(async move {
            loop {
                let Ok(sample) = bob_turns.recv_async().await else { break };
                let turn: Turn = decode_sample(&sample).unwrap();
                if turn.closing {
                    break;
                }
                if !observed.lock().unwrap().bob_steps.insert(turn.step) {
                    continue; // a re-sent turn
                }
                forge(&bob, &keys, &turn, &events, &observed).await;
                // The GM's real history of Bob answers; the rogue's queryable is never reached.
                let replies = asker
                    .get(keys.gm_history(&name("Bob")))
                    .target(zenoh::query::QueryTarget::All)
                    .consolidation(zenoh::query::ConsolidationMode::None)
                    .timeout(Duration::from_secs(3))
                    .await
                    .unwrap();
                while let Ok(reply) = replies.recv_async().await {
                    if let Ok(sample) = reply.result() {
                        let gm = bus_schema::decode::<HistoryReply>(&sample.payload().to_bytes()).unwrap().gm;
                        observed.lock().unwrap().history_from.push(gm.to_string());
                    }
                }
                if turn.step == turn.total_steps {
                    break;
                }
            }
        })
    };

    for (what, refused) in within(STALL, "the refused sessions", refusals).await.unwrap() {
        assert!(refused, "a session with {what} was opened");
    }
    llm.release();

    let output = finish(child).await;
    rogue.abort();
    // It ends after the last step's turn (queued for it even if the run ended meanwhile).
    within(STALL, "the hostile client's end", hostile).await.unwrap();
    let observed = observed.lock().unwrap();
    // Step 1's turn may have gone out before the subscriber was in place; the later ones came after the hold.
    assert!(
        observed.bob_steps.is_superset(&[2, 3].into()),
        "Bob's credential reads Bob's turns: {:?}",
        observed.bob_steps
    );
    assert!(observed.forged_events > 0, "Bob's credential reads the events (and forged an end of run)");
    assert!(!observed.history_from.is_empty(), "the GM answers Bob's own history");
    assert!(!observed.history_from.iter().any(|gm| gm == "not-the-gm"), "the rogue answered gm/history");
    assert!(alice_turns.try_recv().unwrap().is_none(), "Bob's credential cannot read Alice's turns");
    assert!(all_acts.try_recv().unwrap().is_none(), "Bob's credential cannot read the actions");
    assert!(reached.try_recv().is_err(), "no query reached the rogue queryable");
    assert_clean_and_unreached(&output, out.path(), run);
    let gm_log = std::fs::read_to_string(out.path().join(run).join("logs").join("gm.log")).unwrap();
    assert!(!gm_log.contains("forged"), "the GM saw the forged Alice's token: {gm_log}");
    assert_eq!(essentials(&out.path().join(run).join("trace.jsonl")), expected, "the trace is undisturbed");
}

/// Waits (with a deadline) for `d2a run` to write the run's meta.json (after it started the processes).
async fn meta(out: &Path, run: &str) {
    let path = out.join(run).join("meta.json");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !path.exists() {
        assert!(Instant::now() < deadline, "no {}", path.display());
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_tap_reads_but_cannot_publish() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(200));
    let expected = reference(&llm, "calm-tap").await;

    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let run = "secure-tap";
    let mut child = run_cmd(&llm, out.path(), run, &["--secure", "--listen", &endpoint]).spawn().unwrap();
    let dir = secrets(out.path(), run, &mut child).await;
    let keys = RunKeys::new(RunId::new(run).unwrap());
    meta(out.path(), run).await;

    // `d2a tap --run-dir` of a secure run takes the tap credential from the run's secrets. Its log at debug
    // level, and at trace (zenoh's too), must not hold the password: zenoh prints its whole configuration there.
    let tap_at = |level: &str| {
        let mut tap = tokio::process::Command::new(bin_dir().join("d2a"));
        tap.arg("tap").arg("--run-dir").arg(out.path().join(run)).args(["--until-finished", "event"]);
        tap.env("RUST_LOG", level);
        tap.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).kill_on_drop(true);
        tap.spawn().unwrap()
    };
    // Read from the start (a trace log soon fills a pipe nobody drains, and stalls its writer).
    let (tap, tap_trace) = (tokio::spawn(finish(tap_at("debug"))), tokio::spawn(finish(tap_at("trace"))));
    // Without a credential, a tap never reaches the secure router.
    let mut bare = tokio::process::Command::new(bin_dir().join("d2a"));
    bare.args(["tap", "--connect", &endpoint, "--run", run, "--wait-secs", "3", "event"]);
    bare.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).kill_on_drop(true);
    let bare = bare.spawn().unwrap();

    // A session with the tap credential hears the events, and publishes an end of run and Alice's action.
    let reader = open_as(&endpoint, &dir.join("tap.cred")).await;
    let events = reader.declare_subscriber(keys.event()).await.unwrap();
    let first: StepEvents =
        within(STALL, "the first step's events", async { decode_sample(&events.recv_async().await.unwrap()).unwrap() })
            .await;
    assert!(!first.finished);
    let as_alice = Action {
        id: ActionId { run: keys.run().clone(), agent: name("Alice"), step: first.step + 1 },
        instance: InstanceId::new("forged").unwrap(),
        text: "Alice leaves the party forever.".into(),
        settled: None,
        acted_on: None,
        usage: Vec::new(),
        reasoning: None,
    };
    publish(&reader, &keys.event(), &StepEvents { finished: true, ..first }).await.unwrap();
    publish(&reader, &keys.act(&name("Alice")), &as_alice).await.unwrap();

    let output = finish(child).await;
    let tapped = tap.await.unwrap();
    let stdout = String::from_utf8_lossy(&tapped.stdout);
    assert!(tapped.status.success(), "{}", String::from_utf8_lossy(&tapped.stderr));
    let lines: Vec<Value> = stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(lines.iter().any(|l| l["message"]["finished"] == true), "the tap read the end of the run: {stdout}");
    let credential = std::fs::read_to_string(dir.join("tap.cred")).unwrap();
    let (_, password) = credential.trim().split_once(':').expect("USER:PASSWORD");
    let log = String::from_utf8_lossy(&tapped.stderr);
    assert!(log.contains("DEBUG"), "the tap logged at debug level");
    assert!(!log.contains(password), "the tap's debug log holds its password");
    let traced = tap_trace.await.unwrap();
    assert!(traced.status.success(), "{}", String::from_utf8_lossy(&traced.stderr));
    let log = String::from_utf8_lossy(&traced.stderr);
    assert!(log.contains("TRACE"), "the second tap logged at trace level");
    assert!(!log.contains(password), "the tap's trace log holds its password");
    assert!(lines.len() >= 3, "the tap read every step's events: {stdout}");
    let refused = finish(bare).await;
    assert!(!refused.status.success(), "a tap without a credential reached the secure router");
    assert!(String::from_utf8_lossy(&refused.stderr).contains("no router at"));
    assert_clean_and_unreached(&output, out.path(), run);
    assert_eq!(essentials(&out.path().join(run).join("trace.jsonl")), expected, "the trace is undisturbed");
}

/// A certificate authority and one certificate for 127.0.0.1 signed by it, made with the openssl commands
/// of the README (`ca.pem`, `router.pem`, `router.key` in `dir`).
fn certificates(dir: &Path) {
    let openssl = |args: &[&str]| {
        let out = std::process::Command::new("openssl").args(args).current_dir(dir).output().expect("openssl runs");
        assert!(out.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    };
    std::fs::write(dir.join("router.ext"), "subjectAltName=IP:127.0.0.1,DNS:localhost\n").unwrap();
    openssl(
        &["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem"]
            .into_iter()
            .chain(["-days", "30", "-subj", "/CN=d2a-party-ca"])
            .collect::<Vec<_>>(),
    );
    openssl(
        &["req", "-newkey", "rsa:2048", "-nodes", "-keyout", "router.key", "-out", "router.csr"]
            .into_iter()
            .chain(["-subj", "/CN=d2a-router"])
            .collect::<Vec<_>>(),
    );
    openssl(&[
        "x509",
        "-req",
        "-in",
        "router.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "router.pem",
        "-days",
        "30",
        "-sha256",
        "-extfile",
        "router.ext",
    ]);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_newcomer_behind_a_second_router_linked_over_mutual_tls_joins_and_the_run_completes() {
    // Slow enough answers that Dave enters while steps remain.
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(200));
    let out = tempfile::tempdir().unwrap();
    let certs = tempfile::tempdir().unwrap();
    certificates(certs.path());
    let cert = |f: &str| certs.path().join(f).display().to_string();
    let tls = ["--tls-ca", &cert("ca.pem"), "--tls-cert", &cert("router.pem"), "--tls-key", &cert("router.key")];
    let (endpoint_a, endpoint_b, tls_a) = (free_endpoint(), free_endpoint(), free_endpoint().replace("tcp/", "tls/"));
    assert!(endpoint_a != endpoint_b && endpoint_b != tls_a.replace("tls/", "tcp/"), "three distinct ports");
    let run = "secure-tls";
    let run_dir = out.path().join(run);

    // Host A: the party, its router also listening for routers over TLS.
    let mut args = vec!["--secure", "--listen", &endpoint_a, "--tls-listen", &tls_a, "--steps", "5"];
    args.extend(tls);
    let mut party = run_cmd(&llm, out.path(), run, &args).spawn().unwrap();
    let dir = secrets(out.path(), run, &mut party).await;
    meta(out.path(), run).await;
    let keys = RunKeys::new(RunId::new(run).unwrap());
    let watcher = open_as(&endpoint_a, &dir.join("tap.cred")).await;
    let events = watcher.declare_subscriber(keys.event()).await.unwrap();

    // The operator issues Dave's credential; host B's router (opened after, so it knows Dave) links to A's.
    let added = tokio::process::Command::new(bin_dir().join("d2a"))
        .args(["credentials", "add", "Dave", "--run-dir"])
        .arg(&run_dir)
        .output()
        .await
        .unwrap();
    assert!(added.status.success(), "{}", String::from_utf8_lossy(&added.stderr));
    let dave_file = PathBuf::from(String::from_utf8_lossy(&added.stdout).trim());
    assert_eq!(dave_file, dir.join("agent.Dave.cred"));
    let mut router_b = tokio::process::Command::new(bin_dir().join("d2a"));
    router_b.args(["router", "--secure", "--listen", &endpoint_b, "--connect", &tls_a, "--run-dir"]).arg(&run_dir);
    router_b.args(tls).stderr(std::fs::File::create(out.path().join("router-b.log")).unwrap()).kill_on_drop(true);
    let _router_b = router_b.spawn().unwrap();
    // Through B, with Dave's credential, the GM's liveliness token shows: the routers are linked.
    let through_b = open_as(&endpoint_b, &dave_file).await;
    let deadline = Instant::now() + Duration::from_secs(60);
    while bus_schema::live_gm_instances(&through_b, &keys).await.unwrap().is_empty() {
        let log = std::fs::read_to_string(out.path().join("router-b.log")).unwrap_or_default();
        assert!(Instant::now() < deadline, "router B never reached the GM: {log}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let _ = through_b.close().await;

    // On host B, Dave joins through B's router once step 1 is resolved, while the run is held in step 2
    // (until he is admitted): steps remain for him however fast the run goes.
    within(STALL, "step 1's events", async {
        loop {
            let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
            if ev.step == 1 {
                llm.hold();
                break;
            }
        }
    })
    .await;
    let mut join = tokio::process::Command::new(bin_dir().join("d2a"));
    join.arg("join").arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/npcs/dave.toml"));
    join.args(["--connect", &endpoint_b, "--credentials"]).arg(&dave_file).args(["--run", run]);
    join.args(["--llm", "openai", "--base-url", llm.url(), "--model", "scripted", "--cache-dir"]);
    join.arg(out.path().join("cache")).stderr(std::fs::File::create(out.path().join("join.log")).unwrap());
    let _join = join.kill_on_drop(true).spawn().unwrap();
    test_support::procs::log_says(&out.path().join("join.log"), "admitted to the party", STALL).await;
    llm.release();

    let output = finish(party).await;
    assert!(output.status.success(), "the run completed: {}", String::from_utf8_lossy(&output.stderr));
    let trace = std::fs::read_to_string(run_dir.join("trace.jsonl")).unwrap();
    let dave: Vec<Value> =
        trace.lines().map(|l| serde_json::from_str::<Value>(l).unwrap()).filter(|r| r["agent"] == "Dave").collect();
    let join_log = std::fs::read_to_string(out.path().join("join.log")).unwrap();
    assert!(!dave.is_empty(), "Dave, behind router B, took part: {join_log}");
    assert!(dave.iter().all(|r| !r["action"].as_str().unwrap().is_empty() && r["absent"] != true), "{dave:?}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_scenario_that_requires_secure_runs_secure_without_the_flag() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let scenario = out.path().join("secure-party.toml");
    let text = std::fs::read_to_string(OUTDOOR).unwrap();
    std::fs::write(&scenario, format!("secure = true\n{text}")).unwrap();
    let validated = std::process::Command::new(bin_dir().join("d2a")).arg("validate").arg(&scenario).output().unwrap();
    assert!(String::from_utf8_lossy(&validated.stdout).contains("requires --secure"), "{validated:?}");
    std::fs::write(out.path().join("bad.toml"), format!("secure = \"yes\"\n{text}")).unwrap();
    let refused = std::process::Command::new(bin_dir().join("d2a"))
        .arg("validate")
        .arg(out.path().join("bad.toml"))
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("key `secure`"), "{refused:?}");

    let run = "required";
    let party = run_scenario(&scenario, &llm, out.path(), run, &["--listen", &free_endpoint()]).spawn().unwrap();
    let output = finish(party).await;
    assert!(String::from_utf8_lossy(&output.stderr).contains("requires --secure; the run is secure"));
    assert_clean_and_unreached(&output, out.path(), run);
    assert!(out.path().join(run).join("secrets").join("agent.Alice.cred").exists());
}
