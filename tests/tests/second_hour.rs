//! A new user's second hour (issue 29), with the real `d2a` binary: a console that goes away (a closed
//! pipe, a `tee` killed by the same Ctrl-C) never stops or breaks a run; Ctrl-C is an interruption, said
//! with the command that resumes it, and recorded so in meta.json; a finished run given again starts
//! nothing and changes nothing; `d2a join` takes the run's model options from its directory; a run ends
//! with a summary; `d2a runs` lists the runs; a missing scenario file is said once.

use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::mpsc::Receiver;
use std::time::Duration;
use test_support::procs::{d2a, free_endpoint, KillOnDrop};
use test_support::scripted_llm::ScriptedLlm;

/// How long a test waits for a line or an exit before it fails as stalled: a guard, never a timing check.
const STALL: Duration = Duration::from_secs(180);

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

fn meta(run_dir: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(run_dir.join("meta.json")).expect("meta.json")).expect("meta is JSON")
}

/// `d2a run` of the outdoor party on the scripted double, not yet started.
fn run_command(llm: &ScriptedLlm, out: &Path, run_id: &str, steps: u32) -> Command {
    let mut command = d2a();
    command
        .arg("run")
        .arg(repo("scenarios/outdoor-party.toml"))
        .args(["--steps", &steps.to_string(), "--seed", "5", "--run-id", run_id, "--out"])
        .arg(out)
        .args(["--llm", "openai", "--base-url", llm.url(), "--model", "scripted", "--listen", &free_endpoint()]);
    command
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// The lines of a child's stderr as they come, each also kept in `log`.
fn lines_of(child: &mut KillOnDrop, log: &Path) -> Receiver<String> {
    let stderr = child.0.stderr.take().expect("piped stderr");
    let (tx, rx) = std::sync::mpsc::channel();
    let mut file = std::fs::File::create(log).unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = std::io::Write::write_all(&mut file, format!("{line}\n").as_bytes());
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// Waits for a line containing `needle` (failing after [`STALL`], or when the stream ends, with what came).
fn line_with(lines: &Receiver<String>, needle: &str, seen: &mut Vec<String>) -> String {
    let deadline = std::time::Instant::now() + STALL;
    loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        match lines.recv_timeout(left) {
            Ok(line) if line.contains(needle) => return line,
            Ok(line) => seen.push(line),
            Err(_) => panic!("no line with {needle:?}; saw:\n{}", seen.join("\n")),
        }
    }
}

/// The child's exit status, failing the test after [`STALL`] (the child is killed then).
fn exit_of(child: &mut KillOnDrop) -> std::process::ExitStatus {
    let deadline = std::time::Instant::now() + STALL;
    loop {
        if let Some(status) = child.0.try_wait().unwrap() {
            return status;
        }
        assert!(std::time::Instant::now() < deadline, "the process never exited");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn sigint(child: &KillOnDrop) {
    // SAFETY: kill(2) on a child this test spawned, with a valid signal.
    assert_eq!(unsafe { libc::kill(child.0.id() as libc::pid_t, libc::SIGINT) }, 0);
}

fn trace_steps(run_dir: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(run_dir.join("trace.jsonl")).unwrap_or_default();
    let mut steps: Vec<u64> =
        text.lines().map(|l| serde_json::from_str::<Value>(l).unwrap()["step"].as_u64().unwrap()).collect();
    steps.dedup();
    steps
}

#[test]
fn a_run_whose_stdout_and_stderr_are_closed_at_once_runs_to_its_end() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let mut child = KillOnDrop(
        run_command(&llm, out.path(), "closed", 3).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap(),
    );
    // As `d2a run ... 2>&1 | head -0`: nobody reads, every write meets a closed pipe.
    drop(child.0.stdout.take());
    drop(child.0.stderr.take());
    let status = exit_of(&mut child);
    let dir = out.path().join("closed");
    assert!(status.success(), "the run stopped with {status}; its logs: {}", dir.join("logs").display());
    assert_eq!(meta(&dir)["status"], "finished");
    assert_eq!(trace_steps(&dir), [1, 2, 3], "every step is in the trace");
}

#[test]
fn ctrl_c_after_its_console_went_away_is_an_interruption_not_a_panic() {
    // `d2a run ... 2>&1 | tee log`, and Ctrl-C: tee dies with the same signal, then d2a hears it.
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(50));
    let out = tempfile::tempdir().unwrap();
    let mut child = KillOnDrop(
        run_command(&llm, out.path(), "teed", 10).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap(),
    );
    let lines = lines_of(&mut child, &out.path().join("teed.log"));
    line_with(&lines, "step 2/10 begins", &mut Vec::new());
    llm.hold();
    drop(lines);
    drop(child.0.stdout.take());
    sigint(&child);
    let status = exit_of(&mut child);
    llm.release();
    assert_eq!(status.code(), Some(130), "interrupted, and no panic (101) or abort (134): {status}");
    let meta = meta(&out.path().join("teed"));
    assert_eq!(meta["status"], "interrupted", "{meta}");
}

#[test]
fn ctrl_c_interrupts_at_a_step_says_how_to_resume_and_the_resume_finishes_the_run() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(50));
    let out = tempfile::tempdir().unwrap();
    let command = run_command(&llm, out.path(), "intr3", 10);
    // The id is made up by d2a: the resume command must add it.
    let args: Vec<String> = command.get_args().map(|a| a.to_string_lossy().into_owned()).collect();
    let mut without_id = d2a();
    let at = args.iter().position(|a| a == "--run-id").unwrap();
    without_id.args(args[..at].iter().chain(&args[at + 2..]));
    drop(command);
    let mut child = KillOnDrop(without_id.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap());
    let log = out.path().join("intr.log");
    let lines = lines_of(&mut child, &log);
    let mut seen = Vec::new();
    // Held as step 4 begins, the run cannot leave it: no step resolves without the model.
    line_with(&lines, "step 4/10 begins", &mut seen);
    llm.hold();
    sigint(&child);
    let said = line_with(&lines, "interrupted", &mut seen);
    let status = exit_of(&mut child);
    llm.release();
    assert_eq!(status.code(), Some(130), "{said}");
    assert!(!said.contains("failed"), "{said}");
    assert!(said.contains("interrupted at step 4 of 10; resume with: "), "{said}");
    let resume = said.split("resume with: ").nth(1).unwrap().split("  (logs in").next().unwrap().to_owned();
    let run_id = resume.split("--run-id ").nth(1).expect("the resume command names the run").trim().to_owned();
    let dir = out.path().join(&run_id);
    let meta_after = meta(&dir);
    assert_eq!((meta_after["status"].as_str(), meta_after["step_reached"].as_u64()), (Some("interrupted"), Some(4)));
    assert!(!std::fs::read_to_string(&log).unwrap().contains("panicked"), "no panic");

    // The printed command, run as printed, carries the run on to its end.
    let words: Vec<&str> = resume.split(' ').collect();
    assert_eq!(words[0], d2a().get_program().to_string_lossy(), "{resume}");
    let resumed = Command::new(words[0]).args(&words[1..]).output().unwrap();
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    assert!(stderr(&resumed).contains("resuming from its journal"), "{}", stderr(&resumed));
    assert_eq!(meta(&dir)["status"], "finished");
    assert_eq!(trace_steps(&dir), (1..=10).collect::<Vec<u64>>());
}

