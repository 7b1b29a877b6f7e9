//! The paper's experiment settings and ablations, run as real processes against the scripted test double.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;
use test_support::party::STALL;
use test_support::procs::{d2a, free_endpoint, output_within};
use test_support::scripted_llm::ScriptedLlm;

const SCENARIO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");

fn jsonl(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// `d2a ARGS --out OUT` against the scripted double, on a router of its own.
fn scripted<S: AsRef<std::ffi::OsStr>>(llm: &ScriptedLlm, out: &Path, args: impl IntoIterator<Item = S>) -> Output {
    output_within(
        d2a().args(args).arg("--out").arg(out).args([
            "--llm",
            "openai",
            "--base-url",
            llm.url(),
            "--listen",
            &free_endpoint(),
        ]),
        STALL,
    )
}

/// [`scripted`], which must succeed.
fn succeeds<S: AsRef<std::ffi::OsStr>>(llm: &ScriptedLlm, out: &Path, args: impl IntoIterator<Item = S>) -> Output {
    let output = scripted(llm, out, args);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    output
}

/// `d2a run SCENARIO` against the scripted double, with `args`, into `out`; returns on success.
fn run_scripted(llm: &ScriptedLlm, scenario: &str, out: &Path, args: &[&str]) {
    succeeds(llm, out, ["run", scenario].iter().chain(args));
}

/// Calls that asked the model to put a desire value into words.
fn description_calls(llm: &ScriptedLlm) -> usize {
    llm.seen()
        .iter()
        .filter(|s| s.schema.is_empty() && s.body.to_string().contains("do not mention the number"))
        .count()
}

#[test]
fn fixed_12_runs_every_trial_under_one_directory_with_a_dissatisfaction_curve() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let output =
        succeeds(&llm, out.path(), ["experiment", "fixed-12", "--trials", "2", "--first-seed", "40", SCENARIO]);
    let summary_path = PathBuf::from(String::from_utf8_lossy(&output.stdout).trim());
    let summary: Value = serde_json::from_slice(&std::fs::read(&summary_path).unwrap()).unwrap();
    let dir = summary_path.parent().unwrap();
    assert!(
        dir.starts_with(out.path())
            && dir.file_name().unwrap().to_string_lossy().starts_with("fixed-12-outdoor-party-")
    );
    for k in 1..=2u64 {
        let trace = jsonl(&dir.join(format!("trial-{k}/trace.jsonl")));
        assert_eq!(trace.len(), 12 * 3, "12 steps x 3 participants in trial {k}");
        let meta: Value =
            serde_json::from_slice(&std::fs::read(dir.join(format!("trial-{k}/meta.json"))).unwrap()).unwrap();
        assert_eq!(meta["seed"], 40 + k);
        // Every value starts at 5; step 1's decay moves each by at most one.
        let first = trace.iter().find(|r| r["agent"] == "Alice" && r["step"] == 1).unwrap();
        for (dim, v) in first["desires_before"].as_object().unwrap() {
            assert!((4..=6).contains(&v.as_i64().unwrap()), "{dim} = {v}");
        }
    }
    let curve = summary["dissatisfaction"]["Alice"].as_array().expect("Alice's curve");
    assert_eq!(curve.len(), 13, "delta^0 and 12 steps");
    assert!(curve.iter().all(|p| p["trials"] == 2 && p["mean"].is_number() && p["std"].is_number()));
    // delta^0: every value 5 against Alice's expected values: hunger and thirst 2.5 above 2.5, sleepiness 2
    // above 3, the four extremely-held desires 4 below 9, the other three 2.5 below 7.5.
    assert_eq!(
        (curve[0]["step"].as_u64(), curve[0]["mean"].as_f64(), curve[0]["std"].as_f64()),
        (Some(0), Some(30.5), Some(0.0))
    );
    assert!(summary["dissatisfaction"].get("Bob").is_none(), "NPCs have no dissatisfaction");
}

