//! An NPC defined only in its own file (`scenarios/npcs/dave.toml`) joins a running party with `d2a join`
//! during step 2, acts from step 3, is perceived by the others, and leaves cleanly on Ctrl-C (SIGINT), which
//! the others perceive too. The scenario file is never touched.

use bus_schema::{decode_sample, Action, RunId, RunKeys, StepEvents};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use test_support::party::STALL;
use test_support::procs::{d2a, exit_within, free_endpoint, log_says, start_router, within, within_while, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

#[tokio::test(flavor = "multi_thread")]
async fn an_npc_from_its_own_file_joins_a_running_party_and_leaves_on_ctrl_c() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(100));
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let _router = start_router(&endpoint);
    let run = "joinable";
    let scenario = repo("scenarios/outdoor-party.toml");
    let scenario_before = std::fs::read(&scenario).unwrap();
    let model = ["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"];

    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let keys = RunKeys::new(RunId::new(run).unwrap());
    let events = session.declare_subscriber(keys.event()).await.unwrap();
    let dave_acts = session.declare_subscriber(keys.act(&"Dave".parse().unwrap())).await.unwrap();

    // The run stops in step 2 (at Alice's first rating, made only from step 2 on) until Dave is admitted:
    // however fast it goes, he joins during step 2.
    llm.hold_from("value_update");
    let mut party = d2a();
    party.arg("run").arg(&scenario).args(["--steps", "5", "--seed", "3", "--run-id", run, "--connect", &endpoint]);
    party.arg("--out").arg(out.path()).args(model);
    party.stdout(std::process::Stdio::null()).stderr(std::fs::File::create(out.path().join("run.log")).unwrap());
    let mut party = KillOnDrop(party.spawn().unwrap());
    let run_log = out.path().join("run.log");

    // Step 1 resolved: step 2 is under way, held. Dave joins now.
    within_while(STALL, "the run held in step 2", &mut party, &run_log, llm.until_held()).await;
    let joined_at = Instant::now();
    let mut join = d2a();
    join.arg("join").arg(repo("scenarios/npcs/dave.toml")).args(["--run", run, "--connect", &endpoint]);
    join.args(model).arg("--cache-dir").arg(out.path().join("cache"));
    join.stderr(std::fs::File::create(out.path().join("join.log")).unwrap());
    let mut join = KillOnDrop(join.spawn().unwrap());
    let join_log = out.path().join("join.log");
    within_while(STALL, "Dave's admission", &mut join, &join_log, log_says(&join_log, "admitted to the party", STALL))
        .await;
    let join_to_admission = joined_at.elapsed();
    llm.release();

    let first: Action = within_while(STALL, "Dave's first action", &mut party, &run_log, async {
        decode_sample(&dave_acts.recv_async().await.unwrap()).unwrap()
    })
    .await;
    assert_eq!(first.id.step, 3, "Dave joined during step 2 and takes part from step 3");

    // After step 3, Dave leaves with Ctrl-C, while the run is held in step 4: he cannot answer it first.
    within_while(STALL, "step 3's events", &mut party, &run_log, async {
        loop {
            let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
            if ev.step == 3 {
                llm.hold();
                assert!(ev.entries.iter().any(|e| e.agent.as_str() == "Dave"), "Dave is in step 3's events");
                break;
            }
        }
    })
    .await;
    // SAFETY: kill(2) on a pid this test spawned, with a valid signal number.
    assert_eq!(unsafe { libc::kill(join.0.id() as i32, libc::SIGINT) }, 0);
    let join_status = exit_within(join, STALL, &join_log).await;
    let join_log = std::fs::read_to_string(&join_log).unwrap();
    llm.release();
    assert!(join_status.success(), "d2a join exits cleanly on Ctrl-C: {join_log}");
    assert!(join_log.contains("leaving the party"), "{join_log}");

    let status = exit_within(party, STALL, &run_log).await;
    assert!(status.success(), "{}", std::fs::read_to_string(&run_log).unwrap());

    let trace: Vec<Value> = std::fs::read_to_string(out.path().join(run).join("trace.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let dave_steps: Vec<u64> =
        trace.iter().filter(|r| r["agent"] == "Dave").map(|r| r["step"].as_u64().unwrap()).collect();
    assert_eq!(dave_steps.first(), Some(&3), "Dave's first record is step 3: {dave_steps:?}");
    assert!(dave_steps.iter().all(|s| (3..=4).contains(s)), "no record after he left: {dave_steps:?}");
    assert!(
        trace.iter().filter(|r| r["agent"] == "Dave").all(|r| !r["action"].as_str().unwrap().is_empty()),
        "Dave's records have actions"
    );
    let perceived_by_others = |needle: &str| {
        trace
            .iter()
            .filter(|r| r["agent"] != "Dave")
            .any(|r| r["perceived"].as_array().unwrap().iter().any(|p| p.as_str().unwrap().contains(needle)))
    };
    assert!(perceived_by_others("Dave arrived at the party"), "someone perceives the arrival");
    assert!(perceived_by_others("Dave does it"), "someone perceives what Dave did");
    assert!(perceived_by_others("Dave left the party"), "someone perceives the departure");
    for step in 1..=5u64 {
        for agent in ["Alice", "Bob", "Charlie"] {
            assert!(trace.iter().any(|r| r["agent"] == agent && r["step"] == step), "{agent} step {step}");
        }
    }
    assert_eq!(std::fs::read(&scenario).unwrap(), scenario_before, "the scenario file is not touched");
    eprintln!("MEASURED: d2a join to its admission: {} ms", join_to_admission.as_millis());
}

/// A newcomer asking to join during the run's last step is refused with the reason (there is no step left
/// for it to act in), `d2a join` exits with an error saying so, and the run completes without it. The run
/// is held in its last step while the request is made, so the refusal cannot be for a finished run instead.
#[tokio::test(flavor = "multi_thread")]
async fn a_join_in_the_last_step_is_refused_and_the_run_completes_without_the_newcomer() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let _router = start_router(&endpoint);
    let run = "last-step";
    let model = ["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"];

    // Alice's first rating comes at the start of step 2, the last of two.
    llm.hold_from("value_update");
    let mut party = d2a();
    party.arg("run").arg(repo("scenarios/outdoor-party.toml"));
    party.args(["--steps", "2", "--seed", "3", "--run-id", run, "--connect", &endpoint]);
    party.arg("--out").arg(out.path()).args(model);
    let run_log = out.path().join("run.log");
    party.stdout(std::process::Stdio::null()).stderr(std::fs::File::create(&run_log).unwrap());
    let mut party = KillOnDrop(party.spawn().unwrap());
    within_while(STALL, "the run held in its last step", &mut party, &run_log, llm.until_held()).await;

    let mut join = d2a();
    join.arg("join").arg(repo("scenarios/npcs/dave.toml")).args(["--run", run, "--connect", &endpoint]);
    join.args(model).arg("--cache-dir").arg(out.path().join("cache"));
    let join_log = out.path().join("join.log");
    join.stdout(std::process::Stdio::null()).stderr(std::fs::File::create(&join_log).unwrap());
    let join = KillOnDrop(join.spawn().unwrap());
    let join_status = exit_within(join, STALL, &join_log).await;
    let text = std::fs::read_to_string(&join_log).unwrap();
    assert!(!join_status.success(), "a refused join is an error: {join_status}\n{text}");
    assert!(text.contains("is in its last step (2); there is no step left to join"), "the reason is given:\n{text}");
    assert!(!text.contains("admitted to the party"), "{text}");
    // `d2a join` asks where the run stands before it starts the NPC; the GM itself refuses too, whoever asks.
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let keys = RunKeys::new(RunId::new(run).unwrap());
    let request = bus_schema::JoinRequest {
        name: "Dave".parse().unwrap(),
        instance: bus_schema::process::new_instance_id(),
        profile: bus_schema::NpcProfile { goal: "dance".into(), profile: "Dave is a guest.".into(), backstory: vec![] },
    };
    let reply = within(STALL, "the GM's answer to gm/join", async {
        bus_schema::query_gm::<bus_schema::JoinReply>(
            &session,
            &keys,
            &keys.gm_join(),
            Some(bus_schema::encode(&request)),
        )
        .await
    })
    .await
    .expect("the live GM answers gm/join");
    assert!(!reply.accepted, "{reply:?}");
    assert_eq!(reply.reason, "run is in its last step (2 of 2); nothing left to join");
    let _ = session.close().await;
    llm.release();

    let status = exit_within(party, STALL, &run_log).await;
    assert!(status.success(), "{}", std::fs::read_to_string(&run_log).unwrap());
    let trace = std::fs::read_to_string(out.path().join(run).join("trace.jsonl")).unwrap();
    let records: Vec<Value> = trace.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(records.len(), 6, "2 steps x the 3 scenario participants");
    assert!(records.iter().all(|r| r["agent"] != "Dave"), "Dave took no part: {trace}");
}
