//! The judge as the paper runs it, through the real `d2a judge` against the scripted test double: the
//! whole six-level rubric, a style rewrite by the agents' own model (from the runs' meta.json) that the judge
//! then sees, the action texts without failure marks unless asked, several judges with their agreement, and
//! a questionnaire for people whose answers come back as the paper's consistency table.

use serde_json::Value;
use std::path::Path;
use test_support::experiments::d2a_ok;
use test_support::procs::d2a;
use test_support::scripted_llm::ScriptedLlm;

/// The user message of each judging request the double received since `from`.
fn judged_prompts(llm: &ScriptedLlm, from: usize) -> Vec<String> {
    llm.seen_since(from)
        .iter()
        .filter(|s| s.schema == "judge")
        .map(|s| {
            s.body["messages"]
                .as_array()
                .unwrap()
                .iter()
                .map(|m| m["content"].as_str().unwrap_or(""))
                .collect::<Vec<_>>()
                .join("\n")
        })
        .collect()
}

fn read(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn the_judge_sees_the_agents_models_rewrite_of_the_plain_actions_under_the_whole_rubric() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let dir = test_support::experiments::comparison(&llm, out.path());
    let dir_s = dir.display().to_string();
    let before = llm.served();
    // No rewrite option: the rewrite is the default, by the agents' model that the trials' meta.json name.
    // A second judge, another double (another server), makes the same comparisons.
    let other = ScriptedLlm::start();
    let second = format!("llm=openai,base-url={},name=second", other.url());
    let (stdout, stderr) = d2a_ok(&[
        "judge",
        &dir_s,
        "-k",
        "4",
        "--judge-llm",
        "openai",
        "--judge-base-url",
        llm.url(),
        "--judge",
        &second,
    ]);
    assert!(stderr.contains("the style rewrite by openai"), "{stderr}");
    let results = read(Path::new(stdout.trim()));
    assert_eq!((results["rewrite"].as_bool(), results["mark_failed"].as_bool()), (Some(true), Some(false)));
    assert_eq!(results["rewriter"].as_str(), Some("openai"));

    let (mut first_judge, mut second_judge) = (judged_prompts(&llm, before), judged_prompts(&other, 0));
    assert_eq!((first_judge.len(), second_judge.len()), (4, 4), "4 comparisons by each judge");
    // They arrive in any order (several in flight at once); as a set they are the same, positions included.
    first_judge.sort();
    second_judge.sort();
    assert!(first_judge == second_judge, "the same comparisons, in the same positions");
    let prompts = first_judge;
    for p in &prompts {
        // The whole rubric: six levels of each criterion.
        for level in [
            "5 (highly natural)",
            "4: mostly natural",
            "1: almost entirely unnatural",
            "0 (highly unnatural)",
            "3 (moderately coherent)",
            "2: serious logical problems",
            "5 (highly plausible)",
            "0 (highly implausible)",
        ] {
            assert!(p.contains(level), "the rubric's `{level}` in:\n{p}");
        }
        // What the judge sees is the rewrite (the double marks its rewritten lines), without failure marks.
        assert!(p.contains("]: REWRITTEN: "), "{p}");
        assert!(!p.contains("(could not be done)"), "{p}");
    }
    let shown = &results["players"]["fixed-12"]["llmob"][0];
    let lines = shown["lines"].as_array().unwrap();
    let rewritten = shown["rewritten"].as_array().unwrap();
    assert_eq!(lines.len(), rewritten.len());
    let window = |v: &Value| v.as_str().unwrap().split("]:").next().unwrap().to_owned();
    assert!(lines.iter().zip(rewritten).all(|(l, r)| window(l) == window(r)), "windows kept: {lines:?} {rewritten:?}");

    // Two judges: each one's results, and how far they agree (two copies of the double: fully).
    let judges = results["judges"].as_array().unwrap();
    let names: Vec<&str> = judges.iter().map(|j| j["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["openai", "second"]);
    assert_eq!(judges[0]["pairs"], results["pairs"], "the first judge's results are the top-level ones");
    let agreement = &results["agreement"];
    assert_eq!(agreement["pairs"][0]["common"].as_u64(), Some(4));
    assert_eq!(agreement["pairs"][0]["kappa"].as_f64(), Some(1.0), "{agreement}");
    assert_eq!(agreement["alpha"].as_f64(), Some(1.0), "{agreement}");
    assert!(stderr.contains("openai and second agree on 100% of 4 comparisons"), "{stderr}");

    // The report says it too, beside the heatmap, and draws each kind's word cloud.
    d2a_ok(&["report", &dir_s, "--no-categories"]);
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(md.contains("How far the judges agree") && md.contains("| openai | second | 4 | 100% | 1.00 |"), "{md}");
    let html = std::fs::read_to_string(dir.join("report.html")).unwrap();
    // The kinds' word clouds side by side in one figure of the setting, as the paper's appendix draws them.
    let clouds = &html[html.find("data-figure=\"wordclouds (fixed-12)\"").expect("the setting's word clouds")..];
    let clouds = &clouds[..clouds.find("</figure>").unwrap()];
    assert!(clouds.contains("data-panel=\"d2a\"") && clouds.contains("data-panel=\"llmob\""), "{clouds}");
}

#[test]
fn failure_marks_and_the_plain_sequences_are_one_switch_away() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let dir = test_support::experiments::comparison(&llm, out.path());
    let dir_s = dir.display().to_string();
    let judge = ["--judge-llm", "openai", "--judge-base-url", llm.url()];
    let before = llm.served();
    d2a_ok(&[&["judge", &dir_s, "-k", "2", "--no-rewrite", "--mark-failed"][..], &judge].concat());
    let prompts = judged_prompts(&llm, before);
    assert_eq!(prompts.len(), 2);
    assert!(prompts.iter().all(|p| !p.contains("REWRITTEN")), "no rewrite: {prompts:?}");
    assert!(prompts.iter().any(|p| p.contains("(could not be done)")), "LLMob's failed plan is marked: {prompts:?}");
    let results = read(&dir.join("judge.json"));
    assert_eq!((results["rewrite"].as_bool(), results["mark_failed"].as_bool()), (Some(false), Some(true)));
    // The double prefers the sequence without failed steps; marked, D2A wins every comparison.
    assert_eq!(results["pairs"][0]["a_wins"].as_u64(), Some(2), "{}", results["pairs"]);
}

#[test]
fn a_questionnaire_answered_as_the_model_did_agrees_fully() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let dir = test_support::experiments::comparison(&llm, out.path());
    let dir_s = dir.display().to_string();
    let questions = out.path().join("questions");
    let judge = ["--judge-llm", "openai", "--judge-base-url", llm.url()];
    let (_, stderr) = d2a_ok(
        &[
            &[
                "judge",
                &dir_s,
                "-k",
                "4",
                "--mark-failed",
                "--export-human",
                questions.to_str().unwrap(),
                "--human-pairs",
                "3",
            ][..],
            &judge,
        ]
        .concat(),
    );
    assert!(stderr.contains("a questionnaire of 3 pairs"), "{stderr}");
    let html = std::fs::read_to_string(questions.join("questionnaire.html")).unwrap();
    assert!(html.contains("fixed-12|d2a|llmob|"), "the items are in the form");
    let template = std::fs::read_to_string(questions.join("answers-template.csv")).unwrap();
    assert_eq!(template.lines().count(), 4, "a header and three pairs:\n{template}");

    // Fill the template in with the model's own choices, read from judge.json.
    let filled = test_support::questionnaire::answered_as_the_model(&template, &read(&dir.join("judge.json")), "ann");
    let answers = out.path().join("ann.csv");
    std::fs::write(&answers, filled).unwrap();
    let (stdout, stderr) = d2a_ok(&["judge", &dir_s, "--import-human", answers.to_str().unwrap()]);
    let human = read(Path::new(stdout.trim()));
    assert_eq!(human["annotators"][0]["items"].as_u64(), Some(3));
    assert_eq!(human["annotators"][0]["agreement"], serde_json::json!([1.0, 1.0, 1.0, 1.0]), "{human}");
    assert!(stderr.contains("overall 100%"), "{stderr}");

    // An answer that is not one, two or tie is refused with its file and line.
    std::fs::write(
        &answers,
        format!("{}ann,fixed-12|d2a|llmob|0,one,two,perhaps,tie\n", template.lines().next().unwrap().to_owned() + "\n"),
    )
    .unwrap();
    let output = d2a().args(["judge", &dir_s, "--import-human", answers.to_str().unwrap()]).output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success() && stderr.contains("line 2") && stderr.contains("perhaps"), "{stderr}");
}
