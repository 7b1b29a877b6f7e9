//! BENCHMARK HARNESS (by hand, no timing asserted anywhere): the outdoor party with many NPC processes
//! joined through `d2a join`, against the instant stand-in (the scripted TEST DOUBLE with no latency), so
//! what is measured is our orchestration: per-step wall time once everyone takes part, and the resident
//! memory of the router and of each kind of process.
//!   cargo build && cargo run -p d2a-tests --example scale -- 4 12 25 50
//! Each argument is a party size (GM, Alice, Bob and Charlie count as 4; the rest join as NPCs).

use bus_schema::{decode_sample, RunId, RunKeys, StepEvents};
use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};
use test_support::procs::{d2a, free_endpoint, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;

const MEASURED_STEPS: u32 = 6;

/// Resident memory of a process in KiB (0 if it is gone).
fn rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .map(|l| l.split_whitespace().nth(1).unwrap_or("0").parse().unwrap_or(0))
        })
        .unwrap_or(0)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

fn npc_file(dir: &Path, i: usize) -> std::path::PathBuf {
    let path = dir.join(format!("guest{i}.toml"));
    let name = format!("Guest{i}");
    std::fs::write(
        &path,
        format!(
            "name = \"{name}\"\nkind = \"npc\"\ngoal = \"{name} wants to enjoy the party.\"\n\
             profile = \"{name} is a friendly guest who likes music and lemonade.\"\n\
             backstory = [\"01 Jan 2020: {name} moved to the city and started going to outdoor parties.\"]\n"
        ),
    )
    .expect("write an NPC file");
    path
}

async fn measure(size: usize) -> serde_json::Value {
    let extra = size.saturating_sub(4);
    let llm = ScriptedLlm::start_with_latency(Duration::ZERO);
    let out = tempfile::tempdir().expect("a temporary directory");
    let endpoint = free_endpoint();
    let router = {
        let mut c = d2a();
        c.args(["router", "--listen", &endpoint])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped());
        let mut router = KillOnDrop(c.spawn().expect("start the router"));
        test_support::procs::wait_for_line(
            &test_support::procs::stderr_lines(router.0.stderr.take().unwrap()),
            "router listening",
        );
        router
    };
    let run = "scale";
    let model = ["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"];
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.expect("a session");
    let keys = RunKeys::new(RunId::new(run).unwrap());
    let events = session.declare_subscriber(keys.event()).await.expect("subscribe");
    let steps = 400; // more than needed: the harness stops the party once it has measured
    let mut party = d2a();
    party.arg("run").arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml"));
    party.args(["--steps", &steps.to_string(), "--seed", "1", "--run-id", run, "--connect", &endpoint]);
    party
        .arg("--out")
        .arg(out.path())
        .args(model)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    let party = KillOnDrop(party.spawn().expect("start d2a run"));
    // The first step's events: the party is up. Then everyone else joins at once.
    loop {
        let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
        if ev.step >= 1 {
            break;
        }
    }
    let joined_at = Instant::now();
    let mut joins = Vec::new();
    for i in 0..extra {
        let mut c = d2a();
        c.arg("join").arg(npc_file(out.path(), i)).args(["--run", run, "--connect", &endpoint]);
        c.args(model).arg("--cache-dir").arg(out.path().join("cache"));
        c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
        joins.push(KillOnDrop(c.spawn().expect("start d2a join")));
    }
    // Wait for a step in which every newcomer acted, then time the next steps.
    let everyone = loop {
        let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
        let acted: BTreeSet<&str> = ev.entries.iter().map(|e| e.agent.as_str()).collect();
        if (0..extra).all(|i| acted.contains(format!("Guest{i}").as_str())) {
            break ev.step;
        }
    };
    let all_in = joined_at.elapsed();
    let mut walls = Vec::new();
    let mut last = Instant::now();
    while walls.len() < MEASURED_STEPS as usize {
        let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
        if ev.step > everyone {
            walls.push(last.elapsed().as_secs_f64() * 1000.0);
            last = Instant::now();
        }
    }
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.path().join(run).join("meta.json")).expect("meta.json"))
            .expect("meta");
    let rss = |name: &str| meta["processes"][name].as_u64().map_or(0, |p| rss_kib(p as u32));
    let npc_rss: Vec<f64> = joins.iter().map(|j| rss_kib(j.0.id()) as f64).collect();
    let row = serde_json::json!({
        "participants": size,
        "joined_all_ms": all_in.as_secs_f64() * 1000.0,
        "step_ms_median": median(walls.clone()),
        "step_ms": walls,
        "router_rss_mib": rss_kib(router.0.id()) as f64 / 1024.0,
        "gm_rss_mib": rss("gm") as f64 / 1024.0,
        "alice_rss_mib": rss("Alice") as f64 / 1024.0,
        "launcher_rss_mib": rss("d2a") as f64 / 1024.0,
        "joined_npc_rss_mib_median": median(npc_rss) / 1024.0,
    });
    drop(joins);
    drop(party);
    drop(router);
    row
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let sizes: Vec<usize> = std::env::args().skip(1).map(|a| a.parse().expect("a party size")).collect();
    let sizes = if sizes.is_empty() { vec![4, 12, 25, 50] } else { sizes };
    let mut rows = Vec::new();
    println!(
        "{:>12} {:>12} {:>14} {:>12} {:>10} {:>12} {:>14}",
        "participants", "step ms", "all joined ms", "router MiB", "GM MiB", "Alice MiB", "joined NPC MiB"
    );
    for size in sizes {
        let r = measure(size).await;
        println!(
            "{:>12} {:>12.1} {:>14.0} {:>12.1} {:>10.1} {:>12.1} {:>14.1}",
            r["participants"],
            r["step_ms_median"].as_f64().unwrap(),
            r["joined_all_ms"].as_f64().unwrap(),
            r["router_rss_mib"].as_f64().unwrap(),
            r["gm_rss_mib"].as_f64().unwrap(),
            r["alice_rss_mib"].as_f64().unwrap(),
            r["joined_npc_rss_mib_median"].as_f64().unwrap()
        );
        rows.push(r);
    }
    std::fs::write("scale.json", serde_json::to_vec_pretty(&rows).unwrap()).expect("write scale.json");
}
