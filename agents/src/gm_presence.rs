//! Whether a live GM is on the bus, as its liveliness tokens say. A participant started by hand keeps
//! waiting for turns when the GM is gone for good or its own router has vanished (zenoh reconnects for
//! ever); with this it can give up after a while and say why, instead of hanging silently.

use crate::error::AgentError;
use bus_schema::{BusError, Role, RunKeys};
use std::collections::BTreeSet;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use tokio::sync::watch;
use zenoh::sample::SampleKind;
use zenoh::Session;

/// The run's live GM tokens, kept up to date by zenoh's callback (which never blocks its thread: a queue
/// left unread while the participant thinks for minutes could otherwise fill).
pub struct GmPresence {
    live: watch::Receiver<usize>,
    /// Since when no GM token has been seen (None: one is live now).
    missing_since: Option<Instant>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl GmPresence {
    /// Watches the run's GM tokens, those already there included. Until one shows, the GM counts as missing
    /// from now.
    pub async fn watch(session: &Session, keys: &RunKeys) -> Result<Self, AgentError> {
        let (tx, live) = watch::channel(0usize);
        let tokens = Mutex::new(BTreeSet::new());
        let subscriber = session
            .liveliness()
            .declare_subscriber(keys.alive_role(Role::Gm))
            .history(true)
            .callback(move |sample| {
                let mut tokens = tokens.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                let key = sample.key_expr().as_str().to_owned();
                match sample.kind() {
                    SampleKind::Put => tokens.insert(key),
                    SampleKind::Delete => tokens.remove(&key),
                };
                tx.send_replace(tokens.len());
            })
            .await
            .map_err(|e| AgentError::Bus(BusError::Zenoh(e.to_string())))?;
        Ok(Self { live, missing_since: Some(Instant::now()), _subscriber: subscriber })
    }

    /// Waits until the tokens change, then notes whether a GM is live; returns whether one is.
    pub async fn changed(&mut self) -> bool {
        if self.live.changed().await.is_err() {
            // The subscriber is gone with its sender: nothing will change any more.
            std::future::pending::<()>().await;
        }
        let live = *self.live.borrow_and_update() > 0;
        match (live, self.missing_since) {
            (true, Some(since)) => {
                tracing::debug!(missing_ms = since.elapsed().as_millis() as u64, "a live GM is on the bus");
                self.missing_since = None;
            }
            (false, None) => {
                tracing::warn!("no live GM on the bus (the GM went away, or this process lost its router)");
                self.missing_since = Some(Instant::now());
            }
            _ => {}
        }
        live
    }

    /// When this participant gives up waiting for a GM after `wait` without one (None: a GM is live, or no
    /// wait is set).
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
