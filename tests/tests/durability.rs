//! Durability at process level: a run killed with SIGKILL whose GM journal and an agent's journal are then
//! cut in the middle of their last record (a crash mid-write) resumes under its `--run-id` to the trace of
//! an undisturbed run, and the logs say what was cut; and an experiment interrupted (SIGINT) in the middle
//! of a trial, run again, keeps its finished trials as they are and resumes the interrupted one to the
//! trace an uninterrupted experiment gives.
//!
//! The scripted double holds every model call while the run is stopped, so the stop lands where the test
//! says (inside the run, never after its end) however fast the machine is.

use bus_schema::{decode_sample, RunId, RunKeys, StepEvents};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use test_support::party::{OUTDOOR, STALL};
use test_support::procs::{d2a, exit_within, free_endpoint, start_router, within, within_while, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;
use test_support::trace::essentials;

const SEED: &str = "17";

/// `d2a run` of the outdoor party, 4 steps, against the double, into `out`, on its own router at `listen`.
fn run_cmd(llm: &ScriptedLlm, out: &Path, run: &str, listen: &str) -> Command {
    let mut cmd = d2a();
    cmd.arg("run").arg(OUTDOOR).args(["--steps", "4", "--seed", SEED, "--run-id", run, "--out"]).arg(out);
    cmd.args(["--llm", "openai", "--base-url", llm.url(), "--model", "scripted", "--listen", listen]);
    cmd
}

/// Runs `cmd` to its end, its output kept, failing the test if it stalls.
async fn output_of(cmd: Command) -> Output {
    let mut cmd = tokio::process::Command::from(cmd);
    cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).kill_on_drop(true);
    within(STALL, "the command's end", cmd.output()).await.expect("the command runs")
}

/// Waits until every process `d2a run` started for `run_dir` (the pids in its meta.json) has ended: a
/// launcher's children go when it goes, and a resume must not meet the old ones' locks.
async fn children_gone(run_dir: &Path) {
    let meta: Value = serde_json::from_slice(&std::fs::read(run_dir.join("meta.json")).unwrap()).unwrap();
    for (label, pid) in meta["processes"].as_object().expect("the processes' pids") {
        let pid = pid.as_i64().unwrap() as i32;
        // SAFETY: pidfd_open(2) with a pid and no flags; the result is checked.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) } as i32;
        if fd < 0 {
            continue; // gone already
        }
        let ended = tokio::task::spawn_blocking(move || {
            let mut poll = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
            // SAFETY: poll(2) on one valid pollfd that lives for the whole call.
            let ready = unsafe { libc::poll(&mut poll, 1, STALL.as_millis() as i32) };
            // SAFETY: closing a descriptor this closure owns.
            unsafe { libc::close(fd) };
            ready == 1
        })
        .await
        .unwrap();
        assert!(ended, "{label} (pid {pid}) outlived its launcher");
    }
}

/// Cuts the journal at `path` in the middle of its last record (journal frames: 4 bytes of magic, a 2-byte
/// format, a 4-byte length, a 4-byte checksum, then the record); returns how many bytes of that record are
/// left: the torn tail the journal's reader must cut off.
fn cut_last_record(path: &Path) -> u64 {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (mut at, mut last) = (0usize, None);
    while at + 14 <= bytes.len() {
        assert_eq!(&bytes[at..at + 4], b"D2J2", "a frame starts at byte {at} of {}", path.display());
        let len = u32::from_le_bytes(bytes[at + 6..at + 10].try_into().unwrap()) as usize;
        last = Some((at, len));
        at += 14 + len;
    }
    assert_eq!(at, bytes.len(), "{} ends on a whole frame before the cut", path.display());
    let (start, len) = last.unwrap_or_else(|| panic!("{} holds no record", path.display()));
    let keep = start + 14 + len / 2;
    std::fs::OpenOptions::new().write(true).open(path).unwrap().set_len(keep as u64).unwrap();
    (keep - start) as u64
}

