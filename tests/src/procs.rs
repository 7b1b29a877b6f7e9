//! Finding the workspace's binaries and a free loopback port; spawning and reading child processes.

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, ChildStderr, Command, ExitStatus, Stdio};
use std::sync::mpsc;

/// The directory holding `d2a`, `d2a-gm` and `d2a-agent` (the target directory this test was built into).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(|deps| deps.parent()).expect("target/<profile>/deps").to_owned();
    for bin in ["d2a", "d2a-gm", "d2a-agent"] {
        assert!(
            dir.join(bin).exists(),
            "{} is missing: run the suite with `cargo test --workspace`, which builds every binary",
            dir.join(bin).display()
        );
    }
    dir
}

/// The `d2a` binary.
pub fn d2a() -> Command {
    Command::new(bin_dir().join("d2a"))
}

/// A loopback TCP endpoint on a port that was free a moment ago.
pub fn free_endpoint() -> String {
    let port = TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    format!("tcp/127.0.0.1:{port}")
}

/// Lines of a child's stderr, forwarded through a channel so a test can wait for one.
pub fn stderr_lines(stderr: ChildStderr) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// Waits until a line containing `needle` arrives (panics with what was seen if the stream ends first).
pub fn wait_for_line(lines: &mpsc::Receiver<String>, needle: &str) -> String {
    let mut seen = Vec::new();
    for line in lines.iter() {
        if line.contains(needle) {
            return line;
        }
        seen.push(line);
    }
    panic!("stream ended before a line containing {needle:?}; saw:\n{}", seen.join("\n"));
}

