//! BENCHMARK HARNESS (by hand, no timing asserted anywhere): how long from SIGKILL of a participant to
//! its acting again, for an agent (Alice: her new liveliness token, and her next action on `act/Alice`)
//! and for the GM (its next turn on `turn/*`), each killed five times in one party against the scripted
//! TEST DOUBLE answering after 50 ms (so a kill lands mid-step, as it would with a model). Alice's next
//! action includes thinking out the rest of her turn at 50 ms a call (the calls made before the kill come
//! from the cache); her token's return is the restart itself. The supervisor's restart delay is set to 0
//! (`--restart-backoff-ms 0`) so the figure is the processes' own; the default (500 ms, doubling) adds to
//! it exactly.
//!   cargo build && cargo run -p d2a-tests --example restart_latency

use bus_schema::{decode_sample, Action, Role, RunId, RunKeys, Turn};
use std::time::{Duration, Instant};
use test_support::procs::{d2a, free_endpoint, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;

const KILLS: usize = 5;

/// The pid the supervisor last recorded for `who` (None while meta.json is being rewritten).
fn try_pid_of(meta: &std::path::Path, who: &str) -> Option<u32> {
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(meta).ok()?).ok()?;
    let restarted = meta["restarts"].as_array().into_iter().flatten().rfind(|r| r["participant"] == who);
    restarted.and_then(|r| r["pid"].as_u64()).or_else(|| meta["processes"][who].as_u64()).map(|p| p as u32)
}

fn pid_of(meta: &std::path::Path, who: &str) -> u32 {
    loop {
        if let Some(pid) = try_pid_of(meta, who) {
            return pid;
        }
        std::thread::yield_now();
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(50));
    let out = tempfile::tempdir().expect("a temporary directory");
    let endpoint = free_endpoint();
    let run = "restarts";
    let mut party = d2a();
    party.arg("run").arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml"));
    party.args(["--steps", "500", "--seed", "1", "--run-id", run, "--listen", &endpoint]);
    party.args(["--restart-backoff-ms", "0", "--max-restarts", "50"]);
    party.arg("--out").arg(out.path()).args(["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"]);
    party.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
    let _party = KillOnDrop(party.spawn().expect("start d2a run"));
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.expect("a session");
    let keys = RunKeys::new(RunId::new(run).unwrap());
    let alice = "Alice".parse().unwrap();
    let acts = session.declare_subscriber(keys.act(&alice)).await.expect("subscribe");
    let turns = session.declare_subscriber(keys.turn_all()).await.expect("subscribe");
    let tokens = session.liveliness().declare_subscriber(keys.alive_role(Role::Agent)).await.expect("subscribe");
    let meta = out.path().join(run).join("meta.json");
    // The party is up once Alice has acted.
    let _: Action = decode_sample(&acts.recv_async().await.unwrap()).unwrap();

    let mut rows = serde_json::Map::new();
    for who in ["Alice", "gm"] {
        let mut latencies = Vec::new();
        let mut back = Vec::new();
        for _ in 0..KILLS {
            let pid = pid_of(&meta, who);
            // Drain what is queued, so the next sample is one sent after the kill.
            while acts.try_recv().ok().flatten().is_some() {}
            while turns.try_recv().ok().flatten().is_some() {}
            while tokens.try_recv().ok().flatten().is_some() {}
            let killed = Instant::now();
            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            if who == "Alice" {
                // Her old token goes, then the restarted process's comes.
                loop {
                    let sample = tokens.recv_async().await.unwrap();
                    let alice = RunKeys::parse_alive(sample.key_expr().as_str())
                        .is_some_and(|(_, _, n, _)| n.as_str() == "Alice");
                    if alice && sample.kind() == zenoh::sample::SampleKind::Put {
                        break;
                    }
                }
                back.push(killed.elapsed().as_secs_f64() * 1000.0);
            }
            loop {
                let fresh = if who == "gm" {
                    let t: Turn = decode_sample(&turns.recv_async().await.unwrap()).unwrap();
                    t.step > 0
                } else {
                    let _: Action = decode_sample(&acts.recv_async().await.unwrap()).unwrap();
                    true
                };
                // Only a sample from the new process counts: wait until the supervisor has recorded it.
                if fresh && pid_of(&meta, who) != pid {
                    break;
                }
            }
            latencies.push(killed.elapsed().as_secs_f64() * 1000.0);
        }
        if !back.is_empty() {
            println!("{who}: SIGKILL to her new token, ms: {back:.1?}, median {:.1}", median(back.clone()));
        }
        println!("{who}: SIGKILL to acting again, ms: {latencies:.1?}, median {:.1}", median(latencies.clone()));
        rows.insert(
            who.to_owned(),
            serde_json::json!({"ms": latencies, "median_ms": median(latencies), "token_ms": back}),
        );
    }
    std::fs::write("restart_latency.json", serde_json::to_vec_pretty(&rows).unwrap()).expect("write the JSON");
}
