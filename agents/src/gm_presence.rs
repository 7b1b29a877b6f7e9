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

/// Since when the run has had no live GM token (None while one is live), kept by zenoh's callback as the
/// tokens come and go: the time is right even when the participant was busy thinking meanwhile, and the
/// callback never blocks zenoh's thread (a queue left unread for minutes could otherwise fill).
pub struct GmPresence {
    missing_since: watch::Receiver<Option<Instant>>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl GmPresence {
    /// Watches the run's GM tokens, those already there included. Until one shows, the GM counts as missing
    /// from now.
    pub async fn watch(session: &Session, keys: &RunKeys) -> Result<Self, AgentError> {
        let (tx, missing_since) = watch::channel(Some(Instant::now()));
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
                let live = !tokens.is_empty();
                tx.send_if_modified(|since| match (live, *since) {
                    (true, Some(_)) => {
                        *since = None;
                        true
                    }
                    (false, None) => {
                        *since = Some(Instant::now());
                        true
                    }
                    _ => false,
                });
            })
            .await
            .map_err(|e| AgentError::Bus(BusError::Zenoh(e.to_string())))?;
        Ok(Self { missing_since, _subscriber: subscriber })
    }

    /// Waits until a GM comes or goes, and logs it.
    pub async fn changed(&mut self) {
        if self.missing_since.changed().await.is_err() {
            // The subscriber is gone with its sender: nothing will change any more.
            std::future::pending::<()>().await;
        }
        match *self.missing_since.borrow_and_update() {
            None => tracing::debug!("a live GM is on the bus"),
            Some(_) => tracing::warn!("no live GM on the bus (the GM went away, or this process lost its router)"),
        }
    }

    /// When this participant gives up waiting for a GM after `wait` without one (None: a GM is live, or no
    /// wait is set).
    pub fn gives_up_at(&self, wait: Option<Duration>) -> Option<Instant> {
        Some((*self.missing_since.borrow())? + wait?)
    }
}

/// Sleeps until `at`, or for ever when there is no such time (a `select!` branch that never fires).
pub async fn until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at.into()).await,
        None => std::future::pending().await,
    }
}