/// Kills a child on drop, so a failing test leaves nothing running.
pub struct KillOnDrop(pub Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Waits for `process` to exit, for at most `limit` (a guard against a stall, never a timing check), and
/// fails the test with `log`'s contents otherwise. Polled rather than waited on a blocking thread: a
/// process that never exits is then killed as the test fails, instead of holding its runtime open for ever.
pub async fn exit_within(mut process: KillOnDrop, limit: std::time::Duration, log: &std::path::Path) -> ExitStatus {
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        if let Some(status) = process.0.try_wait().expect("the child's status") {
            return status;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "{} never exited; its log:\n{}",
            log.display(),
            std::fs::read_to_string(log).unwrap_or_default()
        );
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

/// Waits for `wait` (an event: a sample, a token, a held request), for at most `limit`, and fails the test
/// naming `what` it waited for otherwise: a guard that turns a stall into a failure instead of a hang (which
/// would hold CI until its own limit and say nothing), never a timing check.
pub async fn within<F: std::future::Future>(limit: std::time::Duration, what: &str, wait: F) -> F::Output {
    match tokio::time::timeout(limit, wait).await {
        Ok(out) => out,
        Err(_) => panic!("stalled: no {what} within {limit:?}"),
    }
}

/// As [`within`], and fails soon after `process` (the run's launcher or GM, whose end means the event
/// will never come) exits first, with its status and `log`: a run that fails mid-way would otherwise leave
/// the wait blocked on a bus nobody publishes to any more. What the process sent just before it exited
/// (its last events) still has [`LINGER`] to arrive.
pub async fn within_while<F: std::future::Future>(
    limit: std::time::Duration,
    what: &str,
    process: &mut KillOnDrop,
    log: &std::path::Path,
    wait: F,
) -> F::Output {
    let wait = within(limit, what, wait);
    tokio::pin!(wait);
    let exited = async {
        loop {
            if let Some(status) = process.0.try_wait().expect("the child's status") {
                return status;
            }
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
    };
    let status = tokio::select! {
        out = &mut wait => return out,
        status = exited => status,
    };
    match tokio::time::timeout(LINGER, wait).await {
        Ok(out) => out,
        Err(_) => panic!(
            "{} exited ({status}) while the test waited for {what}; its log:\n{}",
            log.display(),
            std::fs::read_to_string(log).unwrap_or_default()
        ),
    }
}

/// How long a wait goes on after the process it watches exited: long enough for what it published last to
/// arrive, short enough that a failed run fails the test at once rather than after the whole stall guard.
pub const LINGER: std::time::Duration = std::time::Duration::from_secs(10);

/// Runs `command` to its end with its output kept, as `Command::output` does, for at most `limit` (a guard
/// against a stall, never a timing check): a command still running then is killed and fails the test with
/// what it printed, instead of blocking the test (and CI) for ever.
pub fn output_within(command: &mut Command, limit: std::time::Duration) -> std::process::Output {
    let mut child = KillOnDrop(command.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn"));
    let drain = |mut pipe: Box<dyn std::io::Read + Send>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            let _ = pipe.read_to_end(&mut bytes);
            bytes
        })
    };
    let stdout = drain(Box::new(child.0.stdout.take().expect("piped stdout")));
    let stderr = drain(Box::new(child.0.stderr.take().expect("piped stderr")));
    let deadline = std::time::Instant::now() + limit;
    let status = loop {
        if let Some(status) = child.0.try_wait().expect("the child's status") {
            break status;
        }
        if std::time::Instant::now() >= deadline {
            let _ = child.0.kill();
            let _ = child.0.wait();
            let printed = String::from_utf8_lossy(&stderr.join().unwrap_or_default()).into_owned();
            panic!("{command:?} stalled: still running after {limit:?}; it printed:\n{printed}");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let stdout = stdout.join().unwrap_or_default();
    let stderr = stderr.join().unwrap_or_default();
    std::process::Output { status, stdout, stderr }
}

/// Waits until `file` (a participant's log) says `needle`, for at most `limit` (a guard, never a timing
/// check): how a test waits for what a process did that nothing on the bus shows.
pub async fn log_says(file: &std::path::Path, needle: &str, limit: std::time::Duration) {
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        if std::fs::read_to_string(file).unwrap_or_default().contains(needle) {
            return;
        }
        assert!(tokio::time::Instant::now() < deadline, "{} never said {needle:?}", file.display());
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}

/// Starts `d2a router` on `endpoint` and returns once it listens.
pub fn start_router(endpoint: &str) -> KillOnDrop {
    let mut command = d2a();
    command.args(["router", "--listen", endpoint]);
    let mut router = spawn_piped(command);
    wait_for_line(&stderr_lines(router.0.stderr.take().expect("piped stderr")), "router listening");
    router
}

/// Spawns `command` with stdout and stderr going to the file `log` (read it when an assertion fails).
pub fn spawn_logged(command: &mut Command, log: &std::path::Path) -> KillOnDrop {
    let log = std::fs::File::create(log).expect("create the log file");
    KillOnDrop(
        command
            .stdout(log.try_clone().expect("clone the log handle"))
            .stderr(log)
            .stdin(Stdio::null())
            .spawn()
            .expect("spawn"),
    )
}

/// Starts one of the workspace's binaries (`d2a-gm`, `d2a-agent`) with `args`, logging to `log`.
pub fn participant(bin: &str, args: &[&str], log: &std::path::Path) -> KillOnDrop {
    spawn_logged(Command::new(bin_dir().join(bin)).args(args), log)
}

/// Spawns `command` with piped stdout and stderr.
pub fn spawn_piped(mut command: Command) -> KillOnDrop {
    KillOnDrop(command.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test]
    #[should_panic(expected = "stalled: no reply of the GM within 50ms")]
    async fn a_wait_that_never_ends_fails_naming_what_it_waited_for() {
        within(Duration::from_millis(50), "reply of the GM", std::future::pending::<()>()).await;
    }

    #[tokio::test]
    #[should_panic(
        expected = "exited (exit status: 3) while the test waited for the end of the run; its log:\nit said why"
    )]
    async fn a_wait_fails_once_the_process_it_watches_has_exited() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("run.log");
        std::fs::write(&log, "it said why").unwrap();
        let mut process = KillOnDrop(Command::new("sh").args(["-c", "exit 3"]).spawn().unwrap());
        within_while(Duration::from_secs(600), "the end of the run", &mut process, &log, std::future::pending::<()>())
            .await;
    }

    #[tokio::test]
    async fn what_arrives_just_after_the_process_exited_still_counts() {
        let dir = tempfile::tempdir().unwrap();
        let mut process = KillOnDrop(Command::new("true").spawn().unwrap());
        let late = async {
            tokio::time::sleep(Duration::from_millis(300)).await;
            "the last event"
        };
        let log = dir.path().join("log");
        let got = within_while(Duration::from_secs(600), "the last event", &mut process, &log, late).await;
        assert_eq!(got, "the last event");
    }

    #[test]
    #[should_panic(expected = "stalled: still running after 100ms")]
    fn a_command_that_never_ends_is_killed_and_fails_the_test() {
        output_within(Command::new("sleep").arg("600"), Duration::from_millis(100));
    }

    #[test]
    fn a_command_that_ends_gives_its_output() {
        let output =
            output_within(Command::new("sh").args(["-c", "echo out; echo err >&2; exit 2"]), Duration::from_secs(600));
        assert_eq!(
            (output.status.code(), &output.stdout[..], &output.stderr[..]),
            (Some(2), &b"out\n"[..], &b"err\n"[..])
        );
    }
}
