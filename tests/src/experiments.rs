//! The scripted experiments whole-system tests of the evaluation commands share: one place that runs
//! `d2a experiment` against the scripted test double, and the `d2a` call whose failure fails the test.

use crate::procs::{d2a, free_endpoint};
use crate::scripted_llm::ScriptedLlm;
use std::path::{Path, PathBuf};

/// The outdoor party every scripted experiment plays.
pub const OUTDOOR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");

/// Runs `d2a ARGS`, which must succeed (the test fails with its stderr otherwise); returns its stdout and
/// stderr.
pub fn d2a_ok(args: &[&str]) -> (String, String) {
    let output = d2a().args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(output.status.success(), "d2a {args:?} failed:\n{stderr}");
    (String::from_utf8_lossy(&output.stdout).into_owned(), stderr)
}

/// Runs the spec `body` (TOML, without its `scenario` line: the outdoor party is put in) as experiment
/// `id` below `out`, every model call answered by `llm`; returns the experiment's directory.
pub fn scripted_experiment(llm: &ScriptedLlm, out: &Path, id: &str, body: &str) -> PathBuf {
    let spec = out.join(format!("{id}.toml"));
    std::fs::write(&spec, format!("scenario = {OUTDOOR:?}\n{body}")).unwrap();
    let (out_dir, endpoint) = (out.display().to_string(), free_endpoint());
    let spec = spec.display().to_string();
    d2a_ok(&[
        "experiment",
        &spec,
        "--run-id",
        id,
        "--out",
        &out_dir,
        "--llm",
        "openai",
        "--base-url",
        llm.url(),
        "--listen",
        &endpoint,
    ]);
    out.join(id)
}

/// A scripted comparison below `out` (D2A and LLMob as Alice, fixed-12, 2 trials of 2 steps), experiment
/// `cmp`; LLMob's first plan needs a swimming pool the party lacks, so its sequences hold a failed action.
pub fn comparison(llm: &ScriptedLlm, out: &Path) -> PathBuf {
    scripted_experiment(
        llm,
        out,
        "cmp",
        "agent = \"Alice\"\nkinds = [\"d2a\", \"llmob\"]\nsettings = [\"fixed-12\"]\ntrials = 2\nsteps = 2\n",
    )
}