#[test]
fn random_8_trials_share_one_random_initialisation_and_differ_in_seed() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let r8 = ["experiment", "random-8", "--trials", "2", "--steps", "2", "--seed", "10", "--init-seed", "77"];
    succeeds(&llm, out.path(), r8.iter().chain(&["--run-id", "r8", SCENARIO]));
    let dir = out.path().join("r8");
    let summary: Value = serde_json::from_slice(&std::fs::read(dir.join("experiment.json")).unwrap()).unwrap();
    assert_eq!((summary["init_seed"].as_u64(), summary["steps"].as_u64()), (Some(77), Some(2)));
    let first = |k: u32| -> Value {
        let trace = jsonl(&dir.join(format!("trial-{k}/trace.jsonl")));
        assert_eq!(trace.len(), 2 * 3, "--steps 2 honoured");
        trace.into_iter().find(|r| r["agent"] == "Alice" && r["step"] == 1).unwrap()
    };
    let (one, two) = (first(1), first(2));
    assert_eq!(one["initial_desires"], two["initial_desires"], "one initialisation for every trial");
    assert_eq!(one["expected"], two["expected"], "the same trait degrees for every trial");
    // Drawn, not the scenario's case-study values (Alice starts at hunger 1, thirst 1, comfort 9, ...).
    let case_study: Vec<i64> = vec![1, 1, 9, 1, 9, 9, 1, 1, 1, 1];
    let drawn: Vec<i64> = [
        "hunger",
        "thirst",
        "comfort",
        "sleepiness",
        "joyfulness",
        "spiritual satisfaction",
        "social connectivity",
        "sense of control",
        "recognition",
        "sense of superiority",
    ]
    .iter()
    .map(|d| one["initial_desires"][d].as_i64().unwrap())
    .collect();
    assert_ne!(drawn, case_study);
    let seed = |k: u32| -> Value {
        serde_json::from_slice::<Value>(&std::fs::read(dir.join(format!("trial-{k}/meta.json"))).unwrap()).unwrap()
            ["seed"]
            .clone()
    };
    assert_eq!((seed(1), seed(2)), (Value::from(11), Value::from(12)), "each trial its own seed");
    let curve = summary["dissatisfaction"]["Alice"].as_array().unwrap();
    assert_eq!(curve.len(), 3, "delta^0 and two steps");
    assert_eq!(curve[0]["mean"], one["initial_dissatisfaction"], "the curve starts at delta^0");
    assert_eq!(curve[0]["std"], 0.0, "the trials share delta^0");
}

#[test]
fn width_one_skips_evaluation_and_numbers_only_skips_descriptions() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    run_scripted(
        &llm,
        SCENARIO,
        out.path(),
        &["--steps", "2", "--seed", "2", "--run-id", "ablation", "--width", "1", "--description", "numbers"],
    );
    let seen = llm.seen();
    let count = |schema: &str| seen.iter().filter(|s| s.schema == schema).count();
    assert_eq!(count("proposal"), 2, "one proposal per step");
    assert_eq!((count("imagine"), count("select")), (0, 0), "width 1: the single proposal is the action");
    assert_eq!(description_calls(&llm), 0, "numbers only: no description calls");
    let proposal = seen.iter().find(|s| s.schema == "proposal").unwrap();
    assert!(proposal.body.to_string().contains("out of 10"), "the planner saw the bare numbers");
    let trace = jsonl(&out.path().join("ablation/trace.jsonl"));
    let alice = trace.iter().find(|r| r["agent"] == "Alice" && r["step"] == 1).unwrap();
    let hunger = alice["desires_before"]["hunger"].as_i64().unwrap();
    let social = alice["desires_before"]["social connectivity"].as_i64().unwrap();
    // The numbers keep each dimension's scale and direction.
    assert_eq!(
        alice["descriptions"]["hunger"],
        format!("{hunger} out of 10 (10 = completely hungry; lower is better)")
    );
    assert_eq!(
        alice["descriptions"]["social connectivity"],
        format!("{social} out of 10 (10 = completely socially connected; higher is better)")
    );
}

