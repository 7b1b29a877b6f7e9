//! A participant killed with SIGKILL and started again resumes from its snapshot: it keeps its memory and
//! its desire values, and repeats (does not re-think) an answer the GM asks for again.
//! The GM and agents are started by hand here, one process each, as a user would on separate hosts.

use bus_schema::{decode_sample, Action, RunId, RunKeys, StatusReply};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use test_support::procs::{bin_dir, free_endpoint, start_router, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;

const SCENARIO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");

fn participant(bin: &str, args: &[&str], log: &Path) -> Child {
    let log = std::fs::File::create(log).unwrap();
    Command::new(bin_dir().join(bin))
        .args(args)
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .stdin(Stdio::null())
        .spawn()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_killed_agent_resumes_with_its_memory_and_values() {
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
    let mut gm = KillOnDrop(participant("d2a-gm", &gm_args, &dir.path().join("gm.log")));
    let _bob = KillOnDrop(participant("d2a-agent", &agent_args("Bob"), &dir.path().join("bob.log")));
    let _charlie = KillOnDrop(participant("d2a-agent", &agent_args("Charlie"), &dir.path().join("charlie.log")));
    let mut alice = KillOnDrop(participant("d2a-agent", &agent_args("Alice"), &dir.path().join("alice-1.log")));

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
    let _alice2 = KillOnDrop(participant("d2a-agent", &agent_args("Alice"), &dir.path().join("alice-2.log")));

    let status = tokio::task::spawn_blocking(move || gm.0.wait()).await.unwrap().unwrap();
    assert!(status.success(), "{}", std::fs::read_to_string(dir.path().join("gm.log")).unwrap());
    let trace: Vec<serde_json::Value> = std::fs::read_to_string(dir.path().join("restart/trace.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(trace.len(), 9, "no step of anyone is missing");

    let log2 = std::fs::read_to_string(dir.path().join("alice-2.log")).unwrap();
    assert!(log2.contains("resumed from the snapshot"), "{log2}");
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
