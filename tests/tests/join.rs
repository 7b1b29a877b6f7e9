//! An NPC defined only in its own file (`scenarios/npcs/dave.toml`) joins a running party with `d2a join`
//! during step 2, acts from step 3, is perceived by the others, and leaves cleanly on Ctrl-C (SIGINT), which
//! the others perceive too. The scenario file is never touched.

use bus_schema::{decode_sample, Action, RunId, RunKeys, StepEvents};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use test_support::party::STALL;
use test_support::procs::{d2a, exit_within, free_endpoint, log_says, start_router, within_while, KillOnDrop};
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
