//! A human player through a pseudo-terminal: `d2a play` runs Alice in a terminal (`script` gives it a real
//! tty), shows the place with its facilities first (and again on `look`), the turn and her desires, and the
//! action typed in reaches the trace; a turn left unanswered
//! past the time-out lets the party go on with Alice staying put. The GM, Bob and Charlie are processes of a
//! hand-made party; the model is the scripted test double.

use std::io::{Read, Write};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use test_support::party::{HandMadeParty, OUTDOOR};
use test_support::procs::{bin_dir, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;

/// Reads the terminal's output until `needle` has appeared; returns everything read so far.
fn read_until(chunks: &mpsc::Receiver<Vec<u8>>, screen: &mut String, needle: &str) {
    read_until_seen(chunks, screen, needle, 1);
}

/// Reads the terminal's output until `needle` has appeared `times` times in all.
fn read_until_seen(chunks: &mpsc::Receiver<Vec<u8>>, screen: &mut String, needle: &str, times: usize) {
    while screen.matches(needle).count() < times {
        let chunk = chunks.recv().unwrap_or_else(|_| panic!("the terminal closed before {needle:?}:\n{screen}"));
        screen.push_str(&String::from_utf8_lossy(&chunk));
    }
}

#[test]
fn an_action_typed_in_reaches_the_trace_and_a_time_out_keeps_the_party_going() {
    if Command::new("script").arg("--version").output().is_err() {
        panic!("`script` (util-linux) is needed for the pseudo-terminal");
    }
    let llm = ScriptedLlm::start();
    let party = HandMadeParty::start("played", OUTDOOR, llm.url(), 9);
    let mut gm = party.gm("gm", 2, &["--resend-ms", "200", "--agent", "Alice=human"]);
    let _bob = party.agent("Bob", "bob", &[]);
    let _charlie = party.agent("Charlie", "charlie", &[]);

    let play = format!(
        "{} play Alice --run played --connect {} --scenario {OUTDOOR} --seed 9 --timeout-secs 2 --llm openai --base-url {} --state-dir {} --cache-dir {}",
        bin_dir().join("d2a").display(),
        party.endpoint,
        llm.url(),
        party.state_dir().display(),
        party.state_dir().with_file_name("cache").display()
    );
    let mut terminal = KillOnDrop(
        Command::new("script")
            .args(["-qfec", &play, "/dev/null"])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(party.log("play")).unwrap())
            .spawn()
            .unwrap(),
    );
    let mut out = terminal.0.stdout.take().unwrap();
    let (tx, chunks) = mpsc::channel();
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = out.read(&mut buf) {
            if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                break;
            }
        }
    });
    let mut screen = String::new();
    read_until(&chunks, &mut screen, "What does Alice do for the next 20 minutes?");
    assert!(screen.contains("== 09:00 AM - 09:20 AM (step 1 of 2) =="), "{screen}");
    assert!(screen.contains("Alice is at the party and has just arrived."), "her starting observation: {screen}");
    assert!(screen.contains("- social connectivity: feels steady and calm"), "her desires in words: {screen}");
    // The first screen shows the place as the paper's annotators had it: the environment and its facilities.
    const FACILITY: &str = "- Juice bars serve freshly squeezed juices at Central Park";
    assert!(screen.contains("Central Park hosts the Enjoy Your Life party event."), "the environment: {screen}");
    assert!(screen.contains(FACILITY) && screen.contains("- Photo booths with fun props"), "the facilities: {screen}");
    assert!(screen.contains("People present: Alice, Bob, Charlie."), "{screen}");
    let mut keys = terminal.0.stdin.take().unwrap();
    // `look` shows the place again, and the turn still waits for the action.
    keys.write_all(b"look\n").unwrap();
    keys.flush().unwrap();
    read_until_seen(&chunks, &mut screen, FACILITY, 2);
    keys.write_all(b"Dance with Charlie on the dance floor\n").unwrap();
    keys.flush().unwrap();
    // Step 2: nobody types; past the time-out Alice stays put and the run ends.
    read_until(&chunks, &mut screen, "(step 2 of 2)");
    read_until(&chunks, &mut screen, "(no answer in time)");
    read_until(&chunks, &mut screen, "The party is over");
    assert!(gm.0.wait().unwrap().success(), "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    drop(keys);

    let trace = party.trace();
    let alice = |step: u64| trace.iter().find(|r| r["agent"] == "Alice" && r["step"] == step).unwrap().clone();
    assert_eq!(alice(1)["action"], "Dance with Charlie on the dance floor");
    assert_eq!(alice(1)["kind"], "human");
    assert_eq!(alice(2)["action"], "Alice stays put");
    assert!(alice(1)["desires"].is_object(), "the tracker keeps a player's desires too");
    let charlie2 = trace.iter().find(|r| r["agent"] == "Charlie" && r["step"] == 2).unwrap();
    assert!(charlie2["perceived"].to_string().contains("Alice turned to you (Charlie)"), "{charlie2}");
}
