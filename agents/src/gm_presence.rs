//! Whether a live GM is on the bus. A participant started by hand keeps waiting for turns when the GM is
//! gone for good or its own router has vanished (zenoh reconnects for ever); with this it can give up
//! after a while and say why, instead of hanging silently.
//!
//! The GM's tokens are asked for now and then, not watched with a liveliness subscriber: with one on the
//! GM's keys in the same session, zenoh 1.10.2 sometimes answered the liveliness queries that check the
//! GM's replies with no token at all (three in a row in one CI run), and the participant then took the
//! live GM's replies for a stranger's.

use crate::error::AgentError;
use bus_schema::{live_gm_instances, open_client_secure, open_client_within, ClientSecurity, RunKeys};
use std::time::{Duration, Instant};
use zenoh::Session;

/// Opens this participant's session to the router(s) at `connect`, giving up after `wait` (None: as long as
/// it takes): zenoh waits for a router for ever, so a wrong `--connect` would otherwise hang silently.
/// The wait for a GM then counts from the start of this, not from the session's opening.
pub async fn open_within(
    connect: &[String],
    security: &ClientSecurity,
    wait: Option<Duration>,
) -> Result<(Session, GmPresence), AgentError> {
    let presence = GmPresence::new();
    let started = Instant::now();
    let Some(wait) = wait else {
        return Ok((open_client_secure(connect, security).await?, presence));
    };
    let endpoints = connect.join(", ");
    tracing::info!(%endpoints, wait_secs = wait.as_secs(), "connecting to the router");
    let session = match open_client_within(connect, security, wait).await {
        Ok(session) => session,
        // zenoh's own error says only "Timeout!"; past the wait that is what it means.
        Err(e) if started.elapsed() + Duration::from_millis(50) >= wait => {
            tracing::debug!(error = %e, "the session did not open");
            return Err(AgentError::NoRouter { endpoints, waited_secs: wait.as_secs() });
        }
        Err(e) => return Err(e.into()),
    };
    Ok((session, presence))
}

/// Since when no live GM has been seen (None: one was, at the last look).
pub struct GmPresence {
    missing_since: Option<Instant>,
}

impl Default for GmPresence {
    fn default() -> Self {
        Self::new()
    }
}

impl GmPresence {
    /// Until a GM is seen, it counts as missing from now.
    pub fn new() -> Self {
        Self { missing_since: Some(Instant::now()) }
    }

    /// How often to look for a GM when giving up after `wait`: often enough that the give-up comes within a
    /// quarter of the wait of its time, at most every 10 s.
    pub fn look_every(wait: Duration) -> Duration {
        (wait / 4).clamp(Duration::from_millis(100), Duration::from_secs(10))
    }

    /// Asks the bus whether a GM is live, and notes the answer; returns whether one is.
    pub async fn look(&mut self, session: &Session, keys: &RunKeys) -> bool {
        let live = match live_gm_instances(session, keys).await {
            Ok(gms) => !gms.is_empty(),
            Err(e) => {
                tracing::warn!(error = %e, "cannot ask the bus for the GM's liveliness tokens");
                false
            }
        };
        if live {
            self.seen();
        } else if self.missing_since.is_none() {
            tracing::warn!("no live GM on the bus (the GM went away, or this process lost its router)");
            self.missing_since = Some(Instant::now());
        }
        live
    }

    /// Notes that a live GM was just heard from (it confirmed a turn).
    pub fn seen(&mut self) {
        if self.missing_since.take().is_some() {
            tracing::debug!("a live GM is on the bus");
        }
    }

    /// When this participant gives up waiting for a GM after `wait` without one (None: a GM was live at the
    /// last look, no wait is set, or the wait is too long to be reached).
    pub fn gives_up_at(&self, wait: Option<Duration>) -> Option<Instant> {
        self.missing_since?.checked_add(wait?)
    }
}

/// Sleeps until `at`, or for ever when there is no such time (a `select!` branch that never fires).
pub async fn until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at.into()).await,
        None => std::future::pending().await,
    }
}

/// Waits for the next tick of `looks`, or for ever without one (no wait set: nothing to look for).
pub async fn next_look(looks: &mut Option<tokio::time::Interval>) {
    match looks {
        Some(interval) => {
            interval.tick().await;
        }
        None => std::future::pending().await,
    }
}
