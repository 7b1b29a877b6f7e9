//! Whether a live GM is on the bus. A participant started by hand keeps waiting for turns when the GM is
//! gone for good or its own router has vanished (zenoh reconnects for ever); with this it can give up
//! after a while and say why, instead of hanging silently.
//!
//! The GM's tokens are asked for now and then, not watched with a liveliness subscriber: with one on the
//! GM's keys in the same session, zenoh 1.10.2 sometimes answered the liveliness queries that check the
//! GM's replies with no token at all (three in a row in one CI run), and the participant then took the
//! live GM's replies for a stranger's.

use bus_schema::{live_gm_instances, RunKeys};
use std::time::{Duration, Instant};
use zenoh::Session;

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
        let live = live_gm_instances(session, keys).await.is_ok_and(|gms| !gms.is_empty());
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
    /// last look, or no wait is set).
    pub fn gives_up_at(&self, wait: Option<Duration>) -> Option<Instant> {
        Some(self.missing_since? + wait?)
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
