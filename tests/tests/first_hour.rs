//! A new user's first hour (issue 12): output that tells without a terminal, a taken port that is worked
//! around or named, commands that say what they wait for and give up, and a model server that does not
//! answer (or a participant misconfigured) failing the run at once instead of after every restart.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;
use test_support::procs::{d2a, free_endpoint, start_router};
use test_support::scripted_llm::ScriptedLlm;

fn scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml")
}

fn dave() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/npcs/dave.toml")
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// `d2a run` of the outdoor party against the scripted model, output piped (so not a terminal).
fn run(llm: &ScriptedLlm, out: &Path, run_id: &str, steps: u32, extra: &[&str]) -> Output {
    d2a()
        .arg("run")
        .arg(scenario())
        .args(["--steps", &steps.to_string(), "--seed", "5", "--run-id", run_id, "--out"])
        .arg(out)
        .args(["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"])
        .args(extra)
        .output()
        .expect("run d2a")
}

fn meta(run_dir: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(run_dir.join("meta.json")).expect("meta.json")).expect("meta is JSON")
}

#[test]
fn a_piped_run_prints_each_step_and_every_action_and_outcome() {
    // Each model call takes a while, so that steps last long enough for heartbeats.
    let llm = ScriptedLlm::start_with_latency(std::time::Duration::from_millis(100));
    let out = tempfile::tempdir().unwrap();
    let output = run(&llm, out.path(), "piped", 2, &["--listen", &free_endpoint(), "--heartbeat-secs", "1"]);
    let err = stderr(&output);
    assert!(output.status.success(), "{err}");
    assert!(err.contains("step 1/2 begins (09:00 AM to 09:20 AM)"), "{err}");
    assert!(err.contains("step 2/2 begins (09:20 AM to 09:40 AM)"), "{err}");
    let trace = std::fs::read_to_string(out.path().join("piped/trace.jsonl")).unwrap();
    let records: Vec<Value> = trace.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(records.len(), 6);
    for r in &records {
        let start = r["start"].as_str().unwrap();
        let action = format!("[{start}] {}: {}", r["agent"].as_str().unwrap(), r["action"].as_str().unwrap());
        let outcome = format!("[{start}]   -> {}", r["outcome"].as_str().unwrap());
        assert!(err.contains(&action), "the output holds {action:?}:\n{err}");
        assert!(err.contains(&outcome), "the output holds {outcome:?}:\n{err}");
    }
    // The final publication repeats the last step with `finished`: it is not printed twice.
    let last = &records.iter().find(|r| r["step"] == 2 && r["agent"] == "Alice").unwrap();
    let line = format!("[09:20 AM] Alice: {}", last["action"].as_str().unwrap());
    assert_eq!(err.matches(&line).count(), 1, "{err}");
    // A heartbeat names whoever is still at work, with the phase its telemetry gives.
    assert!(err.lines().any(|l| l.starts_with("step ") && l.contains("still thinking: ")), "{err}");
}

#[test]
fn a_taken_default_port_moves_the_router_and_a_taken_listen_is_an_error_naming_it() {
    // Hold 7447 ourselves (if something else already holds it, the path under test is the same).
    let _holder = std::net::TcpListener::bind("127.0.0.1:7447");
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let output = run(&llm, out.path(), "moved", 1, &[]);
    let err = stderr(&output);
    assert!(output.status.success(), "{err}");
    assert!(err.contains("tcp/127.0.0.1:7447 is taken"), "{err}");
    let endpoint = meta(&out.path().join("moved"))["endpoint"].as_str().unwrap().to_owned();
    assert!(endpoint.starts_with("tcp/127.0.0.1:") && endpoint != "tcp/127.0.0.1:7447", "{endpoint}");
    assert!(err.contains(&format!("the router listens at {endpoint} instead")), "{err}");

    let output = run(&llm, out.path(), "refused", 1, &["--listen", "tcp/127.0.0.1:7447"]);
    let err = stderr(&output);
    assert!(!output.status.success());
    assert!(err.contains("--listen tcp/127.0.0.1:7447") && err.contains("already in use"), "{err}");
    assert!(!out.path().join("refused").exists(), "a run that never started leaves no directory");
}

