//! The OpenAI-compatible client against the scripted HTTP test double: retries, re-asks, timeouts,
//! accounting and the completion cache, all over real HTTP on 127.0.0.1.

use llm::client::ClientOptions;
use llm::{ChatMessage, CompletionCache, LlmClient, LlmError, OpenAiBackend, Purpose, Schema};
use serde::Deserialize;
use serde_json::json;
use std::sync::Arc;
use std::time::Duration;
use test_support::scripted_llm::{Fault, ScriptedLlm};

#[derive(Debug, Deserialize)]
struct Choice {
    choice: usize,
}

fn client(llm: &ScriptedLlm, options: ClientOptions) -> LlmClient {
    let backend = OpenAiBackend::new(llm.url(), "scripted", None, options.timeout).unwrap();
    LlmClient::new(Arc::new(backend), options)
}

fn fast() -> ClientOptions {
    ClientOptions {
        timeout: Duration::from_secs(5),
        max_retries: 3,
        min_backoff: Duration::from_millis(10),
        ..ClientOptions::default()
    }
}

fn select_schema() -> Schema {
    Schema::new(
        "select",
        json!({"type": "object", "properties": {"choice": {"type": "integer"}}, "required": ["choice"]}),
    )
}

async fn ask(c: &LlmClient) -> Result<Choice, LlmError> {
    c.json(Purpose::Select, vec![ChatMessage::user("pick one")], &select_schema(), 16).await
}

fn calls(c: &LlmClient, purpose: &str) -> u64 {
    c.usage().iter().find(|u| u.purpose == purpose).map_or(0, |u| u.calls)
}