#[tokio::test(flavor = "multi_thread")]
async fn a_killed_run_with_torn_journal_tails_resumes_to_the_undisturbed_trace() {
    let llm = ScriptedLlm::start();
    let reference = tempfile::tempdir().unwrap();
    let whole = output_of(run_cmd(&llm, reference.path(), "torn", &free_endpoint())).await;
    assert!(whole.status.success(), "{}", String::from_utf8_lossy(&whole.stderr));
    let expected = essentials(&reference.path().join("torn/trace.jsonl"));
    assert_eq!(expected.len(), 4 * 3);

    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let log = out.path().join("launcher.log");
    let mut first = run_cmd(&llm, out.path(), "torn", &endpoint);
    first.stdout(std::process::Stdio::null()).stderr(std::fs::File::create(&log).unwrap());
    let mut launcher = KillOnDrop(first.spawn().unwrap());
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let events = session.declare_subscriber(RunKeys::new(RunId::new("torn").unwrap()).event()).await.unwrap();
    within_while(STALL, "step 2's events", &mut launcher, &log, async {
        loop {
            let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
            if ev.step == 2 {
                break;
            }
        }
    })
    .await;
    // Held in step 3 (no model call answered), then killed outright: nothing gets to shut down cleanly.
    llm.hold();
    let _ = session.close().await;
    // SAFETY: kill(2) on the launcher this test spawned, with a valid signal number.
    assert_eq!(unsafe { libc::kill(launcher.0.id() as i32, libc::SIGKILL) }, 0);
    let _ = exit_within(launcher, STALL, &log).await;
    let run_dir = out.path().join("torn");
    children_gone(&run_dir).await;
    llm.release();
    let partial = std::fs::read_to_string(run_dir.join("trace.jsonl")).unwrap();
    assert!(partial.lines().count() < expected.len(), "the run was cut short");

    // A crash in the middle of each process's last write.
    let gm_cut = cut_last_record(&run_dir.join("gm.journal"));
    let alice_cut = cut_last_record(&run_dir.join("agents/Alice.journal"));
    assert!(gm_cut > 0 && alice_cut > 0);

    let again = output_of(run_cmd(&llm, out.path(), "torn", &free_endpoint())).await;
    assert!(again.status.success(), "the resume completed: {}", String::from_utf8_lossy(&again.stderr));
    let actual = essentials(&run_dir.join("trace.jsonl"));
    assert_eq!(actual.len(), expected.len(), "no step missing or duplicated");
    for (key, want) in &expected {
        assert_eq!(actual.get(key), Some(want), "{key:?} differs from the undisturbed run");
    }
    let gm_log = std::fs::read_to_string(run_dir.join("logs/gm.log")).unwrap();
    assert!(gm_log.contains("cutting off the journal's damaged tail"), "the GM's log says what was cut:\n{gm_log}");
    assert!(gm_log.contains(&format!("cut_bytes={gm_cut}")), "and how much ({gm_cut} bytes torn):\n{gm_log}");
    let alice_log = std::fs::read_to_string(run_dir.join("logs/Alice.log")).unwrap();
    assert!(
        alice_log.contains("the snapshot journal had a damaged tail; it was cut off")
            && alice_log.contains(&format!("cut={alice_cut}")),
        "Alice's log says what was cut ({alice_cut} bytes torn):\n{alice_log}"
    );
}

/// The spec of a small experiment: D2A in fixed-12, two trials of three steps.
fn spec(dir: &Path) -> PathBuf {
    let path = dir.join("resumable.toml");
    std::fs::write(
        &path,
        format!(
            "scenario = {OUTDOOR:?}\nagent = \"Alice\"\nkinds = [\"d2a\"]\nsettings = [\"fixed-12\"]\ntrials = 2\n\
             steps = 3\n"
        ),
    )
    .unwrap();
    path
}

/// `d2a experiment SPEC --run-id exp` into `out`, on the router at `connect` (or its own when None).
fn experiment(llm: &ScriptedLlm, spec: &Path, out: &Path, connect: Option<&str>) -> Command {
    let mut cmd = d2a();
    cmd.arg("experiment").arg(spec).args(["--run-id", "exp", "--out"]).arg(out);
    cmd.args(["--llm", "openai", "--base-url", llm.url(), "--model", "scripted"]);
    match connect {
        Some(endpoint) => cmd.args(["--connect", endpoint]),
        None => cmd.args(["--listen", &free_endpoint()]),
    };
    cmd
}

