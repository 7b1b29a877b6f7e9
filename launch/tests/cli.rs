//! `d2a validate` and argument errors, against the real binary.

use std::path::Path;
use std::process::Command;

fn d2a() -> Command {
    Command::new(env!("CARGO_BIN_EXE_d2a"))
}

fn scenario() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/outdoor-party.toml")
}

fn write_variant(dir: &Path, from: &str, to: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(scenario()).unwrap();
    assert!(text.contains(from), "the scenario no longer contains {from:?}");
    let path = dir.join("variant.toml");
    std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
    path
}

#[test]
fn the_outdoor_party_validates() {
    let out = d2a().arg("validate").arg(scenario()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("3 participants, 10 desire dimensions, 28 facilities, 20-minute steps from 09:00"), "{text}");
}

#[test]
fn an_unknown_dimension_in_traits_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let bad = write_variant(dir.path(), "\"sense of control\" = \"extremely\"", "\"sense of kontrol\" = \"extremely\"");
    let out = d2a().arg("validate").arg(&bad).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("participants[0].traits.sense of kontrol"), "{err}");
    assert!(err.contains("is not a dimension of this scenario"), "{err}");
}

#[test]
fn an_unknown_key_and_a_bad_value_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let bad = write_variant(dir.path(), "step_minutes = 20", "step_minute = 20");
    let err = String::from_utf8_lossy(&d2a().arg("validate").arg(&bad).output().unwrap().stderr).into_owned();
    assert!(err.contains("step_minute"), "{err}");
    let bad = write_variant(dir.path(), "start = \"09:00\"", "start = \"9 o'clock\"");
    let err = String::from_utf8_lossy(&d2a().arg("validate").arg(&bad).output().unwrap().stderr).into_owned();
    assert!(err.contains("is not a time of day"), "{err}");
    let bad = write_variant(dir.path(), "name = \"Bob\"", "name = \"Bob/2\"");
    let err = String::from_utf8_lossy(&d2a().arg("validate").arg(&bad).output().unwrap().stderr).into_owned();
    assert!(err.contains("may only contain"), "{err}");
}

#[test]
fn every_problem_of_a_file_is_listed_with_its_line_in_toml_terms() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(scenario()).unwrap();
    let broken = text
        .replacen("title =", "titel =", 1)
        .replacen("step_minutes = 20", "step_minutes = \"20\"", 1)
        .replacen("\"sense of control\" = \"extremely\"", "\"sense of kontrol\" = \"extremely\"", 1);
    let line = |needle: &str| broken.lines().position(|l| l.contains(needle)).expect("the edit is in the file") + 1;
    let path = dir.path().join("broken.toml");
    std::fs::write(&path, &broken).unwrap();
    let out = d2a().arg("validate").arg(&path).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("3 problems:"), "{err}");
    assert!(err.contains(&format!("line {}: key `titel`: unknown key `titel`", line("titel ="))), "{err}");
    assert!(
        err.contains(&format!("line {}: key `step_minutes`: expected a whole number", line("step_minutes ="))),
        "{err}"
    );
    assert!(
        err.contains(&format!("line {}: key `participants[0].traits.sense of kontrol`", line("sense of kontrol"))),
        "{err}"
    );
    assert!(!err.contains("u32") && !err.contains("sequence"), "no Rust types: {err}");
}

#[test]
fn a_missing_key_points_at_the_table_that_lacks_it() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(scenario()).unwrap();
    // Drop the second participant's `kind`.
    let kind_lines: Vec<usize> =
        text.lines().enumerate().filter(|(_, l)| l.starts_with("kind =")).map(|(i, _)| i).collect();
    let header = text.lines().take(kind_lines[1]).collect::<Vec<_>>().iter().rposition(|l| *l == "[[participants]]");
    let broken: String =
        text.lines().enumerate().filter(|(i, _)| *i != kind_lines[1]).map(|(_, l)| format!("{l}\n")).collect();
    let path = dir.path().join("broken.toml");
    std::fs::write(&path, broken).unwrap();
    let out = d2a().arg("validate").arg(&path).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    let header_line = header.expect("a participants header") + 1;
    assert!(err.contains(&format!("line {header_line}: key `participants[1].kind`: is missing")), "{err}");
}

#[test]
fn a_missing_file_is_named() {
    let out = d2a().args(["validate", "no/such/file.toml"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no/such/file.toml"));
}

#[test]
fn run_refuses_a_bad_run_id_before_starting_anything() {
    let out = d2a().arg("run").arg(scenario()).args(["--run-id", "a/b"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("may only contain"));
}