#[test]
fn the_table_ablation_uses_fixed_sentences_and_no_model_calls_for_them() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    run_scripted(
        &llm,
        SCENARIO,
        out.path(),
        &["--steps", "1", "--seed", "2", "--run-id", "table", "--description", "table"],
    );
    assert_eq!(description_calls(&llm), 0, "table: no description calls");
    let trace = jsonl(&out.path().join("table/trace.jsonl"));
    let alice = trace.iter().find(|r| r["agent"] == "Alice").unwrap();
    let level = [
        "not at all",
        "hardly",
        "barely",
        "a little",
        "somewhat",
        "moderately",
        "fairly",
        "quite",
        "very",
        "extremely",
        "completely",
    ];
    for (dim, feeling) in [("hunger", "hungry"), ("recognition", "recognised")] {
        let v = alice["desires_before"][dim].as_i64().unwrap() as usize;
        assert_eq!(alice["descriptions"][dim], format!("Alice feels {} {feeling}.", level[v]));
    }
}

#[test]
fn the_hourly_plan_is_made_at_the_top_of_each_hour_and_reaches_the_planner() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    run_scripted(&llm, SCENARIO, out.path(), &["--steps", "4", "--seed", "2", "--run-id", "plan", "--plan"]);
    let seen = llm.seen();
    let plans = seen.iter().filter(|s| s.body.to_string().contains("plan for the next few hours")).count();
    assert_eq!(plans, 2, "20-minute steps: a new plan at 09:00 and at 10:00");
    let proposals: Vec<_> = seen.iter().filter(|s| s.schema == "proposal").collect();
    assert_eq!(proposals.len(), 4);
    assert!(proposals.iter().all(|p| p.body.to_string().contains(test_support::scripted_llm::PLAN)));
}

#[test]
fn the_indoor_house_runs_with_its_eleven_dimensions() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let indoor = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/indoor-house.toml");
    run_scripted(&llm, indoor, out.path(), &["--steps", "2", "--seed", "2", "--run-id", "indoor"]);
    let trace = jsonl(&out.path().join("indoor/trace.jsonl"));
    assert_eq!(trace.len(), 2, "one participant, two steps");
    assert_eq!(trace[0]["start"], "08:00 AM");
    let desires = trace[0]["desires"].as_object().unwrap();
    assert_eq!(desires.len(), 11);
    for dim in ["health", "cleanliness", "safeness", "passion"] {
        assert!(desires.contains_key(dim), "indoor dimension {dim}");
    }
    assert_eq!(trace[0]["expected"]["passion"], 8.0, "passion's expected value is fixed at 8");
    assert_eq!(trace[0]["expected"]["health"], 9.0, "extremely health-conscious: 7 + 2");
}

#[test]
fn a_randomised_house_is_the_same_for_the_gm_and_the_agent_and_follows_the_seed() {
    let facilities = |seed: &str| -> (Vec<String>, Vec<String>) {
        let llm = ScriptedLlm::start();
        let out = tempfile::tempdir().unwrap();
        let house = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/indoor-random.toml");
        run_scripted(&llm, house, out.path(), &["--steps", "1", "--seed", seed, "--run-id", "house"]);
        let seen = llm.seen();
        let listed = |schema: &str| -> Vec<String> {
            let s = seen.iter().find(|s| s.schema == schema).unwrap();
            let system = s.body["messages"][0]["content"].as_str().unwrap();
            system.lines().filter(|l| l.starts_with("- ") && l.contains(": ")).map(str::to_owned).collect()
        };
        (listed("proposal"), listed("resolve"))
    };
    let (agent, gm) = facilities("5");
    assert!(agent.iter().any(|f| f.starts_with("- Kitchen: A stove for cooking")), "{agent:?}");
    let rooms: Vec<&String> = agent
        .iter()
        .filter(|f| {
            ["Bedroom", "Kitchen", "Living room", "Bathroom"].iter().any(|r| f.starts_with(&format!("- {r}: ")))
        })
        .collect();
    assert_eq!(rooms.len(), agent.len(), "only the house's items: {agent:?}");
    assert_eq!(agent, gm, "the GM and Alice furnish the same house from the seed");
    assert_eq!(facilities("5").0, agent, "the same seed, the same house");
    assert_ne!(facilities("6").0, agent, "another seed, another house");
}