/// Every file below `dir` with its bytes and modification time.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, (Vec<u8>, std::time::SystemTime)> {
    let mut files = BTreeMap::new();
    let mut todo = vec![dir.to_owned()];
    while let Some(d) = todo.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                todo.push(path);
            } else {
                let modified = std::fs::metadata(&path).unwrap().modified().unwrap();
                files.insert(path.clone(), (std::fs::read(&path).unwrap(), modified));
            }
        }
    }
    files
}

#[test]
fn a_finished_run_given_again_is_said_finished_and_nothing_starts_or_changes() {
    let llm = ScriptedLlm::start();
    let out = tempfile::tempdir().unwrap();
    let first = run_command(&llm, out.path(), "done", 2).output().unwrap();
    assert!(first.status.success(), "{}", stderr(&first));
    let err = stderr(&first);
    // The end of the run says what happened and what comes next.
    let dir = out.path().join("done");
    let trace = dir.join("trace.jsonl");
    for part in [
        "run done finished in ".to_owned(),
        "  steps: 2; participants: Alice (d2a), Bob (npc), Charlie (npc)".to_owned(),
        "  absences: none".to_owned(),
        "  restarts: none".to_owned(),
        format!("  trace: {}", trace.display()),
        format!("  next: d2a report {}", dir.display()),
        format!("d2a watch --run-dir {}", dir.display()),
    ] {
        assert!(err.contains(&part), "{part:?} in:\n{err}");
    }
    let calls = err.lines().find(|l| l.starts_with("  model calls: ")).expect("a model-calls line");
    for who in ["Alice ", "Bob ", "Charlie "] {
        assert!(calls.contains(who), "{calls}");
    }
    assert!(!err.contains("close session"), "zenoh's INFO lines stay out of the console:\n{err}");

    let before = snapshot(&dir);
    let served = llm.served();
    let again = run_command(&llm, out.path(), "done", 2).output().unwrap();
    let err = stderr(&again);
    assert!(again.status.success(), "{err}");
    assert!(err.contains(&format!("run done (seed 5) is finished already; its trace is {}", trace.display())), "{err}");
    assert!(!err.contains("resuming") && !err.contains("router listening"), "nothing was started:\n{err}");
    assert_eq!(String::from_utf8_lossy(&again.stdout).trim(), trace.display().to_string());
    assert_eq!(llm.served(), served, "no model was asked");
    assert!(snapshot(&dir) == before, "the run directory is unchanged");

    // `d2a runs` lists it with its status, steps and scenario.
    let listed = d2a().args(["runs", "--out"]).arg(out.path()).output().unwrap();
    let table = String::from_utf8_lossy(&listed.stdout);
    assert!(listed.status.success(), "{}", stderr(&listed));
    let row = table.lines().find(|l| l.contains("done")).unwrap_or_else(|| panic!("{table}"));
    let cells: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(cells, [dir.to_str().unwrap(), "finished", "2/2", "outdoor-party"], "{table}");
}

