//! `d2a watch`: a page on 127.0.0.1 that shows a run as it happens, fed from the bus by server-sent
//! events: the step's activity feed, each desire-driven agent's gauges against their expected values, the
//! dissatisfaction curve, who is thinking, absent or restarting, and the model calls so far. A finished run
//! is shown from its trace. The page is plain HTML and a little script compiled into the binary.

use crate::error::EvalError;
use crate::trace::{self, Record};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse};
use axum::routing::get;
use bus_schema::{decode_to_json, RunId, RunKeys};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::convert::Infallible;
use std::future::Future;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};
use tokio::sync::broadcast;

/// The page, served as is.
const PAGE: &str = include_str!("watch.html");

/// Everything the page has been told so far, and the channel that tells it more. A browser that connects
/// late gets the history first, so it never misses a step.
#[derive(Clone)]
pub struct Hub {
    inner: Arc<Mutex<Vec<String>>>,
    tx: broadcast::Sender<(usize, String)>,
}

impl Default for Hub {
    fn default() -> Self {
        Self::new()
    }
}

impl Hub {
    /// An empty hub.
    pub fn new() -> Self {
        let (tx, _) = broadcast::channel(4096);
        Self { inner: Arc::default(), tx }
    }

    /// Publishes one update (a JSON object with a `type`) to every page, now and later.
    pub fn send(&self, update: Value) {
        let text = update.to_string();
        let mut history = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let seq = history.len();
        history.push(text.clone());
        // No page connected is fine: the history keeps it.
        let _ = self.tx.send((seq, text));
    }

    /// Updates so far.
    pub fn history(&self) -> Vec<String> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    fn subscribe(&self) -> (Vec<String>, broadcast::Receiver<(usize, String)>) {
        // Under the lock, so no update falls between the snapshot and the subscription.
        let history = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        (history.clone(), self.tx.subscribe())
    }
}

/// The updates a trace makes: per step, the events, then each desire-driven participant's state.
pub fn updates_from_records(records: &[Record]) -> Vec<Value> {
    let mut by_step: BTreeMap<u32, Vec<&Record>> = BTreeMap::new();
    for r in records {
        by_step.entry(r.step).or_default().push(r);
    }
    let total = by_step.keys().max().copied().unwrap_or(0);
    let mut calls: BTreeMap<&str, u64> = BTreeMap::new();
    let mut out = Vec::new();
    for (step, rs) in &by_step {
        for r in rs.iter().filter(|r| r.step == 1) {
            if let (Some(initial), Some(expected), Some(d0)) =
                (&r.initial_desires, &r.expected, r.initial_dissatisfaction)
            {
                out.push(state_update(&r.agent, 0, "initial", readings(initial, expected), Some(d0), 0));
            }
        }
        let entries: Vec<Value> = rs
            .iter()
            .map(|r| json!({"agent": r.agent, "action": r.action, "outcome": r.outcome, "failed": r.failed, "absent": r.absent}))
            .collect();
        let first = rs[0];
        out.push(json!({"type": "step", "step": step, "total_steps": total, "start": first.start, "end": first.end,
                        "entries": entries, "finished": false}));
        for r in rs {
            let c = calls.entry(&r.agent).or_default();
            *c += r.llm.by_purpose.values().map(|u| u.calls).sum::<u64>();
            let desires = match (&r.desires, &r.expected) {
                (Some(d), Some(e)) => readings(d, e),
                _ => Value::Null,
            };
            out.push(state_update(&r.agent, *step, "idle", desires, r.dissatisfaction, *c));
        }
    }
    out
}

fn readings(values: &BTreeMap<String, i32>, expected: &BTreeMap<String, f64>) -> Value {
    Value::Array(
        values
            .iter()
            .map(|(d, v)| json!({"dimension": d, "value": v, "expected": expected.get(d).copied().unwrap_or(0.0)}))
            .collect(),
    )
}

fn state_update(
    agent: &str,
    step: u32,
    phase: &str,
    desires: Value,
    dissatisfaction: Option<f64>,
    calls: u64,
) -> Value {
    json!({"type": "state", "agent": agent, "step": step, "phase": phase, "desires": desires,
           "dissatisfaction": dissatisfaction, "calls": calls})
}

/// Turns one decoded bus message into the page's update, if the page shows it.
pub fn update_from_bus(key: &str, message: &Value) -> Option<Value> {
    let kind = key.split('/').nth(2)?;
    match kind {
        "event" => {
            let mut m = message.clone();
            m["type"] = json!("step");
            Some(m)
        }
        "state" => {
            let desires = message["desires"]["readings"].as_array().map(|rs| {
                Value::Array(
                    rs.iter()
                        .map(|r| json!({"dimension": r["dimension"], "value": r["value"], "expected": r["expected"]}))
                        .collect(),
                )
            });
            let calls: u64 =
                message["usage"].as_array().map_or(0, |us| us.iter().filter_map(|u| u["calls"].as_u64()).sum());
            Some(state_update(
                message["agent"].as_str().unwrap_or(""),
                message["step"].as_u64().unwrap_or(0) as u32,
                message["phase"].as_str().unwrap_or(""),
                desires.unwrap_or(Value::Null),
                message["desires"]["dissatisfaction"].as_f64(),
                calls,
            ))
        }
        _ => None,
    }
}

