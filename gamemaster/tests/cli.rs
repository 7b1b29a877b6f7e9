//! `d2a-gm` refuses bad arguments with a clear message, against the real binary.

use std::process::Command;

fn gm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_d2a-gm"))
}

#[test]
fn a_missing_scenario_is_named() {
    let out = gm().args(["--run", "r1", "--scenario", "nowhere.toml", "--llm", "openai"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cannot read nowhere.toml"), "{err}");
}

#[test]
fn zero_steps_is_refused() {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");
    let out = gm().args(["--run", "r1", "--scenario", scenario, "--steps", "0", "--llm", "openai"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--steps must be between 1 and 10080"));
    let out = gm()
        .args(["--run", "r1", "--scenario", scenario, "--steps", "4000000000", "--llm", "openai"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--steps must be between"));
}

#[test]
fn a_bad_base_url_is_named() {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");
    let out = gm()
        .args(["--run", "r1", "--scenario", scenario, "--llm", "openai", "--base-url", "not a url"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--base-url \"not a url\""));
}
