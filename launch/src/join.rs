//! `d2a join`: one new NPC process entering a running party, in the foreground. Ctrl-C is passed on to it,
//! so it announces its departure before it exits.

use crate::children::{bin_dir, die_with_launcher, terminate};
use crate::locate::Target;
use anyhow::{bail, Context};
use std::future::Future;
use std::time::Duration;
use tokio::process::Command;

/// Runs `d2a-agent` with `args` (plus the run and router of `target`) until it exits; on `shutdown`, asks it
/// to leave and waits for it.
///
/// Before starting it, makes sure the run can be joined: its router and GM answer within `wait`, and the run
/// is not finished (a finished run's directory says so without asking the bus).
pub async fn join(
    target: Target,
    wait: Duration,
    mut args: Vec<String>,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    let path = bin_dir()?.join("d2a-agent");
    anyhow::ensure!(path.exists(), "{} not found; build the workspace first (cargo build)", path.display());
    let run = target.run.clone().context("name the run to join: --run ID or --run-dir DIR")?;
    if target.meta.as_ref().is_some_and(|m| m.finished()) {
        bail!("run {run} is finished (its meta.json says so); there is no party to join");
    }
    let session = crate::locate::connect(&target.endpoint, &target.security, wait, "join").await?;
    let status = crate::locate::gm_status(&session, &run, &target.endpoint, wait, "join").await;
    let _ = session.close().await;
    let status = status?;
    if status.finished || status.step >= status.total_steps {
        bail!(
            "run {run} is {}; there is no step left to join",
            if status.finished { "finished".to_owned() } else { format!("in its last step ({})", status.step) }
        );
    }
    crate::say!("join: run {run} is at step {} of {}; entering from the next step", status.step, status.total_steps);
    args.extend(["--run".to_owned(), run.to_string(), "--connect".to_owned(), target.endpoint.clone()]);
    args.extend(security_args(&target.security));
    foreground(args, "the NPC process", shutdown).await
}

/// The `d2a-agent` flags that hand it its credential file (the path only, never the secret).
pub fn security_args(security: &bus_schema::ClientSecurity) -> Vec<String> {
    match &security.credentials {
        Some(path) => vec!["--credentials".to_owned(), path.display().to_string()],
        None => Vec::new(),
    }
}

/// Runs `d2a-agent` with `args` in the foreground (this terminal's input and output) until it exits; on
/// `shutdown`, asks it to leave and waits for it. `what` names it in the error when it fails.
pub async fn foreground(args: Vec<String>, what: &str, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let path = bin_dir()?.join("d2a-agent");
    anyhow::ensure!(path.exists(), "{} not found; build the workspace first (cargo build)", path.display());
    let mut command = Command::new(&path);
    // SIGKILL, as `d2a run` gives its agents: no departure is announced, so the NPC keeps its place and a
    // `d2a join` run again resumes it (before 2026-12-15 a killed `d2a join` left its NPC running for ever).
    die_with_launcher(&mut command, libc::SIGKILL);
    let mut child =
        command.args(&args).kill_on_drop(true).spawn().with_context(|| format!("starting {}", path.display()))?;
    let status = tokio::select! {
        s = child.wait() => s?,
        _ = shutdown => {
            terminate(&child);
            child.wait().await?
        }
    };
    anyhow::ensure!(status.success(), "{what} exited with {status}");
    Ok(())
}

/// The model options a participant process is started with, as `--flag value` pairs and `--replay`: how
/// `d2a join` and `d2a play` take a run's own (from its meta.json) and let the command line override them.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ModelOptions {
    /// `(flag, value)` in the order first set.
    values: Vec<(String, String)>,
    /// `--replay`: answers only from the completion cache.
    pub replay: bool,
}

impl ModelOptions {
    /// Reads an argument list such as meta.json's `llm_args` (`["--llm", "openai", "--model", "m", ...]`).
    pub fn parse(args: &[String]) -> Self {
        let mut options = Self::default();
        let mut it = args.iter();
        while let Some(flag) = it.next() {
            if flag == "--replay" {
                options.replay = true;
            } else if let Some(value) = it.next() {
                options.set(flag, value.clone());
            }
        }
        options
    }

    /// Sets `flag` to `value`, replacing an earlier value.
    pub fn set(&mut self, flag: &str, value: String) {
        match self.values.iter_mut().find(|(f, _)| f == flag) {
            Some(slot) => slot.1 = value,
            None => self.values.push((flag.to_owned(), value)),
        }
    }

    /// The value of `flag`, if set.
    pub fn get(&self, flag: &str) -> Option<&str> {
        self.values.iter().find(|(f, _)| f == flag).map(|(_, v)| v.as_str())
    }

    /// Every option `other` sets replaces this one's (and `--replay` given there is kept).
    pub fn override_with(&mut self, other: &Self) {
        // Another backend makes the run's server and model name meaningless for it.
        if other.get("--llm").is_some_and(|l| Some(l) != self.get("--llm")) {
            self.values.retain(|(f, _)| f != "--base-url" && f != "--model");
        }
        for (flag, value) in &other.values {
            self.set(flag, value.clone());
        }
        self.replay |= other.replay;
    }

    /// The arguments for `d2a-agent`.
    pub fn args(&self) -> Vec<String> {
        let mut args: Vec<String> = self.values.iter().flat_map(|(f, v)| [f.clone(), v.clone()]).collect();
        if self.replay {
            args.push("--replay".to_owned());
        }
        args
    }

    /// Which model this is, for a person: `openai model "m" at http://...`, `the embedded model`.
    pub fn describe(&self) -> String {
        let llm = self.get("--llm").unwrap_or("embedded");
        let mut said = match llm {
            "embedded" => "the embedded model".to_owned(),
            other => {
                let model = self.get("--model").map(|m| format!(" model {m:?}")).unwrap_or_default();
                let url =
                    self.get("--base-url").map_or_else(|| " at its default address".to_owned(), |u| format!(" at {u}"));
                format!("{other}{model}{url}")
            }
        };
        if self.replay {
            said.push_str(", from the completion cache only");
        }
        said
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strings(args: &[&str]) -> Vec<String> {
        args.iter().map(|a| (*a).to_owned()).collect()
    }

    #[test]
    fn the_runs_options_are_kept_and_the_command_line_overrides_them() {
        let run = ModelOptions::parse(&strings(&[
            "--llm",
            "openai",
            "--base-url",
            "http://h:1/v1",
            "--model",
            "m",
            "--cache-dir",
            "runs/cache",
        ]));
        assert_eq!(run.describe(), "openai model \"m\" at http://h:1/v1");
        let mut joined = run.clone();
        let mut given = ModelOptions::default();
        given.set("--temperature", "0.5".into());
        joined.override_with(&given);
        assert_eq!(
            joined.args().join(" "),
            "--llm openai --base-url http://h:1/v1 --model m --cache-dir runs/cache --temperature 0.5"
        );
        // Another backend on the command line drops the run's server and model.
        let mut embedded = run;
        let mut given = ModelOptions::default();
        given.set("--llm", "embedded".into());
        embedded.override_with(&given);
        assert_eq!(embedded.args().join(" "), "--llm embedded --cache-dir runs/cache");
        assert_eq!(embedded.describe(), "the embedded model");
    }
}