/// Feeds the hub from a trace file (a finished run, or what a live run has written so far).
pub fn feed_from_trace(hub: &Hub, path: &Path, finished: bool) -> Result<(), EvalError> {
    let records = trace::read(path)?;
    let mut updates = updates_from_records(&records);
    // As the GM does at the end: the last step's events again, marked finished, after everything else
    // (a page stops listening once it sees it).
    let last = updates.iter().rev().find(|u| u["type"] == "step").cloned();
    if let Some(mut last) = last.filter(|_| finished) {
        last["finished"] = json!(true);
        updates.push(last);
    }
    for u in updates {
        hub.send(u);
    }
    Ok(())
}

/// Feeds the hub from the run's bus until `shutdown`: first what `trace` already holds (a run watched
/// late), then its events and telemetry, and who comes and goes (liveliness tokens, so a restart shows as a
/// participant gone and back).
pub async fn feed_from_bus(
    hub: Hub,
    session: zenoh::Session,
    run: RunId,
    trace: Option<&Path>,
    shutdown: impl Future<Output = ()>,
) -> Result<(), EvalError> {
    let keys = RunKeys::new(run.clone());
    let zerr = |e: zenoh::Error| EvalError::Watch(e.to_string());
    let events = session.declare_subscriber(keys.event()).await.map_err(zerr)?;
    let states = session.declare_subscriber(keys.state_all()).await.map_err(zerr)?;
    let alive_key = format!("d2a/{run}/alive/**");
    let alive = session.liveliness().declare_subscriber(&alive_key).history(true).await.map_err(zerr)?;
    // Subscribed first, so nothing falls between what the trace holds and what the bus says next.
    if let Some(path) = trace {
        feed_from_trace(&hub, path, false)?;
    }
    hub.send(json!({"type": "info", "text": format!("watching run {run} on the bus")}));
    tokio::pin!(shutdown);
    loop {
        let sample = tokio::select! {
            _ = &mut shutdown => break,
            s = events.recv_async() => s,
            s = states.recv_async() => s,
            s = alive.recv_async() => {
                if let Ok(s) = &s {
                    if let Some((_, role, name, instance)) = RunKeys::parse_alive(s.key_expr().as_str()) {
                        let up = s.kind() == zenoh::sample::SampleKind::Put;
                        hub.send(json!({"type": "presence", "role": role.as_str(), "name": name.as_str(),
                                        "instance": instance.to_string(), "alive": up}));
                    }
                }
                continue;
            }
        };
        let Ok(sample) = sample else { break };
        let encoding = sample.encoding().to_string();
        let bytes = sample.payload().to_bytes();
        match decode_to_json(&encoding, &bytes) {
            Ok(message) => {
                if let Some(u) = update_from_bus(sample.key_expr().as_str(), &message) {
                    hub.send(u);
                }
            }
            Err(e) => tracing::warn!(key = %sample.key_expr(), error = %e, "watch: a message could not be decoded"),
        }
    }
    let _ = session.close().await;
    Ok(())
}

/// The `for=MS` of a query string: how long a page wants live updates before the stream ends (for
/// snapshots: a headless browser dumps the page only once no request is open).
fn window_of(query: Option<&str>) -> Option<std::time::Duration> {
    query?
        .split('&')
        .find_map(|kv| kv.strip_prefix("for="))
        .and_then(|v| v.parse::<u64>().ok())
        .map(std::time::Duration::from_millis)
}