#[test]
fn a_spec_runs_kinds_by_settings_by_trials_and_a_second_run_keeps_what_is_finished() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let spec = out.path().join("small.toml");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");
    std::fs::write(
        &spec,
        format!(
            "scenario = {scenario:?}\nagent = \"Alice\"\nkinds = [\"d2a\", \"babyagi\"]\nsettings = [\"random-8\", \"fixed-12\"]\n\
             trials = 2\nsteps = 2\ninit_seed = 5\n"
        ),
    )
    .unwrap();
    let spec_args = [std::ffi::OsStr::new("experiment"), spec.as_os_str()];
    let experiment = || String::from_utf8_lossy(&succeeds(&llm, out.path(), spec_args).stderr).into_owned();
    experiment();
    let dir = out.path().join("small");
    let summary: Value = serde_json::from_slice(&std::fs::read(dir.join("experiment.json")).unwrap()).unwrap();
    for setting in ["random-8", "fixed-12"] {
        for kind in ["d2a", "babyagi"] {
            for k in 1..=2 {
                let trace = jsonl(&dir.join(format!("{setting}/{kind}/trial-{k}/trace.jsonl")));
                assert_eq!(trace.len(), 2 * 3, "{setting} {kind} trial {k}");
                assert!(trace.iter().filter(|r| r["agent"] == "Alice").all(|r| r["kind"] == kind));
            }
            let curve = summary["settings"][setting]["dissatisfaction"][kind].as_array().expect("a curve per kind");
            assert_eq!(curve.len(), 3, "delta^0 and 2 steps");
            assert_eq!(curve[0]["trials"], 2);
        }
        // Every kind of a setting starts from the one shared initialisation: the same initial values and the
        // same expected ones in every trial (equal delta^0 means alone could come from two different states).
        let d0 = |kind: &str| summary["settings"][setting]["dissatisfaction"][kind][0]["mean"].clone();
        assert_eq!(d0("d2a"), d0("babyagi"), "{setting}: one initialisation for every kind");
        let initial = |kind: &str, k: u32| -> (Value, Value) {
            let trace = jsonl(&dir.join(format!("{setting}/{kind}/trial-{k}/trace.jsonl")));
            let first = trace.into_iter().find(|r| r["agent"] == "Alice" && r["step"] == 1).expect("Alice's step 1");
            assert!(first["initial_desires"].is_object(), "{setting} {kind} trial {k} records its initial state");
            (first["initial_desires"].clone(), first["expected"].clone())
        };
        for k in 1..=2 {
            assert_eq!(
                initial("d2a", k),
                initial("babyagi", k),
                "{setting} trial {k}: one initial state for every kind"
            );
        }
        assert_eq!(initial("d2a", 1), initial("d2a", 2), "{setting}: one initial state for every trial");
    }
    let served = llm.served();
    let again = experiment();
    assert_eq!(again.matches("already finished").count(), 8, "{again}");
    assert_eq!(llm.served(), served, "nothing finished is run again");
    // The same directory with another initialisation would mix two in one curve: refused, nothing run.
    let text = std::fs::read_to_string(&spec).unwrap().replace("init_seed = 5", "init_seed = 6");
    std::fs::write(&spec, text).unwrap();
    let refused = scripted(&llm, out.path(), spec_args);
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("another init_seed"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    assert_eq!(llm.served(), served);
}

/// `--steps` cuts a spec's runs short (the paper's spec at 3 steps instead of each setting's 8 or 12).
#[test]
fn steps_on_the_command_line_override_a_specs_settings() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let spec = out.path().join("short.toml");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");
    std::fs::write(
        &spec,
        format!(
            "scenario = {scenario:?}\nagent = \"Alice\"\nkinds = [\"react\"]\nsettings = [\"fixed-12\"]\ntrials = 1\n"
        ),
    )
    .unwrap();
    succeeds(
        &llm,
        out.path(),
        [std::ffi::OsStr::new("experiment"), spec.as_os_str(), "--steps".as_ref(), "2".as_ref()],
    );
    let dir = out.path().join("short");
    assert_eq!(jsonl(&dir.join("fixed-12/react/trial-1/trace.jsonl")).len(), 2 * 3, "2 steps x 3 participants");
    let summary: Value = serde_json::from_slice(&std::fs::read(dir.join("experiment.json")).unwrap()).unwrap();
    let curve = summary["settings"]["fixed-12"]["dissatisfaction"]["react"].as_array().expect("a curve");
    assert_eq!(curve.len(), 3, "delta^0 and 2 steps, not 12");
}
