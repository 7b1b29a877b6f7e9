//! Children die with their launcher, however it dies: `d2a run` SIGKILLed in the middle of a long run
//! leaves no GM or participant process behind (they used to live on, and finish the run on their own), and
//! a SIGKILLed `d2a join` leaves no NPC behind (it used to wait for turns for ever).

use bus_schema::{decode_sample, Action, RunId, RunKeys};
use serde_json::Value;
use std::collections::BTreeSet;
use std::time::Duration;
use test_support::procs::{d2a, free_endpoint, start_router, within_while, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;

/// Only a guard: children that outlive their launcher would go on with the 10080-step run far longer.
const GUARD: Duration = Duration::from_secs(120);

/// Waits until process `pid` has ended (pidfd: readable once it exits), up to [`GUARD`]; true if it ended.
fn ended(pidfd: i32) -> bool {
    let mut poll = libc::pollfd { fd: pidfd, events: libc::POLLIN, revents: 0 };
    // SAFETY: poll(2) on one valid pollfd that lives for the whole call.
    let ready = unsafe { libc::poll(&mut poll, 1, GUARD.as_millis() as i32) };
    // SAFETY: closing a descriptor this function owns.
    unsafe { libc::close(pidfd) };
    ready == 1
}

#[tokio::test(flavor = "multi_thread")]
async fn sigkill_of_the_launcher_leaves_no_participant_behind() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(20));
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let _router = start_router(&endpoint);
    let run = "orphans";
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let acts = session.declare_subscriber(RunKeys::new(RunId::new(run).unwrap()).act_all()).await.unwrap();

    let mut cmd = d2a();
    cmd.arg("run").arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml"));
    cmd.args(["--steps", "10080", "--seed", "1", "--run-id", run, "--connect", &endpoint, "--out"]).arg(out.path());
    cmd.args(["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"]);
    cmd.stdout(std::process::Stdio::null()).stderr(std::fs::File::create(out.path().join("launcher.log")).unwrap());
    let mut launcher = KillOnDrop(cmd.spawn().unwrap());

    // Every agent acted once: all four children are up.
    let mut acted = BTreeSet::new();
    within_while(GUARD, "an action of every agent", &mut launcher, &out.path().join("launcher.log"), async {
        while acted.len() < 3 {
            if let Ok(a) = decode_sample::<Action>(&acts.recv_async().await.unwrap()) {
                acted.insert(a.id.agent.to_string());
            }
        }
    })
    .await;
    let meta: Value = serde_json::from_slice(&std::fs::read(out.path().join(run).join("meta.json")).unwrap()).unwrap();
    let pidfds: Vec<(String, i32)> = ["gm", "Alice", "Bob", "Charlie"]
        .iter()
        .map(|label| {
            let pid = meta["processes"][label].as_i64().unwrap_or_else(|| panic!("no pid for {label}: {meta}"));
            // SAFETY: pidfd_open(2) with a pid and no flags; the result is checked.
            let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) } as i32;
            assert!(fd >= 0, "{label} (pid {pid}) is running");
            (label.to_string(), fd)
        })
        .collect();

    // SAFETY: kill(2) on the launcher this test spawned, with a valid signal number.
    assert_eq!(unsafe { libc::kill(launcher.0.id() as i32, libc::SIGKILL) }, 0);
    launcher.0.wait().unwrap();
    for (label, fd) in pidfds {
        let gone = tokio::task::spawn_blocking(move || ended(fd)).await.unwrap();
        assert!(gone, "{label} outlived the SIGKILLed launcher");
    }
}

/// The pids of `pid`'s children (every thread's list in /proc).
fn children_of(pid: u32) -> Vec<i32> {
    let mut out = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let list = std::fs::read_to_string(task.unwrap().path().join("children")).unwrap_or_default();
        out.extend(list.split_whitespace().map(|p| p.parse::<i32>().unwrap()));
    }
    out
}

#[tokio::test(flavor = "multi_thread")]
async fn sigkill_of_d2a_join_leaves_no_npc_behind() {
    // A party long enough to outlast the test; Dave joins it, acts once, and his `d2a join` is SIGKILLed.
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(20));
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let _router = start_router(&endpoint);
    let run = "orphan-npc";
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let dave_acts =
        session.declare_subscriber(RunKeys::new(RunId::new(run).unwrap()).act(&"Dave".parse().unwrap())).await.unwrap();
    let model = ["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"];
    let mut party = d2a();
    party.arg("run").arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml"));
    party.args(["--steps", "10080", "--seed", "1", "--run-id", run, "--connect", &endpoint, "--out"]).arg(out.path());
    party
        .args(model)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(out.path().join("run.log")).unwrap());
    let mut party = KillOnDrop(party.spawn().unwrap());

    let mut join = d2a();
    join.arg("join").arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/npcs/dave.toml"));
    join.args(["--run", run, "--connect", &endpoint]).args(model).arg("--cache-dir").arg(out.path().join("cache"));
    join.stdout(std::process::Stdio::null()).stderr(std::fs::File::create(out.path().join("join.log")).unwrap());
    let mut join = KillOnDrop(join.spawn().unwrap());
    within_while(GUARD, "Dave's first action", &mut join, &out.path().join("join.log"), async {
        within_while(GUARD, "Dave's first action", &mut party, &out.path().join("run.log"), async {
            decode_sample::<Action>(&dave_acts.recv_async().await.unwrap()).unwrap()
        })
        .await
    })
    .await;

    let npcs = children_of(join.0.id());
    assert_eq!(npcs.len(), 1, "d2a join runs one d2a-agent: {npcs:?}");
    // SAFETY: pidfd_open(2) with a pid and no flags; the result is checked.
    let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, npcs[0] as libc::pid_t, 0) } as i32;
    assert!(fd >= 0, "Dave's process (pid {}) is running", npcs[0]);
    // SAFETY: kill(2) on the `d2a join` this test spawned, with a valid signal number.
    assert_eq!(unsafe { libc::kill(join.0.id() as i32, libc::SIGKILL) }, 0);
    join.0.wait().unwrap();
    let gone = tokio::task::spawn_blocking(move || ended(fd)).await.unwrap();
    assert!(gone, "Dave's d2a-agent outlived its SIGKILLed d2a join");
}