async fn events(hub: Hub, uri: axum::http::Uri) -> Sse<impl futures::Stream<Item = Result<Event, Infallible>>> {
    use futures::StreamExt;
    let window = window_of(uri.query());
    let (history, rx) = hub.subscribe();
    tracing::info!(
        history = history.len(),
        window_ms = window.map(|w| w.as_millis() as u64),
        "a page subscribed to live updates"
    );
    let next = history.len();
    let data = |v: Value| Ok(Event::default().data(v.to_string()));
    // The history, then a marker (the page notes how much it had before live updates), then live updates.
    let replay = futures::stream::iter(history.into_iter().map(|h| Ok(Event::default().data(h))))
        .chain(futures::stream::iter([data(json!({"type": "live"}))]));
    let live = futures::stream::unfold((rx, next), |(mut rx, next)| async move {
        loop {
            match rx.recv().await {
                Ok((seq, _)) if seq < next => continue,
                Ok((_, text)) => return Some((Ok(Event::default().data(text)), (rx, next))),
                Err(broadcast::error::RecvError::Lagged(_)) => {
                    let note = json!({"type": "info", "text": "the page fell behind; reload it for the full history"});
                    return Some((Ok(Event::default().data(note.to_string())), (rx, next)));
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    });
    let live: futures::stream::BoxStream<'static, Result<Event, Infallible>> = match window {
        None => live.boxed(),
        Some(w) => {
            live.take_until(tokio::time::sleep(w)).chain(futures::stream::iter([data(json!({"type": "end"}))])).boxed()
        }
    };
    Sse::new(replay.chain(live)).keep_alive(KeepAlive::default())
}

/// Binds the page's server on 127.0.0.1:`port` (0: any free port) and returns its address and the future
/// that serves it until `shutdown`.
pub async fn serve(
    hub: Hub,
    port: u16,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(SocketAddr, impl Future<Output = Result<(), EvalError>>), EvalError> {
    let listener = tokio::net::TcpListener::bind(("127.0.0.1", port))
        .await
        .map_err(|e| EvalError::Watch(format!("cannot listen on 127.0.0.1:{port}: {e}")))?;
    let addr = listener.local_addr().map_err(|e| EvalError::Watch(e.to_string()))?;
    let history = hub.clone();
    let app = axum::Router::new()
        .route("/", get(|| async { Html(PAGE) }))
        .route("/events", get(move |uri: axum::http::Uri| events(hub.clone(), uri)))
        .route(
            "/history.json",
            get(move || {
                let h = history.history();
                async move { ([("content-type", "application/json")], format!("[{}]", h.join(","))).into_response() }
            }),
        );
    let server = async move {
        axum::serve(listener, app).with_graceful_shutdown(shutdown).await.map_err(|e| EvalError::Watch(e.to_string()))
    };
    Ok((addr, server))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trace_becomes_steps_and_states_starting_from_delta_zero() {
        let text = [
            r#"{"run":"r","step":1,"agent":"Alice","kind":"d2a","start":"09:00 AM","end":"09:20 AM","action":"eat","outcome":"ok","desires":{"hunger":3},"expected":{"hunger":2.0},"dissatisfaction":1.0,"initial_desires":{"hunger":6},"initial_dissatisfaction":4.0,"llm":{"by_purpose":{"proposal":{"purpose":"proposal","calls":2,"prompt_tokens":1,"completion_tokens":1,"millis":1}}}}"#,
            r#"{"run":"r","step":1,"agent":"Bob","kind":"npc","start":"09:00 AM","end":"09:20 AM","action":"wave","outcome":"ok","llm":{}}"#,
            r#"{"run":"r","step":2,"agent":"Alice","kind":"d2a","start":"09:20 AM","end":"09:40 AM","action":"rest","outcome":"ok","desires":{"hunger":2},"expected":{"hunger":2.0},"dissatisfaction":0.0,"llm":{"by_purpose":{"proposal":{"purpose":"proposal","calls":1,"prompt_tokens":1,"completion_tokens":1,"millis":1}}}}"#,
        ]
        .join("\n");
        let records = trace::parse(Path::new("t"), &text).unwrap();
        let updates = updates_from_records(&records);
        let types: Vec<&str> = updates.iter().map(|u| u["type"].as_str().unwrap()).collect();
        assert_eq!(types, ["state", "step", "state", "state", "step", "state"]);
        assert_eq!((updates[0]["step"].as_u64(), updates[0]["dissatisfaction"].as_f64()), (Some(0), Some(4.0)));
        assert_eq!(updates[1]["entries"].as_array().unwrap().len(), 2);
        assert_eq!(updates[5]["calls"], 3, "calls so far add up over steps");
    }

    #[test]
    fn bus_events_and_states_become_updates_and_other_keys_do_not() {
        let ev = json!({"step": 2, "total_steps": 3, "start": "a", "end": "b", "entries": [], "finished": false});
        assert_eq!(update_from_bus("d2a/r/event", &ev).unwrap()["type"], "step");
        let st = json!({"agent": "Alice", "step": 2, "phase": "thinking: proposing", "desires": null,
                        "usage": [{"purpose": "proposal", "calls": 4}, {"purpose": "select", "calls": 1}]});
        let u = update_from_bus("d2a/r/state/Alice", &st).unwrap();
        assert_eq!((u["phase"].as_str(), u["calls"].as_u64()), (Some("thinking: proposing"), Some(5)));
        assert!(update_from_bus("d2a/r/act/Alice", &st).is_none());
    }

    #[test]
    fn the_snapshot_window_is_read_from_the_query() {
        assert_eq!(window_of(Some("for=1500")), Some(std::time::Duration::from_millis(1500)));
        assert_eq!(window_of(Some("x=1&for=20")), Some(std::time::Duration::from_millis(20)));
        assert_eq!(window_of(Some("for=soon")), None);
        assert_eq!(window_of(None), None);
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_late_page_gets_the_history_then_live_updates() {
        let hub = Hub::new();
        hub.send(json!({"type": "info", "text": "one"}));
        let (history, mut rx) = hub.subscribe();
        hub.send(json!({"type": "info", "text": "two"}));
        assert_eq!(history.len(), 1);
        assert_eq!(rx.recv().await.unwrap().0, 1);
    }
}
