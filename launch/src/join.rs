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
    eprintln!("join: run {run} is at step {} of {}; entering from the next step", status.step, status.total_steps);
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
