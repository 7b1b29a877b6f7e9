//! `d2a tap`: every sample of a run (or of all runs) as one JSON line, for jq and live monitoring.

use bus_schema::{decode_to_json, query_gm, RunId, RunKeys, StatusReply, StepEvents, WireMessage};
use serde_json::json;
use std::future::Future;
use std::io::Write;
use std::time::Duration;

/// What to tap.
#[derive(Debug, Clone)]
pub struct TapOptions {
    /// Router endpoint.
    pub connect: String,
    /// Only this run (else every run).
    pub run: Option<RunId>,
    /// Key expression below the run (e.g. `event`, `state/*`), or a full one starting with `d2a/`.
    pub keyexpr: Option<String>,
    /// Stop after the GM announces the end of the run.
    pub until_finished: bool,
}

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
pub async fn tap(options: TapOptions, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let key = tap_key(options.run.as_ref(), options.keyexpr.as_deref());
    let session = bus_schema::open_client(std::slice::from_ref(&options.connect)).await?;
    // A client may return from open before it reaches the router; subscribe once it has.
    while session.info().routers_zid().await.next().is_none() {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let subscriber =
        session.declare_subscriber(&key).await.map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
    eprintln!("tap: subscribed to {key} at {}", options.connect);
    let stdout = std::io::stdout();
    tokio::pin!(shutdown);
    loop {
        let sample = tokio::select! {
            _ = &mut shutdown => break,
            s = subscriber.recv_async() => match s { Ok(s) => s, Err(_) => break },
        };
        let encoding = sample.encoding().to_string();
        let bytes = sample.payload().to_bytes();
        let line = match decode_to_json(&encoding, &bytes) {
            Ok(message) => {
                json!({"key": sample.key_expr().as_str(), "encoding": encoding, "message": message})
            }
            Err(e) => {
                json!({"key": sample.key_expr().as_str(), "encoding": encoding, "error": e.to_string(), "bytes": bytes.len()})
            }
        };
        let mut out = stdout.lock();
        writeln!(out, "{line}")?;
        out.flush()?;
        let finished = encoding == StepEvents::encoding()
            && bus_schema::decode::<StepEvents>(&bytes).map(|e| e.finished).unwrap_or(false);
        if options.until_finished && finished {
            if gm_confirms_the_end(&session, sample.key_expr().as_str()).await {
                break;
            }
            eprintln!("tap: ignoring an end of run the live GM does not confirm");
        }
    }
    let _ = session.close().await;
    Ok(())
}
