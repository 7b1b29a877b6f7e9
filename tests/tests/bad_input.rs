//! Garbage on the bus during a live run: wrong encodings, random bytes, a wrong schema version, an
//! impersonating action. Every participant ignores it with a warning and the run completes. And unusable
//! answers from the model (over real HTTP): the GM's resolution falls back rather than stopping the run.

use bus_schema::{encode, Action, ActionId, InstanceId, ParticipantName, RunId, RunKeys, WireMessage};
use test_support::procs::{free_endpoint, start_router};
use test_support::scripted_llm::{Fault, ScriptedLlm};

#[tokio::test(flavor = "multi_thread")]
async fn garbage_on_every_key_is_ignored_and_the_run_completes() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let router = start_router(&endpoint);
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let run = RunId::new("garbage").unwrap();
    let keys = RunKeys::new(run.clone());
    let alice = ParticipantName::new("Alice").unwrap();

    let mut child = tokio::process::Command::new(test_support::procs::bin_dir().join("d2a"))
        .arg("run")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml"))
        .args(["--steps", "2", "--seed", "1", "--run-id", "garbage", "--out"])
        .arg(out.path())
        .args(["--llm", "openai", "--base-url", llm.url(), "--connect", &endpoint])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();

    // Bob claiming to be Alice, a wrong schema version, bytes that are nothing, a type mix-up.
    let forged = Action {
        id: ActionId { run: run.clone(), agent: alice.clone(), step: 1 },
        instance: InstanceId::new("forger").unwrap(),
        text: "Alice leaves the party".into(),
        settled: None,
        acted_on: None,
        usage: vec![],
        reasoning: None,
    };
    let mut wrong_version = encode(&forged);
    wrong_version[0] = 9;
    let nonsense_turn = bus_schema::Turn {
        step: 0,
        total_steps: 2,
        start: String::new(),
        end: String::new(),
        step_minutes: 0,
        closing: false,
        last_outcome: None,
        perceptions: vec![],
        roster: vec![],
    };
    let garbage: Vec<(String, Vec<u8>, String)> = vec![
        (keys.turn(&alice), encode(&nonsense_turn), bus_schema::Turn::encoding()),
        (keys.act(&ParticipantName::new("Bob").unwrap()), encode(&forged), Action::encoding()),
        (keys.act(&alice), wrong_version, Action::encoding()),
        (keys.act(&alice), vec![0xff; 64], Action::encoding()),
        (keys.turn(&alice), b"not a turn".to_vec(), "text/plain".into()),
        (keys.turn(&alice), encode(&forged), bus_schema::Turn::encoding()),
        (keys.event(), vec![1, 2, 3], bus_schema::StepEvents::encoding()),
        (keys.leave(&alice), vec![0xff; 16], bus_schema::Departure::encoding()),
        // A departure in Bob's name from an incarnation that is not the live one: refused.
        (
            keys.leave(&ParticipantName::new("Bob").unwrap()),
            encode(&bus_schema::Departure {
                agent: ParticipantName::new("Bob").unwrap(),
                instance: bus_schema::InstanceId::new("forged").unwrap(),
                last_step: 0,
            }),
            bus_schema::Departure::encoding(),
        ),
    ];
    // A join request that is not one gets a refusal that says why (asked once the GM is up).
    let gm_up =
        session.liveliness().declare_subscriber(keys.alive_role(bus_schema::Role::Gm)).history(true).await.unwrap();
    gm_up.recv_async().await.unwrap();
    let replies = session.get(keys.gm_join()).payload(vec![7u8; 40]).await.unwrap();
    let reply = replies.recv_async().await.expect("the GM answers gm/join");
    let refusal: bus_schema::JoinReply =
        bus_schema::decode(&reply.result().expect("a join reply").payload().to_bytes()).unwrap();
    assert!(!refusal.accepted && refusal.reason.contains("unreadable join request"), "{refusal:?}");

    // Keep injecting (a bounded number of rounds) while the run goes on.
    let mut rounds = 0;
    let status = loop {
        for (key, bytes, encoding) in &garbage {
            session.put(key, bytes.clone()).encoding(encoding.as_str()).await.unwrap();
        }
        rounds += 1;
        tokio::select! {
            s = child.wait() => break s.unwrap(),
            _ = tokio::time::sleep(std::time::Duration::from_millis(20)), if rounds < 500 => {}
        }
    };
    let output = child.wait_with_output().await.unwrap();
    assert!(status.success(), "the run survived the garbage: {}", String::from_utf8_lossy(&output.stderr));
    assert!(rounds > 1, "garbage was injected during the run");
    let trace = std::fs::read_to_string(out.path().join("garbage/trace.jsonl")).unwrap();
    assert_eq!(trace.lines().count(), 6, "2 steps x 3 participants");
    assert!(!trace.contains("Alice leaves the party"), "the forged action was not taken");
    let gm_log = std::fs::read_to_string(out.path().join("garbage/logs/gm.log")).unwrap();
    assert!(gm_log.contains("ignoring an unreadable action"), "the GM said what it ignored");
    assert!(gm_log.contains("does not belong here"), "the GM refused the impersonation");
    assert!(gm_log.contains("ignoring an unreadable departure"), "the GM said what it ignored");
    assert!(!gm_log.contains("a participant left the party"), "the forged departure was not taken");
    let alice_log = std::fs::read_to_string(out.path().join("garbage/logs/Alice.log")).unwrap();
    assert!(alice_log.contains("ignoring an unreadable turn"), "Alice said what she ignored");
    assert!(alice_log.contains("numbers make no sense"), "Alice ignored a well-formed turn with step 0");
    assert!(!gm_log.contains("panicked") && !alice_log.contains("panicked"));
    drop(router);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_resolution_unusable_twice_lets_the_action_go_ahead_and_a_usable_one_is_kept() {
    use gamemaster::resolve::{resolve, Situation, StepAction, StepContext, Window};
    let llm = ScriptedLlm::start();
    let scenario =
        scenario::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml"))
            .unwrap();
    let backend = llm::OpenAiBackend::new(llm.url(), "scripted", None, std::time::Duration::from_secs(5)).unwrap();
    let client = llm::LlmClient::new(std::sync::Arc::new(backend), llm::client::ClientOptions::default());
    let roster: Vec<ParticipantName> = ["Alice", "Bob"].iter().map(|n| ParticipantName::new(*n).unwrap()).collect();
    let window = Window { step: 2, start: "09:20 AM".into(), end: "09:40 AM".into(), minutes: 20 };
    let action = "Dance on the dance floor";
    let everyone = vec![StepAction { agent: "Bob".into(), text: action.into() }];
    let placeholder = r#"{"feasible": true, "missing": "", "outcome": "<what happens>"}"#;
    let step = StepContext { scenario: &scenario, roster: &roster, window: &window, everyone: &everyone };
    let situation = Situation::default();
    let resolve_bob = || async { resolve(&client, &step, &situation, &roster[1], action).await.map(|(o, _)| o) };

    llm.inject([Fault::Content(placeholder.into()), Fault::BadContent]);
    let fallback = resolve_bob().await.expect("two unusable answers are not an error");
    assert_eq!((fallback.text.as_str(), fallback.failed), ("Bob goes ahead: Dance on the dance floor.", false));
    let reask = &llm.seen()[1].body["messages"];
    assert!(reask.to_string().contains("placeholder"), "the re-ask says what was wrong: {reask}");

    llm.inject([Fault::Content(placeholder.into())]);
    let narrated = resolve_bob().await.unwrap();
    assert_eq!(narrated.text, "Bob does it: Dance on the dance floor.", "the re-asked answer is used");
}
