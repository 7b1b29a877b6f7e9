//! BENCHMARK HARNESS: the outdoor party (`d2a run`, real processes, real zenoh) against a fixed-latency
//! stand-in for an OpenAI-compatible server (the scripted TEST DOUBLE answering every call after a fixed
//! delay), reporting per step: wall time, model calls per purpose, the calls on the critical chain,
//! prompt characters, and orchestration overhead: wall time minus the model time on the critical path, the
//! chain of calls (each sent after the one before was answered) with the most time inside the stand-in.
//! A step runs from the end of the step before's resolutions (the GM's `resolve` calls answered) to the end
//! of its own, on the stand-in's clock; step 1 from its first call.
//! With a latency (200 ms by default), also the step's instant floor (see [`instant_floor`]): the step's
//! own calls, with the dependencies they had, replayed by a bare HTTP client against an instant double,
//! and from it the least orchestration overhead any implementation making these calls over HTTP on this
//! machine could have with an instant backend.
//!
//! With `--embedded` it runs the party on the embedded model instead and reports per step the wall time
//! and the participants' calls, tokens and model time per purpose from the trace; `--d2a PATH` runs another
//! build of d2a (an older one kept aside), to compare before and after a change in one sitting.
//!
//! Run by hand (no timing is asserted anywhere):
//!   cargo build && cargo run -p d2a-tests --example bench -- --latency-ms 200 --steps 6
//!   cargo build && cargo run -p d2a-tests --example bench -- --embedded --steps 5
//! It prints a table and writes the figures as JSON (`--json FILE`, default bench.json); `--calls FILE`
//! also writes every call the stand-in saw (arrival and answer in ms, caller, schema), to see where a step waits;
//! `--out DIR` keeps the run's directory (logs, journals, trace) instead of a temporary one.

use bus_schema::{decode_sample, RunId, RunKeys, StepEvents};
use serde_json::json;
use std::collections::BTreeMap;
use std::time::Duration;
use test_support::procs::{d2a, free_endpoint};
use test_support::scripted_llm::{ScriptedLlm, Seen};

struct Args {
    /// Run on the embedded model instead of the stand-in.
    embedded: bool,
    /// The d2a binary to run (another build, to compare before and after a change in one sitting).
    d2a: Option<String>,
    latency_ms: u64,
    steps: u32,
    scenario: String,
    json: String,
    /// Where to write every call the stand-in saw (arrival, answer, caller, schema), one JSON line each.
    calls: Option<String>,
    /// Where to keep the run's directory (logs, journals, trace); a temporary one otherwise.
    out: Option<std::path::PathBuf>,
    extra: Vec<String>,
}

