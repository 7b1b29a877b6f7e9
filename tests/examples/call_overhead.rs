//! BENCHMARK HARNESS: what one model call costs the caller beyond the model, against the instant scripted
//! TEST DOUBLE: `LlmClient::json_checked` calls one after another (a check prompt of about 3,000
//! characters), with and without the completion cache, and the double's own time per call, and a call the
//! cache answers (no HTTP at all: only our own work); and, as the
//! floor under them, the same request body posted with a bare HTTP client (no client logic of ours).
//!
//! Run by hand (no timing is asserted anywhere):
//!   cargo run -p d2a-tests --example call_overhead -- [calls, default 300]

use llm::client::ClientOptions;
use llm::{ChatMessage, CompletionCache, LlmClient, OpenAiBackend, Purpose, Schema};
use serde_json::json;
use std::sync::Arc;
use std::time::{Duration, Instant};
use test_support::scripted_llm::ScriptedLlm;

/// One check call of about 3,000 prompt characters, made unique by `tag` (so the cache never answers it).
async fn check_call(client: &LlmClient, tag: &str) {
    let schema = Schema::new(
        "check",
        json!({"type": "object", "properties": {"answer": {"type": "string", "enum": ["a", "b"]}}, "required": ["answer"]}),
    );
    let system = "You are simulating Alice, a guest at an outdoor party. ".repeat(20);
    let user = format!(
        "{tag}. A rating set Alice's hunger from 3 to 4.\n{}",
        "The event: Alice gets a fresh orange juice at the juice bars. ".repeat(25)
    );
    let messages = vec![ChatMessage::system(system), ChatMessage::user(user)];
    let _: serde_json::Value = client
        .json_checked(Purpose::Check, messages, &schema, 16, |_: &serde_json::Value| Ok(()))
        .await
        .expect("an answer");
}

/// Mean time of `calls` bare HTTP posts of a check call's body, one after another: the transport's own cost
/// (the HTTP client, the loopback, the double), which no work of ours can go below.
async fn measure_bare(llm: &ScriptedLlm, calls: usize, salt: &str) -> Duration {
    let http = reqwest::Client::new();
    let url = format!("{}/chat/completions", llm.url().trim_end_matches('/'));
    let system = "You are simulating Alice, a guest at an outdoor party. ".repeat(20);
    let started = Instant::now();
    for i in 0..calls {
        let user = format!(
            "{salt} call {i}. A rating set Alice's hunger from 3 to 4.\n{}",
            "The event: Alice gets a fresh orange juice at the juice bars. ".repeat(25)
        );
        let body = json!({
            "model": "scripted",
            "messages": [{"role": "system", "content": system}, {"role": "user", "content": user}],
            "max_tokens": 16,
            "temperature": 0.0,
            "response_format": {"type": "json_schema", "json_schema": {"name": "check", "strict": true,
                "schema": {"type": "object", "properties": {"answer": {"type": "string", "enum": ["a", "b"]}}}}},
        });
        let response = http.post(&url).json(&body).send().await.expect("the double answers");
        assert!(response.status().is_success(), "the double answered {}", response.status());
        response.bytes().await.expect("an answer body");
    }
    started.elapsed() / calls as u32
}

/// Mean time of `calls` calls made one after another, and the double's mean time for them.
async fn measure(llm: &ScriptedLlm, client: &LlmClient, calls: usize, salt: &str) -> (Duration, Duration) {
    let before = llm.served();
    let started = Instant::now();
    for i in 0..calls {
        check_call(client, &format!("{salt} call {i}")).await;
    }
    let wall = started.elapsed() / calls as u32;
    let inside: Duration =
        llm.seen_since(before).iter().filter_map(|s| s.answered.map(|a| a.saturating_sub(s.arrived))).sum();
    (wall, inside / calls as u32)
}

/// Mean time of `rounds` rounds of `width` calls sent together (as a step's fan-outs send them).
async fn measure_together(client: &LlmClient, width: usize, rounds: usize, salt: &str) -> Duration {
    let started = Instant::now();
    for round in 0..rounds {
        let tags: Vec<String> = (0..width).map(|i| format!("{salt} round {round} call {i}")).collect();
        futures::future::join_all(tags.iter().map(|tag| check_call(client, tag))).await;
    }
    started.elapsed() / rounds as u32
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let calls: usize = std::env::args().nth(1).map_or(300, |n| n.parse().expect("a number of calls"));
    let llm = ScriptedLlm::start();
    let dir = tempfile::tempdir().expect("a temporary directory");
    let backend =
        Arc::new(OpenAiBackend::new(llm.url(), "scripted", None, Duration::from_secs(10)).expect("a backend"));
    // As many in flight as `d2a run` allows by default, so that ten sent together are ten in flight.
    let options = ClientOptions { concurrency: 16, ..ClientOptions::default() };
    let plain = LlmClient::new(backend.clone(), options.clone());
    let cached = LlmClient::new(
        backend,
        ClientOptions { cache: Some(CompletionCache::new(dir.path().join("cache"))), ..options },
    );
    measure(&llm, &plain, 20, "warm-up").await;
    for round in 1..=2 {
        let bare = measure_bare(&llm, calls, &format!("bare {round}")).await;
        println!("bare HTTP:  {:>7.1} us a call (the same body, no client of ours)", bare.as_secs_f64() * 1e6);
        let (wall, inside) = measure(&llm, &plain, calls, &format!("plain {round}")).await;
        println!(
            "no cache:   {:>7.1} us a call, of which {:>6.1} us in the double",
            wall.as_secs_f64() * 1e6,
            inside.as_secs_f64() * 1e6
        );
        let (wall, inside) = measure(&llm, &cached, calls, &format!("cached {round}")).await;
        println!(
            "with cache: {:>7.1} us a call, of which {:>6.1} us in the double",
            wall.as_secs_f64() * 1e6,
            inside.as_secs_f64() * 1e6
        );
    }
    // A call the cache answers: the same call again, so nothing but our own work (the prompt's key, the
    // lookup, the answer's parse and check) is left of it.
    check_call(&cached, "hit").await;
    let before = llm.served();
    let started = Instant::now();
    for _ in 0..calls {
        check_call(&cached, "hit").await;
    }
    assert_eq!(llm.served(), before, "every call again was answered by the cache");
    println!(
        "cache hit:  {:>7.1} us a call (the same call again, no HTTP)",
        (started.elapsed() / calls as u32).as_secs_f64() * 1e6
    );
    for width in [1, 3, 6, 10] {
        let plain_t = measure_together(&plain, width, 50, &format!("together plain {width}")).await;
        let cached_t = measure_together(&cached, width, 50, &format!("together cached {width}")).await;
        let again_t = measure_together(&plain, width, 50, &format!("together plain again {width}")).await;
        println!(
            "{width:>2} together: {:>7.1} us a round without the cache, {:>7.1} us with it, {:>7.1} us without again",
            plain_t.as_secs_f64() * 1e6,
            cached_t.as_secs_f64() * 1e6,
            again_t.as_secs_f64() * 1e6
        );
    }
}