#[tokio::test(flavor = "multi_thread")]
async fn retries_429_and_500_then_succeeds() {
    let llm = ScriptedLlm::start();
    llm.inject([Fault::Status(429), Fault::Status(500)]);
    let c = client(&llm, fast());
    assert_eq!(ask(&c).await.unwrap().choice, 1);
    assert_eq!(llm.served(), 3, "two failures, then the answer");
    assert_eq!(calls(&c, "select"), 3, "every attempt is accounted");
    let usage = c.usage();
    let select = usage.iter().find(|u| u.purpose == "select").unwrap();
    assert_eq!((select.prompt_tokens, select.completion_tokens), (11, 7), "tokens as the server reported them");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_client_error_is_not_retried() {
    let llm = ScriptedLlm::start();
    llm.inject([Fault::Status(400)]);
    let err = ask(&client(&llm, fast())).await.unwrap_err();
    assert!(matches!(err, LlmError::Backend { attempts: 1, .. }), "{err}");
    assert!(err.to_string().contains("HTTP 400"), "{err}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_hang_past_the_timeout_is_retried() {
    let llm = ScriptedLlm::start();
    llm.inject([Fault::Hang(Duration::from_secs(3))]);
    let c = client(&llm, ClientOptions { timeout: Duration::from_millis(500), ..fast() });
    assert_eq!(ask(&c).await.unwrap().choice, 1);
    assert_eq!(calls(&c, "select"), 2, "the timed-out attempt and the answer");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_truncated_body_is_retried() {
    let llm = ScriptedLlm::start();
    llm.inject([Fault::Truncated]);
    let c = client(&llm, fast());
    assert_eq!(ask(&c).await.unwrap().choice, 1);
    assert_eq!(llm.served(), 2);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_schema_violating_answer_is_re_asked_with_the_reason() {
    let llm = ScriptedLlm::start();
    llm.inject([Fault::BadContent]);
    let c = client(&llm, fast());
    assert_eq!(ask(&c).await.unwrap().choice, 1);
    let seen = llm.seen();
    assert_eq!(seen.len(), 2, "one bad answer, one re-ask");
    let reask = seen[1].body["messages"].as_array().unwrap();
    assert_eq!(reask[1]["role"], "assistant", "the bad answer is shown back");
    assert!(reask[2]["content"].as_str().unwrap().contains("could not be used"), "{}", reask[2]);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_greedy_ask_is_re_asked_sampling_and_a_sampled_one_at_its_own_temperature() {
    for (first, again) in [(0.0, llm::client::REASK_TEMPERATURE), (0.5, 0.5)] {
        let llm = ScriptedLlm::start();
        llm.inject([Fault::BadContent]);
        let c = client(&llm, ClientOptions { temperature: first, ..fast() });
        assert_eq!(ask(&c).await.unwrap().choice, 1);
        let sent: Vec<f64> = llm.seen().iter().map(|s| s.body["temperature"].as_f64().unwrap()).collect();
        assert_eq!(sent.len(), 2);
        assert!((sent[0] - f64::from(first)).abs() < 1e-6 && (sent[1] - f64::from(again)).abs() < 1e-6, "{sent:?}");
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn two_bad_answers_are_a_clear_error() {
    let llm = ScriptedLlm::start();
    llm.inject([Fault::BadContent, Fault::BadContent]);
    let err = ask(&client(&llm, fast())).await.unwrap_err();
    assert!(matches!(err, LlmError::Malformed { purpose: "select", .. }), "{err}");
    assert!(err.to_string().contains("this is not json at all"), "the error shows the answer: {err}");
}

#[tokio::test(flavor = "multi_thread")]
async fn persistent_retries_give_up_with_the_count() {
    let llm = ScriptedLlm::start();
    llm.inject([Fault::Status(503), Fault::Status(503), Fault::Status(503), Fault::Status(503)]);
    let err = ask(&client(&llm, fast())).await.unwrap_err();
    assert!(matches!(err, LlmError::Backend { attempts: 4, .. }), "{err}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_dead_server_is_a_clear_error() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let backend =
        OpenAiBackend::new(&format!("http://127.0.0.1:{port}/v1"), "m", None, Duration::from_secs(1)).unwrap();
    let c = LlmClient::new(Arc::new(backend), ClientOptions { max_retries: 1, ..fast() });
    let err = ask(&c).await.unwrap_err();
    assert!(err.to_string().contains(&format!("127.0.0.1:{port}")), "the error names the server: {err}");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_cache_answers_reruns_and_replay_refuses_misses() {
    let llm = ScriptedLlm::start();
    let dir = tempfile::tempdir().unwrap();
    let cached = || ClientOptions { cache: Some(CompletionCache::new(dir.path())), seed: Some(3), ..fast() };
    let first = client(&llm, cached());
    assert_eq!(ask(&first).await.unwrap().choice, 1);
    assert_eq!(llm.served(), 1);
    let second = client(&llm, ClientOptions { replay: true, ..cached() });
    assert_eq!(ask(&second).await.unwrap().choice, 1, "answered from the cache");
    assert_eq!(llm.served(), 1, "no new request");
    let other_seed = client(&llm, ClientOptions { replay: true, seed: Some(4), ..cached() });
    let err = ask(&other_seed).await.unwrap_err();
    assert!(matches!(err, LlmError::ReplayMiss { .. }), "a different seed is a different key: {err}");
    assert_eq!(llm.served(), 1, "replay never calls the model");
}

#[tokio::test(flavor = "multi_thread")]
async fn ollama_native_chat_sends_the_schema_as_format_and_its_options() {
    let llm = ScriptedLlm::start();
    llm.inject([Fault::Status(500)]);
    let backend = llm::OllamaBackend::new(&llm.ollama_url(), "smollm2:135m", Duration::from_secs(5)).unwrap();
    let c = LlmClient::new(Arc::new(backend), ClientOptions { temperature: 0.3, seed: Some(42), ..fast() });
    assert_eq!(ask(&c).await.unwrap().choice, 1);
    assert_eq!(llm.served(), 2, "a 500 is retried on Ollama too");
    let seen = llm.seen();
    let body = &seen[1].body;
    assert_eq!(seen[1].schema, "select", "the schema travelled as format");
    assert_eq!(body["ollama_options"]["seed"], 42);
    assert_eq!(body["ollama_options"]["num_predict"], 16);
    assert!((body["ollama_options"]["temperature"].as_f64().unwrap() - 0.3).abs() < 1e-6);
    let usage = c.usage();
    let select = usage.iter().find(|u| u.purpose == "select").unwrap();
    assert_eq!((select.prompt_tokens, select.completion_tokens), (11, 7), "Ollama's eval counts are accounted");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_call_that_fails_its_checks_is_cached_so_a_rerun_and_replay_fail_it_the_same_way() {
    let llm = ScriptedLlm::start();
    let dir = tempfile::tempdir().unwrap();
    let cached = || ClientOptions { cache: Some(CompletionCache::new(dir.path())), seed: Some(3), ..fast() };
    llm.inject([Fault::BadContent, Fault::BadContent]);
    let err = ask(&client(&llm, cached())).await.unwrap_err();
    let LlmError::Malformed { reason, answer, .. } = err else { panic!("two bad answers fail the call: {err}") };
    let served = llm.served();
    // Its caller falls back (every participant's does), so replaying the run must reach the same failure,
    // not a miss; a rerun too, without asking the model.
    for options in [ClientOptions { replay: true, ..cached() }, cached()] {
        match ask(&client(&llm, options)).await.unwrap_err() {
            LlmError::Malformed { reason: r, answer: a, .. } => assert_eq!((r, a), (reason.clone(), answer.clone())),
            other => panic!("the bad answers were not replayed: {other}"),
        }
    }
    assert_eq!(llm.served(), served, "both answered from the cache");

    // A caller that stops on the failure (the evaluator) caches nothing of it: a rerun asks the model again.
    let dir = tempfile::tempdir().unwrap();
    let stopping = || ClientOptions {
        cache: Some(CompletionCache::new(dir.path())),
        cache_unusable: false,
        seed: Some(3),
        ..fast()
    };
    llm.inject([Fault::BadContent, Fault::BadContent]);
    assert!(matches!(ask(&client(&llm, stopping())).await.unwrap_err(), LlmError::Malformed { .. }));
    let replay = ask(&client(&llm, ClientOptions { replay: true, ..stopping() })).await.unwrap_err();
    assert!(matches!(replay, LlmError::ReplayMiss { .. }), "the bad answers were not cached: {replay}");
    assert_eq!(ask(&client(&llm, stopping())).await.unwrap().choice, 1, "the rerun asks the model again");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_re_asked_call_is_cached_whole_so_replay_takes_the_same_path() {
    let llm = ScriptedLlm::start();
    let dir = tempfile::tempdir().unwrap();
    let cached = || ClientOptions { cache: Some(CompletionCache::new(dir.path())), seed: Some(3), ..fast() };
    llm.inject([Fault::BadContent]);
    assert_eq!(ask(&client(&llm, cached())).await.unwrap().choice, 1, "the re-ask is usable");
    let served = llm.served();
    assert_eq!(ask(&client(&llm, ClientOptions { replay: true, ..cached() })).await.unwrap().choice, 1);
    assert_eq!(llm.served(), served, "replayed from the cache");
}

#[tokio::test(flavor = "multi_thread")]
async fn the_retry_budget_is_shared_by_every_call_of_a_process() {
    let llm = ScriptedLlm::start();
    llm.inject([Fault::Status(500), Fault::Status(500), Fault::Status(500), Fault::Status(500)]);
    let c = client(&llm, ClientOptions { retry_budget: 2, ..fast() });
    let err = ask(&c).await.unwrap_err();
    assert!(matches!(err, LlmError::RetryBudget { budget: 2, .. }), "{err}");
    assert_eq!(llm.served(), 3, "the first attempt and the two retries of the budget");
    let again = ask(&c.clone()).await.unwrap_err();
    assert!(matches!(again, LlmError::RetryBudget { .. }), "a clone shares the spent budget: {again}");
    assert!(again.to_string().contains("retry budget"), "{again}");
    assert_eq!(llm.served(), 4, "one attempt, no retry: the call failed fast");
}

#[tokio::test(flavor = "multi_thread")]
async fn an_oversized_response_body_is_refused() {
    let llm = ScriptedLlm::start();
    llm.inject([Fault::Content("x".repeat(llm::MAX_BODY_BYTES + 1))]);
    let c = client(&llm, fast());
    let err = ask(&c).await.unwrap_err();
    assert!(err.to_string().contains("larger than"), "{err}");
    assert_eq!(llm.served(), 1, "refused, not retried");
}
