//! Participants on different hosts: each host runs its own router, routers link to routers, and every
//! participant is a client of the router on its own host, as the README's by-hand recipe says.
//!
//! Two network namespaces stand for two hosts where the test may create them (root with `ip netns`: an
//! ignored test, which CI runs with `--ignored`); two routers linked on loopback always run.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;
use test_support::party::STALL;
use test_support::procs::{bin_dir, exit_within, free_endpoint, spawn_logged, stderr_lines, wait_for_line, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;

const SCENARIO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");

/// `prefix` runs the program in another namespace (`ip netns exec NS`), or directly when empty.
fn command(prefix: &[&str], bin: &str) -> Command {
    let path = bin_dir().join(bin);
    match prefix.split_first() {
        Some((first, rest)) => {
            let mut c = Command::new(first);
            c.args(rest).arg(path);
            c
        }
        None => Command::new(path),
    }
}

fn router(prefix: &[&str], listen: &str, connect: Option<&str>) -> KillOnDrop {
    let mut c = command(prefix, "d2a");
    c.args(["router", "--listen", listen]);
    if let Some(other) = connect {
        c.args(["--connect", other]);
    }
    let mut child = KillOnDrop(c.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap());
    wait_for_line(&stderr_lines(child.0.stderr.take().unwrap()), "router listening");
    child
}

fn participant(prefix: &[&str], bin: &str, args: &[&str], log: &Path) -> KillOnDrop {
    spawn_logged(command(prefix, bin).args(args), log)
}

/// Runs a 2-step party: the GM on router `gm_at` of host `gm_host`, the agents on `agents_at` of `agents_host`.
async fn party(gm_host: (&[&str], &str, &str), agents_host: (&[&str], &str, &str), run: &str) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().display().to_string();
    let (gm_prefix, gm_at, gm_llm) = gm_host;
    let (agents_prefix, agents_at, agents_llm) = agents_host;
    let gm_args = [
        "--connect",
        gm_at,
        "--run",
        run,
        "--scenario",
        SCENARIO,
        "--steps",
        "2",
        "--out",
        &out,
        "--llm",
        "openai",
        "--base-url",
        gm_llm,
        "--resend-ms",
        "200",
    ];
    let gm = participant(gm_prefix, "d2a-gm", &gm_args, &dir.path().join("gm.log"));
    let mut agents = Vec::new();
    for name in ["Alice", "Bob", "Charlie"] {
        let args = [
            "--connect",
            agents_at,
            "--run",
            run,
            "--scenario",
            SCENARIO,
            "--name",
            name,
            "--llm",
            "openai",
            "--base-url",
            agents_llm,
        ];
        agents.push(participant(agents_prefix, "d2a-agent", &args, &dir.path().join(format!("{name}.log"))));
    }
    let status = exit_within(gm, STALL, &dir.path().join("gm.log")).await;
    assert!(status.success(), "{}", std::fs::read_to_string(dir.path().join("gm.log")).unwrap());
    for (agent, name) in agents.into_iter().zip(["Alice", "Bob", "Charlie"]) {
        let log = dir.path().join(format!("{name}.log"));
        let status = exit_within(agent, STALL, &log).await;
        assert!(
            status.success(),
            "the agents leave when the run is finished: {}",
            std::fs::read_to_string(&log).unwrap()
        );
    }
    let trace = std::fs::read_to_string(dir.path().join(run).join("trace.jsonl")).unwrap();
    assert_eq!(trace.lines().count(), 6, "2 steps x 3 participants across the link");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_party_across_two_linked_routers() {
    let llm = ScriptedLlm::start();
    let (a, b) = (free_endpoint(), free_endpoint());
    let _router_a = router(&[], &a, None);
    let _router_b = router(&[], &b, Some(&a));
    party((&[], &a, llm.url()), (&[], &b, llm.url()), "linked").await;
}

/// A network namespace with a veth link to the root namespace, deleted on drop.
struct Namespace {
    name: String,
    host_ip: String,
}

impl Namespace {
    fn create() -> Result<Self, String> {
        let id = std::process::id() % 200 + 20;
        let name = format!("d2a-test-{}", std::process::id());
        let (host_veth, ns_veth) = (format!("d2ah{id}"), format!("d2an{id}"));
        let (host_ip, ns_ip) = (format!("10.231.{id}.1"), format!("10.231.{id}.2"));
        let ns = Self { name: name.clone(), host_ip: host_ip.clone() };
        let steps: Vec<Vec<String>> = vec![
            vec!["netns".into(), "add".into(), name.clone()],
            vec![
                "link".into(),
                "add".into(),
                host_veth.clone(),
                "type".into(),
                "veth".into(),
                "peer".into(),
                "name".into(),
                ns_veth.clone(),
            ],
            vec!["link".into(), "set".into(), ns_veth.clone(), "netns".into(), name.clone()],
            vec!["addr".into(), "add".into(), format!("{host_ip}/24"), "dev".into(), host_veth.clone()],
            vec!["link".into(), "set".into(), host_veth, "up".into()],
            vec![
                "-n".into(),
                name.clone(),
                "addr".into(),
                "add".into(),
                format!("{ns_ip}/24"),
                "dev".into(),
                ns_veth.clone(),
            ],
            vec!["-n".into(), name.clone(), "link".into(), "set".into(), ns_veth, "up".into()],
            vec!["-n".into(), name.clone(), "link".into(), "set".into(), "lo".into(), "up".into()],
        ];
        for args in steps {
            let out = Command::new("ip").args(&args).output().map_err(|e| format!("ip: {e}"))?;
            if !out.status.success() {
                return Err(format!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()));
            }
        }
        Ok(ns)
    }

    fn exec(&self) -> [&str; 4] {
        ["ip", "netns", "exec", &self.name]
    }
}

impl Drop for Namespace {
    fn drop(&mut self) {
        // Deleting the namespace deletes its end of the veth pair, and with it the host's end.
        let _ = Command::new("ip").args(["netns", "del", &self.name]).status();
    }
}

/// Ignored by default (it needs root and `ip netns`), so that elsewhere cargo reports it as ignored rather
/// than passed; CI (.ci/run, as root) runs it with `--ignored`, and there it fails when it cannot stand
/// the namespaces up.
#[tokio::test(flavor = "multi_thread")]
#[ignore = "needs root and `ip netns`: .ci/run runs it with --ignored"]
async fn a_party_across_two_network_namespaces() {
    let ns = Namespace::create().unwrap_or_else(|why| panic!("cannot create a network namespace here: {why}"));
    // Host 1 (the root namespace): the model server, a router and the GM. Host 2 (the namespace): its own
    // router, linked to host 1's, and the three agents.
    let llm = ScriptedLlm::start_on("0.0.0.0:0", Duration::ZERO);
    let port = llm.address().port();
    // Both hosts reach the model server at host 1's address on the link.
    let llm_url = format!("http://{}:{port}/v1", ns.host_ip);
    let host_router = format!("tcp/{}:{}", ns.host_ip, free_endpoint().rsplit(':').next().unwrap());
    let ns_router = "tcp/127.0.0.1:7447".to_owned();
    let _r1 = router(&[], &host_router, None);
    let exec = ns.exec();
    let _r2 = router(&exec, &ns_router, Some(&host_router));
    party((&[], &host_router, &llm_url), (&exec, &ns_router, &llm_url), "netns").await;
}
