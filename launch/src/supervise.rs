//! Supervision of a run's child processes: each is restarted according to a policy, with exponential
//! backoff and a cap on restarts per time window ([`RESTART_WINDOW`]), and every restart is recorded.

use crate::children::{spawn, Participant};
use anyhow::Context;
use bus_schema::process::EXIT_CONFIG;
use serde::Serialize;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::process::ExitStatus;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::time::Instant;

/// When a child that exited is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never: a participant that dies is marked absent by the GM; a GM that dies ends the run.
    Never,
    /// When it exits with an error or is killed by a signal.
    OnFailure,
    /// Whenever it exits before the run is finished (a clean exit too).
    Always,
}

/// The window `max_restarts` counts in: a child may be restarted that many times within any such window,
/// so a week-long run survives a crash a day while a crash loop still fails fast.
pub const RESTART_WINDOW: Duration = Duration::from_secs(600);

/// How restarts are paced and bounded.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct RestartOptions {
    /// The policy.
    pub policy: RestartPolicy,
    /// Restarts allowed per child within [`RESTART_WINDOW`]; past them, a failing child fails the run.
    pub max_restarts: u32,
    /// Delay before the first restart; doubled for each further one, up to ten times it.
    #[serde(with = "millis")]
    pub backoff: Duration,
}

mod millis {
    pub fn serialize<S: serde::Serializer>(d: &std::time::Duration, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u64(d.as_millis() as u64)
    }
}

impl Default for RestartOptions {
    fn default() -> Self {
        Self { policy: RestartPolicy::OnFailure, max_restarts: 5, backoff: Duration::from_millis(500) }
    }
}

/// One restart, as recorded in the run's metadata.
#[derive(Debug, Clone, Serialize)]
pub struct RestartRecord {
    /// `gm` or the participant.
    pub participant: String,
    /// How the previous process ended, e.g. `signal: 9 (SIGKILL)`.
    pub exit: String,
    /// 1 for the first restart of this child.
    pub attempt: u32,
    /// When the new process was started (Unix seconds).
    pub at_unix: u64,
    /// The new process.
    pub pid: Option<u32>,
}

/// A child under supervision.
pub struct Supervised {
    /// `gm` or the participant's name.
    pub label: String,
    binary: &'static str,
    args: Vec<String>,
    /// Its log file.
    pub log: PathBuf,
    /// The running process, if any.
    pub process: Option<Participant>,
    /// Restarts so far.
    pub restarts: u32,
    /// When the restarts within the last [`RESTART_WINDOW`] were scheduled.
    recent: VecDeque<Instant>,
    /// When a scheduled restart is due, and how the previous process ended.
    due: Option<(Instant, String)>,
    last_pid: Option<u32>,
}

/// What to do about a child that exited.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    /// A restart is scheduled after this delay.
    Restart(Duration),
    /// It stays down (it left, or the policy says so); the run goes on.
    StayDown(String),
    /// It may not be restarted any more: the run fails.
    GiveUp(String),
}

impl Supervised {
    /// Starts `binary` with `args`, logging to `log`.
    pub fn start(label: &str, binary: &'static str, args: Vec<String>, log: PathBuf) -> anyhow::Result<Self> {
        let process = spawn(label, binary, &args, &log)?;
        let last_pid = process.child.id();
        Ok(Self {
            label: label.to_owned(),
            binary,
            args,
            log,
            process: Some(process),
            restarts: 0,
            recent: VecDeque::new(),
            due: None,
            last_pid,
        })
    }

    /// The id of the latest process started for this child (it may have exited since).
    pub fn pid(&self) -> Option<u32> {
        self.last_pid
    }

    /// Decides, after the child exited with `status`, whether and when it comes back.
    ///
    /// A child that exits with [`EXIT_CONFIG`] said its configuration is wrong; the same arguments would fail
    /// the same way, so whatever the policy it is not restarted and the run fails.
    pub fn exited(&mut self, status: &ExitStatus, options: &RestartOptions) -> Verdict {
        self.exited_at(status, options, Instant::now())
    }

