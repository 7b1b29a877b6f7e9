//! A one-step party through a real OpenAI-compatible server: llama-cpp-python's server on 127.0.0.1
//! serving the same SmolLM2 GGUF the embedded backend uses. CI installs the server (`.ci/run`).
//!
//! The test is ignored by default, so that where the server is not installed cargo reports it as ignored
//! rather than as passed; `.ci/run` installs the server and then runs it with `--ignored`. When run, a
//! missing server is a failure, not a skip.

use serde_json::Value;
use test_support::llama_server::{available, model_dir, LlamaServer};
use test_support::procs::{d2a, free_endpoint};

#[test]
#[ignore = "needs python3 -m llama_cpp.server (pip install 'llama-cpp-python[server]'); run with --ignored"]
fn a_one_step_party_through_llama_cpp_server() {
    assert!(
        available(),
        "python3 -m llama_cpp.server is not installed (pip install 'llama-cpp-python[server]'; .ci/run does)"
    );
    // The shipped GGUF, fetched by the embedded backend's setup.
    let prepared = llm::embedded::setup::ensure_model(&model_dir()).expect("model setup");
    let shipped = prepared.with_file_name(llm::embedded::setup::SHIPPED);
    let out = tempfile::tempdir().unwrap();
    let server = LlamaServer::start(&shipped, &out.path().join("llama-server.log"));

    let output = d2a()
        .arg("run")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml"))
        .args(["--steps", "1", "--seed", "9", "--run-id", "real-server", "--out"])
        .arg(out.path())
        .args(["--llm", "openai", "--base-url", &server.url, "--model", "smollm2", "--listen", &free_endpoint()])
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let trace: Vec<Value> = std::fs::read_to_string(out.path().join("real-server/trace.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(trace.len(), 3, "one step, three participants");
    for r in &trace {
        assert!(!r["action"].as_str().unwrap().trim().is_empty(), "{r}");
        assert!(!r["outcome"].as_str().unwrap().trim().is_empty(), "{r}");
        assert!(r["llm"]["calls"].as_u64().unwrap() > 0, "{r}");
    }
    let alice = trace.iter().find(|r| r["agent"] == "Alice").unwrap();
    assert_eq!(alice["desires"].as_object().unwrap().len(), 10);
    assert!(alice["llm"]["prompt_tokens"].as_u64().unwrap() > 0, "the server reported token usage");
}