fn args() -> Args {
    let mut a = Args {
        embedded: false,
        d2a: None,
        latency_ms: 200,
        steps: 6,
        scenario: concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml").to_owned(),
        json: "bench.json".into(),
        calls: None,
        out: None,
        extra: Vec::new(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().unwrap_or_else(|| panic!("{flag} needs a value"));
        match flag.as_str() {
            "--embedded" => a.embedded = true,
            "--d2a" => a.d2a = Some(value()),
            "--latency-ms" => a.latency_ms = value().parse().expect("a number of milliseconds"),
            "--steps" => a.steps = value().parse().expect("a number of steps"),
            "--scenario" => a.scenario = value(),
            "--json" => a.json = value(),
            "--calls" => a.calls = Some(value()),
            "--out" => a.out = Some(value().into()),
            other => a.extra.push(other.to_owned()), // passed to d2a run (e.g. --width 1)
        }
    }
    a
}

/// The calls of each step, in order, told apart by the GM's resolutions: every step ends with the GM
/// resolving its actions (`resolve` calls, after every action is in), and the next step's calls come only
/// after, so a step's calls run up to the end of its resolutions. Cutting at the times the bench read the
/// step events instead put the first calls of a step in the step before whenever an agent started thinking
/// before the bench's subscriber had read the event (seen: per-step counts that varied from run to run of
/// one seed). The calls after the last resolutions are the closing turn's.
fn calls_by_step(seen: &[Seen]) -> Vec<Vec<&Seen>> {
    let mut sorted: Vec<&Seen> = seen.iter().collect();
    sorted.sort_by_key(|s| s.arrived);
    let mut steps: Vec<Vec<&Seen>> = vec![Vec::new()];
    let mut resolving = false;
    for call in sorted {
        let resolution = call.schema == "resolve";
        if resolving && !resolution {
            steps.push(Vec::new());
        }
        resolving = resolution;
        steps.last_mut().expect("one step at least").push(call);
    }
    steps
}

/// The step's critical path through its calls: the chain of calls, each starting after the one before it
/// was answered, with the most model time (the double's time from a call's arrival to its answer). Returns
/// that chain's length in calls and its model time; the rest of the step's wall time is ours. Calls are
/// linked by their times alone (even across processes), which finds every real chain of dependent calls
/// and chains of calls that merely followed each other too: this is at least the model time of the real
/// chain, and the overhead at most what it says.
fn critical_path(calls: &[&Seen]) -> (usize, Duration) {
    let mut sorted: Vec<&&Seen> = calls.iter().collect();
    sorted.sort_by_key(|s| s.arrived);
    // For each call, the best chain ending with it: (model time, calls).
    let mut best: Vec<(Duration, usize)> = Vec::with_capacity(sorted.len());
    for (j, call) in sorted.iter().enumerate() {
        // A call never answered (its caller gave up) has no model time and nothing waited on it.
        let own = call.answered.map_or(Duration::ZERO, |a| a.saturating_sub(call.arrived));
        let before = (0..j)
            .filter(|&i| sorted[i].answered.is_some_and(|a| a <= call.arrived))
            .map(|i| best[i])
            .max()
            .unwrap_or((Duration::ZERO, 0));
        best.push((before.0 + own, before.1 + 1));
    }
    best.into_iter().max().map_or((0, Duration::ZERO), |(time, n)| (n, time))
}

/// Which of a step's calls each call waited on, read off the run's times (a heuristic): a participant's
/// call waited on its own calls answered before it arrived, and the GM's also on every agent's calls
/// answered before (it resolves the actions those calls decided). At 200 ms a call, calls fall in levels
/// 200 ms apart, so the levels come out right, but a call also seems to wait on its caller's other calls of
/// the level before (a re-rating on every check, not only its own), which can only lengthen the replay;
/// waits between agents over the bus, which would only shorten it, do not occur within a step of the
/// party. At 0 ms, calls that merely queued behind others would look dependent, so the bench reads
/// dependencies only from a run with latency.
fn waited_on(sorted: &[&Seen]) -> Vec<Vec<usize>> {
    let callers: Vec<String> = sorted.iter().map(|c| caller(c)).collect();
    (0..sorted.len())
        .map(|j| {
            (0..j)
                .filter(|&i| sorted[i].answered.is_some_and(|a| a <= sorted[j].arrived))
                .filter(|&i| callers[i] == callers[j] || callers[j] == "gm")
                .collect()
        })
        .collect()
}

/// The step's instant floor: the least time this machine takes to make the step's calls, with the
/// dependencies they had in the run ([`waited_on`]), over HTTP to an instant double with nothing of ours
/// around them (no prompts built, no bus, no journal, no parsing): a bare HTTP client posts the bodies
/// the run's double saw to `instant` (a second double, answering at once, on the same two cores as the
/// party's), each call from a task of its own as soon as the calls it waited on are answered; after the
/// run, on an otherwise idle machine, the best of five tries. Returns the floor's wall time and its model
/// time on the critical path (the instant double's own time): the difference is the least orchestration
/// overhead a build making these calls, so ordered, over HTTP to this double here could have.
async fn instant_floor(http: &reqwest::Client, instant: &ScriptedLlm, calls: &[&Seen]) -> (Duration, Duration) {
    use futures::future::{join_all, BoxFuture, FutureExt, Shared};
    use std::sync::Arc;
    let mut sorted: Vec<&Seen> = calls.to_vec();
    sorted.sort_by_key(|s| s.arrived);
    let deps = waited_on(&sorted);
    let url = format!("{}/chat/completions", instant.url().trim_end_matches('/'));
    // The bodies are the run's; each task gets its own (serialized by the client once its turn comes).
    let bodies: Vec<Arc<serde_json::Value>> = sorted.iter().map(|c| Arc::new(c.body.clone())).collect();
    let mut best: Option<(Duration, Duration)> = None;
    for _ in 0..5 {
        let before = instant.served();
        let started = std::time::Instant::now();
        let mut posts: Vec<Shared<BoxFuture<'static, ()>>> = Vec::with_capacity(sorted.len());
        for (body, deps) in bodies.iter().zip(&deps) {
            let waits: Vec<_> = deps.iter().map(|&d| posts[d].clone()).collect();
            let (http, url, body) = (http.clone(), url.clone(), body.clone());
            // A task of its own, so that the client's work on a fan-out spreads over both cores as the
            // party's processes spread theirs.
            let post = tokio::spawn(async move {
                join_all(waits).await;
                let response = http.post(&url).json(&*body).send().await.expect("the instant double answers");
                response.bytes().await.expect("an answer body");
            });
            posts.push(async move { post.await.expect("a replayed call does not panic") }.boxed().shared());
        }
        join_all(posts).await;
        let wall = started.elapsed();
        let replayed = instant.seen_since(before);
        let replayed: Vec<&Seen> = replayed.iter().collect();
        let (_, model) = critical_path(&replayed);
        if best.is_none_or(|(w, m)| wall.saturating_sub(model) < w.saturating_sub(m)) {
            best = Some((wall, model));
        }
    }
    best.unwrap_or_default()
}

/// Who made a call, read off its system message (each participant kind opens its own way).
fn caller(call: &Seen) -> String {
    let system = call.body["messages"][0]["content"].as_str().unwrap_or("");
    let name_after = |prefix: &str| {
        system.strip_prefix(prefix).map(|rest| rest.split([',', ' ', '.']).next().unwrap_or("").to_owned())
    };
    if system.starts_with("You are the Game Master") {
        "gm".to_owned()
    } else {
        name_after("You are simulating ").or_else(|| name_after("You play ")).unwrap_or_else(|| "?".to_owned())
    }
}

fn prompt_chars(call: &Seen) -> usize {
    call.body["messages"].as_array().map_or(0, |ms| ms.iter().map(|m| m["content"].as_str().map_or(0, str::len)).sum())
}

/// Seconds as milliseconds for the table, or "-" where the bench did not measure it.
fn ms(seconds: &serde_json::Value) -> String {
    seconds.as_f64().map_or_else(|| "-".to_owned(), |s| format!("{:.2}", s * 1e3))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        0.0
    } else {
        v[v.len() / 2]
    }
}

