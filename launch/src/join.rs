//! `d2a join`: one new NPC process entering a running party, in the foreground. Ctrl-C is passed on to it,
//! so it announces its departure before it exits.

use crate::children::{bin_dir, terminate};
use anyhow::Context;
use std::future::Future;
use tokio::process::Command;

/// Runs `d2a-agent` with `args` until it exits; on `shutdown`, asks it to leave and waits for it.
pub async fn join(args: Vec<String>, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let path = bin_dir()?.join("d2a-agent");
    anyhow::ensure!(path.exists(), "{} not found; build the workspace first (cargo build)", path.display());
    let mut child = Command::new(&path)
        .args(&args)
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("starting {}", path.display()))?;
    let status = tokio::select! {
        s = child.wait() => s?,
        _ = shutdown => {
            terminate(&child);
            child.wait().await?
        }
    };
    anyhow::ensure!(status.success(), "the NPC process exited with {status}");
    Ok(())
}
