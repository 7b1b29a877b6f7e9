//! BENCHMARK HARNESS: the outdoor party (`d2a run`, real processes, real zenoh) against a fixed-latency
//! stand-in for an OpenAI-compatible server (the scripted TEST DOUBLE answering every call after a fixed
//! delay), reporting per step: wall time, model calls per purpose, the longest chain of dependent calls,
//! prompt characters, and orchestration overhead (wall time minus the latency of the critical chain).
//!
//! Run by hand (no timing is asserted anywhere):
//!   cargo build && cargo run -p d2a-tests --example bench -- --latency-ms 200 --steps 6
//! It prints a table and writes the figures as JSON (`--json FILE`, default bench.json).

use bus_schema::{decode_sample, RunId, RunKeys, StepEvents};
use serde_json::json;
use std::collections::BTreeMap;
use std::time::Duration;
use test_support::procs::{d2a, free_endpoint};
use test_support::scripted_llm::{ScriptedLlm, Seen};

struct Args {
    latency_ms: u64,
    steps: u32,
    scenario: String,
    json: String,
    extra: Vec<String>,
}

fn args() -> Args {
    let mut a = Args {
        latency_ms: 200,
        steps: 6,
        scenario: concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml").to_owned(),
        json: "bench.json".into(),
        extra: Vec::new(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().unwrap_or_else(|| panic!("{flag} needs a value"));
        match flag.as_str() {
            "--latency-ms" => a.latency_ms = value().parse().expect("a number of milliseconds"),
            "--steps" => a.steps = value().parse().expect("a number of steps"),
            "--scenario" => a.scenario = value(),
            "--json" => a.json = value(),
            other => a.extra.push(other.to_owned()), // passed to d2a run (e.g. --width 1)
        }
    }
    a
}

/// The longest chain of calls each starting after the one before it answered.
fn longest_chain(calls: &[&Seen], latency: Duration) -> usize {
    let mut sorted: Vec<&&Seen> = calls.iter().collect();
    sorted.sort_by_key(|s| s.arrived);
    let mut chain = vec![1usize; sorted.len()];
    for j in 0..sorted.len() {
        for i in 0..j {
            if sorted[i].arrived + latency <= sorted[j].arrived {
                chain[j] = chain[j].max(chain[i] + 1);
            }
        }
    }
    chain.into_iter().max().unwrap_or(0)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        0.0
    } else {
        v[v.len() / 2]
    }
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let a = args();
    let latency = Duration::from_millis(a.latency_ms);
    let llm = ScriptedLlm::start_with_latency(latency);
    let endpoint = free_endpoint();
    let out = tempfile::tempdir().expect("a temporary directory");
    let mut run = tokio::process::Command::from({
        let mut c = d2a();
        c.arg("run").arg(&a.scenario).args(["--steps", &a.steps.to_string(), "--seed", "1", "--run-id", "bench"]);
        c.arg("--out").arg(out.path()).args(["--llm", "openai", "--base-url", llm.url(), "--listen", &endpoint]);
        c.args(&a.extra).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
        c
    });
    let mut child = run.spawn().expect("start d2a run");
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.expect("a session");
    let events = session
        .declare_subscriber(RunKeys::new(RunId::new("bench").unwrap()).event())
        .await
        .expect("subscribe to the events");
    // When each step's events arrived, on the double's clock.
    let mut resolved: BTreeMap<u32, Duration> = BTreeMap::new();
    while let Ok(sample) = events.recv_async().await {
        let Ok(ev) = decode_sample::<StepEvents>(&sample) else { continue };
        if ev.finished {
            break;
        }
        resolved.entry(ev.step).or_insert(llm.now());
    }
    assert!(child.wait().await.expect("d2a run ends").success(), "d2a run failed");
    let seen = llm.seen();
    let first = seen.first().map_or(Duration::ZERO, |s| s.arrived);
    let mut rows = Vec::new();
    let mut from = first;
    for (step, until) in &resolved {
        let calls: Vec<&Seen> = seen.iter().filter(|s| s.arrived >= from && s.arrived < *until).collect();
        let mut purposes: BTreeMap<String, usize> = BTreeMap::new();
        for c in &calls {
            let name = if c.schema.is_empty() { "prose".to_owned() } else { c.schema.clone() };
            *purposes.entry(name).or_default() += 1;
        }
        let chars: usize = calls
            .iter()
            .flat_map(|c| c.body["messages"].as_array().cloned().unwrap_or_default())
            .map(|m| m["content"].as_str().map_or(0, str::len))
            .sum();
        let chain = longest_chain(&calls, latency);
        let wall = until.saturating_sub(from);
        let overhead = wall.as_secs_f64() - chain as f64 * latency.as_secs_f64();
        rows.push(json!({"step": step, "wall_s": wall.as_secs_f64(), "calls": calls.len(), "by_purpose": purposes,
                         "chain": chain, "prompt_chars": chars, "overhead_s": overhead}));
        from = *until;
    }
    println!("latency {} ms, {} steps ({})", a.latency_ms, a.steps, a.scenario);
    println!("{:>4} {:>8} {:>6} {:>6} {:>12} {:>10}", "step", "wall s", "calls", "chain", "prompt chars", "overhead s");
    for r in &rows {
        println!(
            "{:>4} {:>8.3} {:>6} {:>6} {:>12} {:>10.3}",
            r["step"],
            r["wall_s"].as_f64().unwrap(),
            r["calls"],
            r["chain"],
            r["prompt_chars"],
            r["overhead_s"].as_f64().unwrap()
        );
    }
    let col = |k: &str| rows.iter().map(|r| r[k].as_f64().unwrap()).collect::<Vec<_>>();
    let medians = json!({"wall_s": median(col("wall_s")), "calls": median(col("calls")), "chain": median(col("chain")),
                         "prompt_chars": median(col("prompt_chars")), "overhead_s": median(col("overhead_s"))});
    println!("median: {medians}");
    for r in &rows {
        println!("step {} calls by purpose: {}", r["step"], r["by_purpose"]);
    }
    let report = json!({"latency_ms": a.latency_ms, "steps": rows, "median": medians});
    std::fs::write(&a.json, serde_json::to_vec_pretty(&report).unwrap()).expect("write the JSON");
}