/// Where the run goes: `--out DIR` if given (it must be empty: a run already there would be resumed, and
/// its cache would answer the calls), else the temporary directory.
fn out_dir<'a>(a: &'a Args, temporary: &'a tempfile::TempDir) -> &'a std::path::Path {
    match a.out.as_deref() {
        Some(dir) => {
            let empty = std::fs::read_dir(dir).map_or(true, |mut entries| entries.next().is_none());
            assert!(empty, "--out {}: the directory is not empty (a run there would be resumed)", dir.display());
            dir
        }
        None => temporary.path(),
    }
}

fn d2a_command(a: &Args) -> std::process::Command {
    match &a.d2a {
        Some(path) => std::process::Command::new(path),
        None => d2a(),
    }
}

/// Runs the party (`d2a run`, run id `bench`, seed 1) into `out` with `backend` adding the model options,
/// and returns when each step's events arrived on `clock`, once `d2a run` has ended well.
async fn run_party(
    a: &Args,
    out: &std::path::Path,
    clock: impl Fn() -> Duration,
    backend: impl FnOnce(&mut std::process::Command),
) -> BTreeMap<u32, Duration> {
    let endpoint = free_endpoint();
    let mut run = tokio::process::Command::from({
        let mut c = d2a_command(a);
        c.arg("run").arg(&a.scenario).args(["--steps", &a.steps.to_string(), "--seed", "1", "--run-id", "bench"]);
        c.arg("--out").arg(out).args(["--listen", &endpoint]);
        backend(&mut c);
        c.args(&a.extra).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
        c
    });
    let mut child = run.spawn().expect("start d2a run");
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.expect("a session");
    let events = session
        .declare_subscriber(RunKeys::new(RunId::new("bench").unwrap()).event())
        .await
        .expect("subscribe to the events");
    let mut resolved: BTreeMap<u32, Duration> = BTreeMap::new();
    loop {
        tokio::select! {
            sample = events.recv_async() => {
                let Ok(sample) = sample else { break };
                let Ok(ev) = decode_sample::<StepEvents>(&sample) else { continue };
                if ev.finished {
                    break;
                }
                resolved.entry(ev.step).or_insert_with(&clock);
            }
            // A run that fails never announces its end: say so instead of waiting for ever.
            status = child.wait() => panic!("d2a run ended before the run finished ({status:?}); --out DIR keeps its logs"),
        }
    }
    assert!(child.wait().await.expect("d2a run ends").success(), "d2a run failed");
    resolved
}

