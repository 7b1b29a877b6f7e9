//! What the README promises when the model's answer is unusable, in real runs against the scripted double:
//! an NPC without a usable action stays put and watches the party (and the run goes on), and the judge's
//! style rewrite that loses a line is not used: that sequence is judged as written.

use serde_json::Value;
use std::path::Path;
use test_support::party::{HandMadeParty, OUTDOOR, STALL};
use test_support::procs::{d2a, output_within};
use test_support::scripted_llm::{Fault, ScriptedLlm};

#[tokio::test(flavor = "multi_thread")]
async fn an_npc_without_a_usable_action_stays_put_and_watches_the_party_and_the_run_goes_on() {
    let llm = ScriptedLlm::start();
    // Both NPCs' step-1 asks and re-asks (four in all; step 2 cannot start before step 1 is resolved).
    llm.inject_for("npc_act", (0..4).map(|_| Fault::BadContent));
    let party = HandMadeParty::start("npc-fallback", OUTDOOR, llm.url(), 9);
    let gm = party.gm("gm", 2, &[]);
    let agents: Vec<_> = ["Alice", "Bob", "Charlie"].iter().map(|n| (party.agent(n, n, &[]), *n)).collect();
    let status = party.exit_of(gm, "gm").await;
    assert!(status.success(), "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    for (agent, label) in agents {
        let status = party.exit_of(agent, label).await;
        let log = std::fs::read_to_string(party.log(label)).unwrap();
        assert!(status.success(), "{label} went on to the end, not exiting: {status}\n{log}");
        if label != "Alice" {
            assert!(log.contains("no usable action from the model; staying put this step"), "{label} says why:\n{log}");
        }
    }

    let trace = party.trace();
    assert_eq!(trace.len(), 6, "2 steps x 3 participants");
    let action = |agent: &str, step: u64| -> String {
        let r: &Value = trace.iter().find(|r| r["agent"] == agent && r["step"] == step).expect("a record");
        r["action"].as_str().unwrap().to_owned()
    };
    for npc in ["Bob", "Charlie"] {
        assert_eq!(action(npc, 1), format!("{npc} stays put and watches the party"));
        let second = action(npc, 2);
        assert!(!second.is_empty() && !second.contains("stays put"), "{npc} acts as usual in step 2: {second}");
    }
    // What the NPC did is in its memory like any action: its step-2 prompt remembers it.
    let remembered = llm
        .seen()
        .iter()
        .filter(|s| s.schema == "npc_act")
        .any(|s| s.body.to_string().contains("Bob chose to: Bob stays put and watches the party"));
    assert!(remembered, "Bob's step-2 prompt remembers that he stayed put");
}

/// The lines of one sequence in a judge prompt: the text between `from` and `to`.
fn section<'a>(prompt: &'a str, from: &str, to: &str) -> &'a str {
    let start = prompt.find(from).map(|i| i + from.len()).unwrap_or_else(|| panic!("no {from:?} in {prompt}"));
    let rest = &prompt[start..];
    &rest[..rest.find(to).unwrap_or(rest.len())]
}

#[test]
fn a_style_rewrite_that_loses_a_line_is_not_used_and_that_sequence_is_judged_as_written() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let spec = out.path().join("pair.toml");
    std::fs::write(
        &spec,
        format!(
            "scenario = {OUTDOOR:?}\nagent = \"Alice\"\nkinds = [\"d2a\", \"react\"]\nsettings = [\"fixed-12\"]\n\
             trials = 1\nsteps = 2\n"
        ),
    )
    .unwrap();
    let made = output_within(
        d2a().arg("experiment").arg(&spec).args(["--run-id", "pair", "--out"]).arg(out.path()).args([
            "--llm",
            "openai",
            "--base-url",
            llm.url(),
            "--listen",
            &test_support::procs::free_endpoint(),
        ]),
        STALL,
    );
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let dir = out.path().join("pair");

    // The first rewrite the judge asks for comes back with one line of the two: the guard must refuse it.
    let lost = "[09:00 AM - 09:20 AM]: REWRITTEN: only this line is left";
    llm.inject_for("", [Fault::Content(lost.into())]);
    let before = llm.served();
    let judged = output_within(
        d2a().arg("judge").arg(&dir).args([
            "-k",
            "2",
            "--rewrite",
            "--judge-llm",
            "openai",
            "--judge-base-url",
            llm.url(),
        ]),
        STALL,
    );
    let stderr = String::from_utf8_lossy(&judged.stderr);
    assert!(judged.status.success(), "{stderr}");
    assert_eq!(
        stderr.matches("the style rewrite did not keep the lines; judging the sequence as written").count(),
        1,
        "one rewrite was refused, and the log says so: {stderr}"
    );
    let asked = llm.seen_since(before);
    let rewrites = asked.iter().filter(|s| s.body.to_string().contains("Rewrite this activity sequence")).count();
    assert_eq!(rewrites, 2, "one rewrite asked per sequence");
    let prompts: Vec<String> = asked
        .iter()
        .filter(|s| s.schema == "judge")
        .map(|s| s.body["messages"].as_array().unwrap().last().unwrap()["content"].as_str().unwrap().to_owned())
        .collect();
    assert_eq!(prompts.len(), 2, "-k 2: two comparisons");
    for prompt in &prompts {
        assert!(!prompt.contains("only this line is left"), "the lossy rewrite reached the judge:\n{prompt}");
        let one = section(prompt, "Sequence one:\n", "\n\nSequence two:");
        let two = section(prompt, "Sequence two:\n", "\n\nAnswer");
        let written: Vec<&str> = [one, two].into_iter().filter(|s| !s.contains("REWRITTEN:")).collect();
        assert_eq!(written.len(), 1, "one sequence as written, the other rewritten:\n{prompt}");
        let lines = written[0].lines().filter(|l| l.starts_with('[')).count();
        assert_eq!(lines, 2, "the sequence as written keeps both its steps:\n{}", written[0]);
    }
    assert!(Path::new(&dir.join("judge.json")).exists(), "the judge wrote its results");
}
