//! `d2a-agent` refuses bad arguments with a clear message, against the real binary.

use std::process::Command;

fn agent() -> Command {
    Command::new(env!("CARGO_BIN_EXE_d2a-agent"))
}

const SCENARIO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");

#[test]
fn an_unknown_participant_is_named() {
    let out =
        agent().args(["--run", "r1", "--scenario", SCENARIO, "--name", "Nobody", "--llm", "openai"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("has no participant named Nobody"));
}

#[test]
fn a_name_that_is_not_an_id_is_refused() {
    let out = agent().args(["--run", "r1", "--scenario", SCENARIO, "--name", "Al*ce"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("may only contain"));
}
