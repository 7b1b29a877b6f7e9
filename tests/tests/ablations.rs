//! An ablation spec through the real `d2a experiment` and `d2a report` against the scripted test double:
//! a variant of D2A (`d2a-w1`, planner width 1) runs under its own directory with its own option, and the
//! report draws it as a line of its own beside D2A.

use serde_json::Value;
use std::path::Path;
use test_support::experiments::{d2a_ok, scripted_experiment, OUTDOOR};
use test_support::procs::{d2a, free_endpoint};
use test_support::scripted_llm::ScriptedLlm;

/// How many candidates Alice weighed at each step of a trace.
fn candidates(trace: &Path) -> Vec<usize> {
    std::fs::read_to_string(trace)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|r| r["agent"] == "Alice")
        .map(|r| r["candidates"].as_array().map_or(0, Vec::len))
        .collect()
}

#[test]
fn a_variant_runs_with_its_option_and_is_drawn_beside_its_kind() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let dir = scripted_experiment(
        &llm,
        out.path(),
        "abl",
        "agent = \"Alice\"\nkinds = [\"d2a\"]\nsettings = [\"random-8\"]\ntrials = 1\nsteps = 2\n\n[[variants]]\n\
         name = \"d2a-w1\"\nkind = \"d2a\"\nargs = [\"--width\", \"1\"]\n",
    );
    let plain = candidates(&dir.join("random-8/d2a/trial-1/trace.jsonl"));
    let narrow = candidates(&dir.join("random-8/d2a-w1/trial-1/trace.jsonl"));
    assert_eq!(plain, vec![3, 3], "D2A weighs three candidates a step");
    assert_eq!(narrow, vec![1, 1], "the variant's --width 1 reached its agent");
    let experiment: Value = serde_json::from_slice(&std::fs::read(dir.join("experiment.json")).unwrap()).unwrap();
    let curves = experiment["settings"]["random-8"]["dissatisfaction"].as_object().unwrap();
    assert!(curves.contains_key("d2a") && curves.contains_key("d2a-w1"), "{curves:?}");

    d2a_ok(&["report", dir.to_str().unwrap(), "--no-categories"]);
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.lines().any(|l| l.starts_with("| d2a-w1 |")), "a line of its own in the tables:\n{md}");

    // A variant that sets something other than the ablations' options is refused before anything runs.
    let spec = out.path().join("bad.toml");
    std::fs::write(
        &spec,
        format!(
            "scenario = {OUTDOOR:?}\nagent = \"Alice\"\nsettings = [\"random-8\"]\n\n[[variants]]\nname = \"d2a-x\"\n\
             kind = \"d2a\"\nargs = [\"--initial\", \"fixed:5\"]\n"
        ),
    )
    .unwrap();
    let (out_s, endpoint) = (out.path().display().to_string(), free_endpoint());
    let args = ["experiment", spec.to_str().unwrap(), "--out", &out_s, "--llm", "openai", "--base-url", llm.url()];
    let output = d2a().args([&args[..], &["--listen", &endpoint]].concat()).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success() && stderr.contains("--initial is not one of"), "{stderr}");
}