#[test]
fn a_missing_scenario_file_gives_its_reason_once() {
    let out = tempfile::tempdir().unwrap();
    let missing = out.path().join("nosuch.toml");
    let output = d2a().arg("run").arg(&missing).arg("--out").arg(out.path()).output().unwrap();
    let err = stderr(&output);
    assert!(!output.status.success());
    assert!(err.contains(&missing.display().to_string()), "{err}");
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
}

#[test]
fn a_join_with_the_run_directory_takes_the_runs_model_and_says_which() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(50));
    let out = tempfile::tempdir().unwrap();
    let mut run = KillOnDrop(
        run_command(&llm, out.path(), "joined", 8).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap(),
    );
    let lines = lines_of(&mut run, &out.path().join("run.log"));
    line_with(&lines, "step 2/8 begins", &mut Vec::new());
    // Held in step 2 while Dave comes in: he is admitted with steps left.
    llm.hold();
    let dir = out.path().join("joined");
    let mut join = KillOnDrop(
        d2a()
            .arg("join")
            .arg(repo("scenarios/npcs/dave.toml"))
            .arg("--run-dir")
            .arg(&dir)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let joined = lines_of(&mut join, &out.path().join("join.log"));
    let mut seen = Vec::new();
    let model = line_with(&joined, "join: model: ", &mut seen);
    assert!(model.contains(&format!("openai model \"scripted\" at {}", llm.url())), "{model}");
    assert!(model.contains("the run's model options from its meta.json"), "{model}");
    line_with(&joined, "entering from the next step", &mut seen);
    let served = llm.served();
    llm.release();
    let status = exit_of(&mut run);
    assert!(status.success(), "the run failed; see {}", out.path().join("run.log").display());
    let _ = exit_of(&mut join);
    // Dave asked the run's model (the double), not the embedded one.
    // His backstory is in his own prompts only (the others perceive what he does, not his past).
    let backstory = "ran out by noon";
    let dave_asked = llm.seen_since(served).iter().filter(|s| s.body.to_string().contains(backstory)).count();
    assert!(dave_asked > 0, "no request mentioning Dave reached the run's model server");
    let trace = std::fs::read_to_string(dir.join("trace.jsonl")).unwrap();
    assert!(trace.lines().any(|l| l.contains(r#""agent":"Dave""#)), "Dave took part:\n{trace}");
}

#[test]
fn a_tap_a_secure_router_refuses_is_told_so_and_how_to_pass_a_credential() {
    let llm = ScriptedLlm::start();
    // Held from the first call: the run stays up, its router with it, while the taps try.
    llm.hold();
    let out = tempfile::tempdir().unwrap();
    let endpoint = free_endpoint();
    let mut run = KillOnDrop(
        d2a()
            .arg("run")
            .arg(repo("scenarios/outdoor-party.toml"))
            .args(["--steps", "1", "--seed", "5", "--run-id", "locked", "--secure", "--out"])
            .arg(out.path())
            .args(["--llm", "openai", "--base-url", llm.url(), "--listen", &endpoint])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let lines = lines_of(&mut run, &out.path().join("run.log"));
    line_with(&lines, "tap it live", &mut Vec::new());
    let tap = |extra: &[&str]| {
        d2a().args(["tap", "--connect", &endpoint, "--run", "locked", "--wait-secs", "3"]).args(extra).output().unwrap()
    };
    let bare = tap(&[]);
    let err = stderr(&bare);
    assert!(!bare.status.success());
    assert!(err.contains(&format!("no router at {endpoint} admitted a session without a credential")), "{err}");
    assert!(err.contains("a router is up there and refused it") && err.contains("--run-dir DIR"), "{err}");
    let wrong = out.path().join("wrong.cred");
    std::fs::write(&wrong, "tap:not-the-password\n").unwrap();
    std::fs::set_permissions(&wrong, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    let refused = tap(&["--credentials", wrong.to_str().unwrap()]);
    let err = stderr(&refused);
    assert!(!refused.status.success());
    assert!(err.contains(&format!("accepted the credential in {} within 3 s", wrong.display())), "{err}");
    for output in [&bare, &refused] {
        let err = stderr(output);
        assert!(!err.contains("zenoh") && !err.contains(".cargo"), "zenoh's own lines stay out:\n{err}");
    }
    llm.release();
    assert!(exit_of(&mut run).success(), "the run failed; see {}", out.path().join("run.log").display());
}