#[test]
fn commands_that_need_a_router_say_so_and_give_up() {
    let nobody = free_endpoint();
    let tap = d2a().args(["tap", "--connect", &nobody, "--run", "r1", "--wait-secs", "2"]).output().unwrap();
    assert!(!tap.status.success());
    assert!(stderr(&tap).contains("waiting for a router at"), "{}", stderr(&tap));
    assert!(stderr(&tap).contains(&format!("no router at {nobody} within 2 s")), "{}", stderr(&tap));

    let join =
        d2a().arg("join").arg(dave()).args(["--connect", &nobody, "--run", "r1", "--wait-secs", "2"]).output().unwrap();
    assert!(!join.status.success());
    assert!(stderr(&join).contains(&format!("no router at {nobody}")), "{}", stderr(&join));

    let out = tempfile::tempdir().unwrap();
    let llm = ScriptedLlm::start();
    let party = run(&llm, out.path(), "lonely", 1, &["--connect", &nobody, "--wait-secs", "2"]);
    assert!(!party.status.success());
    assert!(stderr(&party).contains(&format!("no router at {nobody}")), "{}", stderr(&party));
    assert!(!out.path().join("lonely").exists(), "a run that never started leaves no directory");
}

#[test]
fn a_wrong_run_id_is_said_after_the_time_out() {
    let endpoint = free_endpoint();
    let _router = start_router(&endpoint);
    let tap = d2a()
        .args(["tap", "--connect", &endpoint, "--run", "nosuchrun", "--until-finished", "--wait-secs", "2"])
        .output()
        .unwrap();
    assert!(!tap.status.success());
    let err = stderr(&tap);
    assert!(err.contains("waiting for the GM of run nosuchrun"), "{err}");
    assert!(err.contains(&format!("no GM of run nosuchrun answered at {endpoint} within 2 s")), "{err}");

    let join = d2a()
        .arg("join")
        .arg(dave())
        .args(["--connect", &endpoint, "--run", "nosuchrun", "--wait-secs", "2"])
        .output()
        .unwrap();
    assert!(!join.status.success());
    assert!(stderr(&join).contains("no GM of run nosuchrun"), "{}", stderr(&join));
}

#[test]
fn a_finished_run_is_said_at_once_by_tap_and_refused_by_join() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let output = run(&llm, out.path(), "over", 1, &["--listen", &free_endpoint()]);
    assert!(output.status.success(), "{}", stderr(&output));
    let dir = out.path().join("over");
    assert_eq!(meta(&dir)["status"], "finished");

    let tap = d2a().args(["tap", "--until-finished", "--run-dir"]).arg(&dir).output().unwrap();
    assert!(tap.status.success(), "{}", stderr(&tap));
    assert!(stderr(&tap).contains("run over is finished"), "{}", stderr(&tap));

    let join = d2a().arg("join").arg(dave()).arg("--run-dir").arg(&dir).output().unwrap();
    assert!(!join.status.success());
    assert!(stderr(&join).contains("run over is finished"), "{}", stderr(&join));
}

#[test]
fn a_model_server_that_refuses_connections_fails_the_run_before_it_starts() {
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let url = format!("http://127.0.0.1:{closed}/v1");
    let out = tempfile::tempdir().unwrap();
    let output = d2a()
        .arg("run")
        .arg(scenario())
        .args(["--steps", "1", "--run-id", "refused", "--listen", &free_endpoint(), "--out"])
        .arg(out.path())
        .args(["--llm", "openai", "--base-url", &url])
        .output()
        .unwrap();
    let err = stderr(&output);
    assert!(!output.status.success());
    assert!(err.contains(&format!("connection refused at {url}/models")), "{err}");
    assert!(!err.contains("restart"), "nothing was started, so nothing restarted: {err}");
    assert!(!out.path().join("refused").exists(), "a run that never started leaves no directory");
}

#[test]
fn a_participant_with_a_configuration_error_is_not_restarted() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    // `d2a run` passes --initial through; the agents refuse it as a bad argument.
    let output = run(&llm, out.path(), "misconfigured", 1, &["--listen", &free_endpoint(), "--initial", "bogus"]);
    let err = stderr(&output);
    assert!(!output.status.success());
    assert!(err.contains("configuration error (exit code 78), which no restart can fix"), "{err}");
    assert!(err.contains("expected scenario, random or fixed:V"), "the agent's log tail is shown: {err}");
    let meta = meta(&out.path().join("misconfigured"));
    assert_eq!(meta["status"], "failed");
    assert_eq!(meta["restarts"], serde_json::json!([]), "{meta}");
}