    /// [`Self::exited`] at the moment `now`.
    fn exited_at(&mut self, status: &ExitStatus, options: &RestartOptions, now: Instant) -> Verdict {
        self.process = None;
        if status.code() == Some(i32::from(EXIT_CONFIG)) {
            return Verdict::GiveUp(format!(
                "{} exited with a configuration error (exit code {EXIT_CONFIG}), which no restart can fix",
                self.label
            ));
        }
        let failed = !status.success();
        let restart = match options.policy {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => failed,
            RestartPolicy::Always => true,
        };
        if !restart {
            let why = if failed {
                format!("{} exited with {status} and is not restarted (policy {:?})", self.label, options.policy)
            } else {
                format!("{} left (clean exit)", self.label)
            };
            return Verdict::StayDown(why);
        }
        while self.recent.front().is_some_and(|at| now.duration_since(*at) >= RESTART_WINDOW) {
            self.recent.pop_front();
        }
        let recent = self.recent.len() as u32;
        if recent >= options.max_restarts {
            return Verdict::GiveUp(format!(
                "{} exited with {status} after {recent} restarts within {} s (--max-restarts {})",
                self.label,
                RESTART_WINDOW.as_secs(),
                options.max_restarts
            ));
        }
        let delay = options.backoff.saturating_mul(1 << recent.min(16)).min(options.backoff * 10);
        self.recent.push_back(now);
        self.due = Some((now + delay, status.to_string()));
        Verdict::Restart(delay)
    }

    /// When the next scheduled restart is due.
    pub fn due_at(&self) -> Option<Instant> {
        self.due.as_ref().map(|(at, _)| *at)
    }

    /// Starts the process again if its restart is due.
    pub fn restart_if_due(&mut self) -> anyhow::Result<Option<RestartRecord>> {
        let Some((at, exit)) = self.due.clone() else { return Ok(None) };
        if at > Instant::now() {
            return Ok(None);
        }
        self.due = None;
        self.restarts += 1;
        let process = spawn(&self.label, self.binary, &self.args, &self.log)
            .with_context(|| format!("restarting {}", self.label))?;
        let pid = process.child.id();
        self.last_pid = pid;
        self.process = Some(process);
        let at_unix = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        Ok(Some(RestartRecord { participant: self.label.clone(), exit, attempt: self.restarts, at_unix, pid }))
    }
}

/// Waits for whichever running child exits first: (index, status). Never resolves when none runs.
pub async fn wait_any(children: &mut [Supervised]) -> (usize, std::io::Result<ExitStatus>) {
    let waits: Vec<_> = children
        .iter_mut()
        .enumerate()
        .filter_map(|(i, c)| c.process.as_mut().map(|p| Box::pin(async move { (i, p.child.wait().await) })))
        .collect();
    if waits.is_empty() {
        return std::future::pending().await;
    }
    futures::future::select_all(waits).await.0
}

/// The earliest scheduled restart.
pub fn next_restart(children: &[Supervised]) -> Option<Instant> {
    children.iter().filter_map(Supervised::due_at).min()
}

/// Sleeps until `at` (forever when None).
pub async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at).await,
        None => std::future::pending().await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;

    fn child() -> Supervised {
        Supervised {
            label: "Alice".into(),
            binary: "d2a-agent",
            args: vec![],
            log: PathBuf::from("Alice.log"),
            process: None,
            restarts: 0,
            recent: VecDeque::new(),
            due: None,
            last_pid: None,
        }
    }

    fn exit(code: i32) -> ExitStatus {
        ExitStatus::from_raw(code << 8)
    }

    #[test]
    fn a_configuration_error_is_never_restarted() {
        for policy in [RestartPolicy::Never, RestartPolicy::OnFailure, RestartPolicy::Always] {
            let options = RestartOptions { policy, ..RestartOptions::default() };
            let verdict = child().exited(&exit(i32::from(EXIT_CONFIG)), &options);
            assert!(matches!(&verdict, Verdict::GiveUp(why) if why.contains("configuration error")), "{verdict:?}");
        }
    }

    #[test]
    fn an_ordinary_failure_is_restarted() {
        let verdict = child().exited(&exit(1), &RestartOptions::default());
        assert_eq!(verdict, Verdict::Restart(Duration::from_millis(500)));
    }

    #[test]
    fn the_restart_budget_is_per_time_window() {
        let options = RestartOptions { max_restarts: 2, ..RestartOptions::default() };
        let failed = ExitStatus::from_raw(256);
        let mut c = child();
        let t0 = Instant::now();
        assert!(matches!(c.exited_at(&failed, &options, t0), Verdict::Restart(_)));
        assert!(matches!(c.exited_at(&failed, &options, t0 + Duration::from_secs(1)), Verdict::Restart(_)));
        assert!(matches!(c.exited_at(&failed, &options, t0 + Duration::from_secs(2)), Verdict::GiveUp(_)));
        // Once the first restart is out of the window, the child may be restarted once more.
        let later = t0 + RESTART_WINDOW + Duration::from_millis(500);
        assert!(matches!(c.exited_at(&failed, &options, later), Verdict::Restart(_)));
        assert!(matches!(c.exited_at(&failed, &options, later + Duration::from_millis(200)), Verdict::GiveUp(_)));
    }
}