fn trial(out: &Path, k: u32) -> PathBuf {
    out.join(format!("exp/fixed-12/d2a/trial-{k}"))
}

#[tokio::test(flavor = "multi_thread")]
async fn an_experiment_interrupted_mid_trial_keeps_its_finished_trials_and_resumes_the_other() {
    let llm = ScriptedLlm::start();
    let specs = tempfile::tempdir().unwrap();
    let spec = spec(specs.path());
    let reference = tempfile::tempdir().unwrap();
    let whole = output_of(experiment(&llm, &spec, reference.path(), None)).await;
    assert!(whole.status.success(), "{}", String::from_utf8_lossy(&whole.stderr));

    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let _router = start_router(&endpoint);
    let session = bus_schema::open_client(std::slice::from_ref(&endpoint)).await.unwrap();
    let events = session.declare_subscriber(RunKeys::new(RunId::new("trial-2").unwrap()).event()).await.unwrap();
    let log = out.path().join("experiment.log");
    let mut first = experiment(&llm, &spec, out.path(), Some(&endpoint));
    first.stdout(std::process::Stdio::null()).stderr(std::fs::File::create(&log).unwrap());
    let mut launcher = KillOnDrop(first.spawn().unwrap());
    within_while(STALL, "step 1's events of trial 2", &mut launcher, &log, async {
        loop {
            let ev: StepEvents = decode_sample(&events.recv_async().await.unwrap()).unwrap();
            if ev.step == 1 {
                break;
            }
        }
    })
    .await;
    // Trial 2 is held in its step 2 while Ctrl-C stops the experiment.
    llm.hold();
    // SAFETY: kill(2) on the process this test spawned, with a valid signal number.
    assert_eq!(unsafe { libc::kill(launcher.0.id() as i32, libc::SIGINT) }, 0);
    let status = exit_within(launcher, STALL, &log).await;
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(status.code(), Some(130), "an interrupted experiment exits as an interrupted run does: {text}");
    assert!(text.contains("interrupted; run the same command again to carry on"), "{text}");
    children_gone(&trial(out.path(), 2)).await;
    llm.release();
    let finished = std::fs::read(trial(out.path(), 1).join("trace.jsonl")).unwrap();
    let partial = std::fs::read_to_string(trial(out.path(), 2).join("trace.jsonl")).unwrap_or_default();
    assert!(partial.lines().count() < 3 * 3, "trial 2 was cut short: {partial}");

    let served = llm.served();
    let again = output_of(experiment(&llm, &spec, out.path(), Some(&endpoint))).await;
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success(), "the second run completed: {stderr}");
    assert_eq!(stderr.matches("already finished").count(), 1, "trial 1 only is finished: {stderr}");
    assert!(stderr.contains("d2a trial 1: already finished"), "{stderr}");
    assert_eq!(std::fs::read(trial(out.path(), 1).join("trace.jsonl")).unwrap(), finished, "trial 1 is kept as it was");
    assert!(llm.served() > served, "trial 2 was run on");
    for k in 1..=2 {
        assert_eq!(
            essentials(&trial(out.path(), k).join("trace.jsonl")),
            essentials(&trial(reference.path(), k).join("trace.jsonl")),
            "trial {k} has the trace of an uninterrupted experiment"
        );
    }
    let meta: Value = serde_json::from_slice(&std::fs::read(trial(out.path(), 2).join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["status"], "finished", "{meta}");
    let summary: Value =
        serde_json::from_slice(&std::fs::read(out.path().join("exp/experiment.json")).unwrap()).unwrap();
    let curve = summary["settings"]["fixed-12"]["dissatisfaction"]["d2a"].as_array().expect("a curve");
    assert_eq!((curve.len(), &curve[0]["trials"]), (4, &Value::from(2)), "delta^0 and 3 steps over both trials");
}
