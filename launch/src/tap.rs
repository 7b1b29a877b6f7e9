//! `d2a tap`: every sample of a run (or of all runs) as one JSON line, for jq and live monitoring.

use crate::locate::Target;
use bus_schema::{decode_to_json, query_gm, RunId, RunKeys, StatusReply, StepEvents, WireMessage};
use serde_json::json;
use std::future::Future;
use std::io::Write;
use std::time::Duration;

/// What to tap.
#[derive(Debug, Clone)]
pub struct TapOptions {
    /// The router, and the run (else every run).
    pub target: Target,
    /// How long to wait for the router, and for the run's GM, before giving up.
    pub wait: Duration,
    /// Key expression below the run (e.g. `event`, `state/*`), or a full one starting with `d2a/`.
    pub keyexpr: Option<String>,
    /// Stop after the GM announces the end of the run.
    pub until_finished: bool,
}

/// How long a tap that saw a run live waits for its end to arrive once the GM says the run is finished.
const END_WAIT: Duration = Duration::from_secs(2);

/// The key expression a tap subscribes to.
pub fn tap_key(run: Option<&RunId>, keyexpr: Option<&str>) -> String {
    match keyexpr {
        Some(k) if k.starts_with("d2a/") => k.to_owned(),
        other => format!("d2a/{}/{}", run.map_or("*", |r| r.as_str()), other.unwrap_or("**")),
    }
}

/// Whether an end of run announced on `event_key` (`d2a/<run>/event`) stands: the live GM says the run is
/// finished, or no GM is live any more (a finished GM leaves once its participants have; a tap may ask
/// later). A stray "finished" while the GM runs does not end a tap that waits for the real end.
async fn gm_confirms_the_end(session: &zenoh::Session, event_key: &str) -> bool {
    let Some(run) = event_key.split('/').nth(1).and_then(|r| RunId::new(r).ok()) else { return false };
    let keys = RunKeys::new(run);
    if let Some(status) = query_gm::<StatusReply>(session, &keys, &keys.gm_status(), None).await {
        return status.finished;
    }
    bus_schema::live_gm_instances(session, &keys).await.is_ok_and(|live| live.is_empty())
}

/// Prints samples to stdout until `shutdown` (or the end of the run with `until_finished`).
///
/// With a run it also makes sure the run's GM answers (a wrong run id or a finished run is said, not waited
/// on forever); a run directory whose run finished needs no bus at all.
pub async fn tap(options: TapOptions, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let TapOptions { target, wait, .. } = &options;
    if let Some(meta) = target.meta.as_ref().filter(|m| m.finished()) {
        crate::say!("tap: run {} is finished; nothing more will be published (its meta.json says so)", meta.run);
        return Ok(());
    }
    let key = tap_key(target.run.as_ref(), options.keyexpr.as_deref());
    let session = crate::locate::connect(&target.endpoint, &target.security, *wait, "tap").await?;
    let subscriber =
        session.declare_subscriber(&key).await.map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
    crate::say!("tap: subscribed to {key} at {}", target.endpoint);
    let stdout = std::io::stdout();
    tokio::pin!(shutdown);
    // With a run, its GM is asked where the run stands (a wrong run id is said after `wait`, not waited on
    // forever) while samples are printed already: a short run can come and go before its GM first answers.
    let status = async {
        match &target.run {
            Some(run) => Some((run, crate::locate::gm_status(&session, run, &target.endpoint, *wait, "tap").await)),
            None => None,
        }
    };
    tokio::pin!(status);
    let mut asked = false;
    loop {
        let sample = tokio::select! {
            _ = &mut shutdown => break,
            answer = &mut status, if !asked => {
                asked = true;
                let Some((run, status)) = answer else { continue };
                let status = status?;
                if status.finished && options.until_finished {
                    print_held_until_the_end(&subscriber, &stdout).await?;
                    crate::say!("tap: run {run} is finished (its GM says so)");
                    break;
                }
                crate::say!("tap: run {run} is at step {} of {}", status.step, status.total_steps);
                continue;
            }
            s = subscriber.recv_async() => match s { Ok(s) => s, Err(_) => break },
        };
        let finished = match print_sample(&sample, &stdout) {
            Ok(finished) => finished,
            // Whoever read the samples went away (`d2a tap | head`): the tap's work is done.
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => break,
            Err(e) => return Err(anyhow::Error::new(e).context("writing to stdout")),
        };
        if options.until_finished && finished {
            if gm_confirms_the_end(&session, sample.key_expr().as_str()).await {
                break;
            }
            crate::say!("tap: ignoring an end of run the live GM does not confirm");
        }
    }
    let _ = session.close().await;
    Ok(())
}

/// For a run found finished: prints what the subscription holds already, up to the end of the run. A tap
/// that saw the run live also waits a little for the end itself, since the GM's status says finished from
/// its journal's last record on, just before the end goes out.
async fn print_held_until_the_end(
    subscriber: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    stdout: &std::io::Stdout,
) -> std::io::Result<()> {
    let mut saw_any = false;
    while let Ok(Some(sample)) = subscriber.try_recv() {
        saw_any = true;
        if print_sample(&sample, stdout)? {
            return Ok(());
        }
    }
    if !saw_any {
        return Ok(());
    }
    let limit = tokio::time::sleep(END_WAIT);
    tokio::pin!(limit);
    loop {
        tokio::select! {
            _ = &mut limit => return Ok(()),
            s = subscriber.recv_async() => match s {
                Ok(sample) if print_sample(&sample, stdout)? => return Ok(()),
                Ok(_) => {}
                Err(_) => return Ok(()),
            },
        }
    }
}

/// Prints one sample as a JSON line; whether it announces the end of a run.
fn print_sample(sample: &zenoh::sample::Sample, stdout: &std::io::Stdout) -> std::io::Result<bool> {
    let encoding = sample.encoding().to_string();
    let bytes = sample.payload().to_bytes();
    let line = match decode_to_json(&encoding, &bytes) {
        Ok(message) => json!({"key": sample.key_expr().as_str(), "encoding": encoding, "message": message}),
        Err(e) => {
            json!({"key": sample.key_expr().as_str(), "encoding": encoding, "error": e.to_string(), "bytes": bytes.len()})
        }
    };
    let mut out = stdout.lock();
    writeln!(out, "{line}")?;
    out.flush()?;
    Ok(encoding == StepEvents::encoding() && bus_schema::decode::<StepEvents>(&bytes).is_ok_and(|e| e.finished))
}