/// The party on the embedded model: wall time per step (between the GM's step events, on this clock),
/// and each participant's calls, tokens and model time per purpose from the trace. A fresh cache, so
/// nothing is answered from an earlier run.
async fn embedded(a: &Args) {
    let temporary = tempfile::tempdir().expect("a temporary directory");
    let out = out_dir(a, &temporary);
    let models = concat!(env!("CARGO_MANIFEST_DIR"), "/../models");
    let started = std::time::Instant::now();
    let resolved = run_party(
        a,
        out,
        || started.elapsed(),
        |c| {
            // By the environment, not --model-dir: builds older than that flag read the variable too.
            c.env("D2A_MODEL_DIR", models).arg("--cache-dir").arg(out.join("cache"));
        },
    )
    .await;
    let total = started.elapsed();
    let trace = std::fs::read_to_string(out.join("bench/trace.jsonl")).expect("the trace");
    let records: Vec<serde_json::Value> = trace.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    let mut rows = Vec::new();
    let mut from = Duration::ZERO;
    for (step, until) in &resolved {
        let mut by: BTreeMap<String, serde_json::Value> = BTreeMap::new();
        let (mut calls, mut prompt_tokens, mut completion_tokens) = (0u64, 0u64, 0u64);
        for r in records.iter().filter(|r| r["step"].as_u64() == Some(u64::from(*step))) {
            let who = r["agent"].as_str().unwrap_or("?");
            for (purpose, u) in r["llm"]["by_purpose"].as_object().into_iter().flatten() {
                calls += u["calls"].as_u64().unwrap_or(0);
                prompt_tokens += u["prompt_tokens"].as_u64().unwrap_or(0);
                completion_tokens += u["completion_tokens"].as_u64().unwrap_or(0);
                by.insert(format!("{who}/{purpose}"), u.clone());
            }
        }
        let wall = until.saturating_sub(from);
        rows.push(json!({"step": step, "wall_s": wall.as_secs_f64(), "calls": calls, "prompt_tokens": prompt_tokens,
                         "completion_tokens": completion_tokens, "by_purpose": by}));
        from = *until;
    }
    println!(
        "embedded model, {} steps ({}), {:.1} s in all (start-up and model load in step 1)",
        a.steps,
        a.scenario,
        total.as_secs_f64()
    );
    println!("{:>4} {:>8} {:>6} {:>14} {:>18}", "step", "wall s", "calls", "prompt tokens", "completion tokens");
    for r in &rows {
        println!(
            "{:>4} {:>8.1} {:>6} {:>14} {:>18}",
            r["step"],
            r["wall_s"].as_f64().unwrap(),
            r["calls"],
            r["prompt_tokens"],
            r["completion_tokens"]
        );
    }
    let col = |k: &str| rows.iter().map(|r| r[k].as_f64().unwrap()).collect::<Vec<_>>();
    let medians = json!({"wall_s": median(col("wall_s")), "calls": median(col("calls")),
                         "prompt_tokens": median(col("prompt_tokens")), "total_s": total.as_secs_f64()});
    println!("median: {medians}");
    for r in &rows {
        println!("step {} agents' calls by purpose: {}", r["step"], r["by_purpose"]);
    }
    let report = json!({"embedded": true, "steps": rows, "median": medians});
    std::fs::write(&a.json, serde_json::to_vec_pretty(&report).unwrap()).expect("write the JSON");
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let a = args();
    if a.embedded {
        embedded(&a).await;
        return;
    }
    let latency = Duration::from_millis(a.latency_ms);
    let llm = ScriptedLlm::start_with_latency(latency);
    let temporary = tempfile::tempdir().expect("a temporary directory");
    let out = out_dir(&a, &temporary);
    // When each step's events arrived, on the double's clock.
    let resolved = run_party(
        &a,
        out,
        || llm.now(),
        |c| {
            c.args(["--llm", "openai", "--base-url", llm.url()]);
        },
    )
    .await;
    let seen = llm.seen();
    if let Some(path) = &a.calls {
        let lines: String = seen
            .iter()
            .map(|c| {
                let line = json!({"arrived_ms": c.arrived.as_secs_f64() * 1e3,
                           "answered_ms": c.answered.map(|a| a.as_secs_f64() * 1e3),
                           "caller": caller(c), "schema": c.schema});
                format!("{line}\n")
            })
            .collect();
        std::fs::write(path, lines).expect("write the calls");
    }
    let by_step = calls_by_step(&seen);
    assert!(
        by_step.len() >= resolved.len(),
        "{} steps resolved but {} groups of calls told apart by their resolutions",
        resolved.len(),
        by_step.len()
    );
    let first = seen.iter().map(|s| s.arrived).min().unwrap_or(Duration::ZERO);
    let http = reqwest::Client::new();
    let instant = (a.latency_ms > 0).then(ScriptedLlm::start);
    let mut rows = Vec::new();
    let mut from = first;
    for (step, calls) in resolved.keys().zip(by_step) {
        // The step ends when its last resolution is answered (on the double's own clock).
        let until = calls.iter().filter_map(|c| c.answered).max().unwrap_or(from);
        // (participant, purpose) -> (calls, prompt characters)
        let mut purposes: BTreeMap<String, (usize, usize)> = BTreeMap::new();
        for c in &calls {
            let name = if c.schema.is_empty() { "prose".to_owned() } else { c.schema.clone() };
            let entry = purposes.entry(format!("{}/{name}", caller(c))).or_default();
            entry.0 += 1;
            entry.1 += prompt_chars(c);
        }
        let purposes: BTreeMap<String, serde_json::Value> =
            purposes.into_iter().map(|(k, (n, chars))| (k, json!({"calls": n, "prompt_chars": chars}))).collect();
        let chars: usize = calls.iter().map(|c| prompt_chars(c)).sum();
        let (chain, model_time) = critical_path(&calls);
        let floor = match &instant {
            Some(instant) => Some(instant_floor(&http, instant, &calls).await),
            None => None,
        };
        let wall = until.saturating_sub(from);
        let overhead = wall.as_secs_f64() - model_time.as_secs_f64();
        rows.push(json!({"step": step, "wall_s": wall.as_secs_f64(), "calls": calls.len(), "by_purpose": purposes,
                         "chain": chain, "model_s": model_time.as_secs_f64(), "prompt_chars": chars,
                         "overhead_s": overhead,
                         "instant_floor_s": floor.map(|(w, _)| w.as_secs_f64()),
                         "least_overhead_s": floor.map(|(w, m)| w.as_secs_f64() - m.as_secs_f64())}));
        from = until;
    }
    println!("latency {} ms, {} steps ({})", a.latency_ms, a.steps, a.scenario);
    println!(
        "{:>4} {:>8} {:>6} {:>6} {:>9} {:>12} {:>11} {:>16} {:>17}",
        "step",
        "wall s",
        "calls",
        "chain",
        "model s",
        "prompt chars",
        "overhead ms",
        "instant floor ms",
        "least overhead ms"
    );
    for r in &rows {
        println!(
            "{:>4} {:>8.3} {:>6} {:>6} {:>9.4} {:>12} {:>11.2} {:>16} {:>17}",
            r["step"],
            r["wall_s"].as_f64().unwrap(),
            r["calls"],
            r["chain"],
            r["model_s"].as_f64().unwrap(),
            r["prompt_chars"],
            r["overhead_s"].as_f64().unwrap() * 1e3,
            ms(&r["instant_floor_s"]),
            ms(&r["least_overhead_s"])
        );
    }
    let col = |k: &str| rows.iter().map(|r| r[k].as_f64().unwrap()).collect::<Vec<_>>();
    let medians = json!({"wall_s": median(col("wall_s")), "calls": median(col("calls")), "chain": median(col("chain")),
                         "model_s": median(col("model_s")), "prompt_chars": median(col("prompt_chars")), "overhead_s": median(col("overhead_s")),
                         "instant_floor_s": instant.as_ref().map(|_| median(col("instant_floor_s"))),
                         "least_overhead_s": instant.as_ref().map(|_| median(col("least_overhead_s")))});
    println!("median: {medians}");
    // The reference implementation at 200 ms a call (figures from the issue that asked for this bench:
    // 14-15 s a step, about 108 calls of which 72 in sequence, 310k prompt characters).
    if a.latency_ms == 200 {
        let ratio = |k: &str, reference: f64| medians[k].as_f64().unwrap_or(0.0) / reference;
        println!(
            "against the reference at 200 ms: wall {:.2}x (of 14.5 s), calls {:.2}x (of 108), chain {:.2}x (of 72), prompt chars {:.2}x (of 310k)",
            ratio("wall_s", 14.5),
            ratio("calls", 108.0),
            ratio("chain", 72.0),
            ratio("prompt_chars", 310_000.0)
        );
    }
    for r in &rows {
        println!("step {} calls by purpose: {}", r["step"], r["by_purpose"]);
    }
    let report = json!({"latency_ms": a.latency_ms, "steps": rows, "median": medians});
    std::fs::write(&a.json, serde_json::to_vec_pretty(&report).unwrap()).expect("write the JSON");
}
