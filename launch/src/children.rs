//! Starting the GM and participant binaries as child processes, each logging to its own file.

use anyhow::{bail, Context};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use tokio::process::{Child, Command};

/// Where the sibling binaries are: `$D2A_BIN_DIR`, else the directory of the running `d2a`.
pub fn bin_dir() -> anyhow::Result<PathBuf> {
    if let Some(dir) = std::env::var_os("D2A_BIN_DIR") {
        return Ok(PathBuf::from(dir));
    }
    let exe = std::env::current_exe().context("locating the d2a binary")?;
    Ok(exe.parent().context("the d2a binary has no directory")?.to_owned())
}

/// A started child process.
pub struct Participant {
    /// `gm` or the participant's name.
    pub label: String,
    /// The process.
    pub child: Child,
    /// Its log file.
    pub log: PathBuf,
}

/// Makes the child `command` starts receive `signal` when this launcher dies, however it dies (SIGKILL
/// included), so no participant outlives the process that started it (one whose router went with it
/// would wait for turns for ever). The kernel sends the signal when the thread that forked the child
/// exits, which for us is a runtime thread living as long as the process.
pub fn die_with_launcher(command: &mut Command, signal: libc::c_int) {
    // SAFETY: getpid(2) is async-signal-safe.
    let launcher = unsafe { libc::getpid() };
    // SAFETY: the closure runs in the forked child before exec and calls only async-signal-safe functions
    // (prctl(2), getppid(2)); it allocates nothing and touches no lock.
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, signal as libc::c_ulong, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The launcher died between fork and prctl: the signal will never come, so do not run at all.
            if libc::getppid() != launcher {
                return Err(std::io::Error::other("the launcher is gone"));
            }
            Ok(())
        });
    }
}

/// Starts `binary` with `args`, stdout and stderr appended to `log`.
pub fn spawn(label: &str, binary: &str, args: &[String], log: &Path) -> anyhow::Result<Participant> {
    let path = bin_dir()?.join(binary);
    if !path.exists() {
        bail!("{} not found; build the workspace first (cargo build) or set D2A_BIN_DIR", path.display());
    }
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    // The GM gets SIGTERM (it stops cleanly, its journal holds every completed phase); agents get SIGKILL,
    // so none of them announces a departure and the run resumes as it was (their journals survive SIGKILL).
    let death_signal = if binary == "d2a-gm" { libc::SIGTERM } else { libc::SIGKILL };
    let mut command = Command::new(&path);
    die_with_launcher(&mut command, death_signal);
    let child = command
        .args(args)
        .stdin(Stdio::null())
        .stdout(file.try_clone()?)
        .stderr(file)
        .kill_on_drop(true)
        // Its own process group: a Ctrl-C in the terminal reaches only `d2a`, which stops the GM before the
        // agents, so an interrupted run journals no departures and resumes as it was.
        .process_group(0)
        .spawn()
        .with_context(|| format!("starting {}", path.display()))?;
    Ok(Participant { label: label.to_owned(), child, log: log.to_owned() })
}

/// The last lines of a log, to show with a failure.
pub fn tail(log: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Asks a child to stop (SIGTERM), so it can leave the bus cleanly.
pub fn terminate(child: &Child) {
    if let Some(pid) = child.id() {
        // SAFETY: kill(2) on a pid we spawned, with a valid signal number, touches no memory of ours.
        unsafe {
            libc::kill(pid as libc::pid_t, libc::SIGTERM);
        }
    }
}
