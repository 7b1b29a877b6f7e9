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
use std::collections::{BTreeMap, BTreeSet};
use std::convert::Infallible;
use std::future::Future;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};
use tokio::sync::broadcast;

/// The page: its head and script, then (at the marker) the updates so far as inline scripts, then its end.
const PAGE: &str = include_str!("watch.html");

/// Where the updates go in [`PAGE`].
const UPDATES_MARKER: &str = "<!--UPDATES-->";

/// What a run's page knows besides its updates: the run's own step count and which way each desire is good.
#[derive(Debug, Clone, Default)]
pub struct RunFacts {
    /// The run's step count (from its meta.json or its GM), so a trace read mid-run does not pass for all
    /// of it.
    pub total_steps: Option<u32>,
    /// Per desire dimension, whether lower is better (hunger, thirst, sleepiness), from the scenario.
    pub lower_is_better: BTreeMap<String, bool>,
}

/// Everything the page has been told so far, and the channel that tells it more. A browser that connects
/// late gets the history first, so it never misses a step; each step is told once (a step read back from
/// the trace is not told again when the bus repeats it), and the end of the run once.
#[derive(Clone)]
pub struct Hub {
    inner: Arc<Mutex<Told>>,
    tx: broadcast::Sender<(usize, String)>,
}

/// What a hub has told.
#[derive(Default)]
struct Told {
    history: Vec<String>,
    steps: BTreeSet<u32>,
    finished: bool,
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

    fn told(&self) -> std::sync::MutexGuard<'_, Told> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Publishes one update (a JSON object with a `type`) to every page, now and later. A `step` already
    /// told is dropped (the end of the run, a step marked `finished`, is told once more, once); whether it
    /// was sent.
    pub fn send(&self, update: Value) -> bool {
        let mut told = self.told();
        if update["type"] == "step" {
            let step = update["step"].as_u64().unwrap_or(0) as u32;
            let finishing = update["finished"] == true;
            if finishing {
                if told.finished {
                    return false;
                }
                told.finished = true;
            } else if !told.steps.insert(step) {
                return false;
            }
            told.steps.insert(step);
        }
        let text = update.to_string();
        let seq = told.history.len();
        told.history.push(text.clone());
        // No page connected is fine: the history keeps it.
        let _ = self.tx.send((seq, text));
        true
    }

    /// Updates so far.
    pub fn history(&self) -> Vec<String> {
        self.told().history.clone()
    }

    /// The steps told so far.
    pub fn steps(&self) -> BTreeSet<u32> {
        self.told().steps.clone()
    }

    /// Whether the end of the run has been told.
    pub fn finished(&self) -> bool {
        self.told().finished
    }

    fn subscribe(&self) -> (Vec<String>, broadcast::Receiver<(usize, String)>) {
        // Under the lock, so no update falls between the snapshot and the subscription.
        let told = self.told();
        (told.history.clone(), self.tx.subscribe())
    }
}

/// The updates a trace makes, step by step: per step, its desire-driven participants' initial states
/// (step 1 only), the step's events, then each participant's state after it.
pub fn step_groups(records: &[Record], facts: &RunFacts) -> Vec<(u32, Vec<Value>)> {
    let mut by_step: BTreeMap<u32, Vec<&Record>> = BTreeMap::new();
    for r in records {
        by_step.entry(r.step).or_default().push(r);
    }
    let total = facts.total_steps.unwrap_or_else(|| by_step.keys().max().copied().unwrap_or(0));
    let mut calls: BTreeMap<&str, u64> = BTreeMap::new();
    let mut out = Vec::new();
    for (step, rs) in &by_step {
        let mut group = Vec::new();
        for r in rs.iter().filter(|r| r.step == 1) {
            if let (Some(initial), Some(expected), Some(d0)) =
                (&r.initial_desires, &r.expected, r.initial_dissatisfaction)
            {
                group.push(state_update(&r.agent, 0, "initial", readings(initial, expected, facts), Some(d0), 0));
            }
        }
        let entries: Vec<Value> = rs
            .iter()
            .map(|r| json!({"agent": r.agent, "action": r.action, "outcome": r.outcome, "failed": r.failed, "absent": r.absent}))
            .collect();
        let first = rs[0];
        group.push(json!({"type": "step", "step": step, "total_steps": total, "start": first.start, "end": first.end,
                          "entries": entries, "finished": false}));
        for r in rs {
            let c = calls.entry(&r.agent).or_default();
            *c += r.llm.by_purpose.values().map(|u| u.calls).sum::<u64>();
            let desires = match (&r.desires, &r.expected) {
                (Some(d), Some(e)) => readings(d, e, facts),
                _ => Value::Null,
            };
            group.push(state_update(&r.agent, *step, "idle", desires, r.dissatisfaction, *c));
        }
        out.push((*step, group));
    }
    out
}

/// The updates a trace makes: [`step_groups`] one after another.
pub fn updates_from_records(records: &[Record], facts: &RunFacts) -> Vec<Value> {
    step_groups(records, facts).into_iter().flat_map(|(_, g)| g).collect()
}

fn readings(values: &BTreeMap<String, i32>, expected: &BTreeMap<String, f64>, facts: &RunFacts) -> Value {
    Value::Array(
        values
            .iter()
            .map(|(d, v)| {
                let mut reading =
                    json!({"dimension": d, "value": v, "expected": expected.get(d).copied().unwrap_or(0.0)});
                if let Some(lower) = facts.lower_is_better.get(d) {
                    reading["lower_is_better"] = json!(lower);
                }
                reading
            })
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
                        .map(|r| {
                            json!({"dimension": r["dimension"], "value": r["value"], "expected": r["expected"],
                                   "lower_is_better": r["lower_is_better"]})
                        })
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
pub fn feed_from_trace(hub: &Hub, path: &Path, finished: bool, facts: &RunFacts) -> Result<(), EvalError> {
    let records = trace::read(path)?;
    let mut updates = updates_from_records(&records, facts);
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

/// Tells the steps below `below` that the hub has not told yet, read from the trace (with their
/// participants' states, marked `past`: a page draws them on the curve and leaves its gauges as they are).
/// How a step whose event went out before the page's subscription reached the router is still shown.
/// Returns how many steps it told.
pub fn fill_from_trace(hub: &Hub, path: &Path, below: u32, facts: &RunFacts) -> Result<usize, EvalError> {
    let told = hub.steps();
    let missing = |step: u32| step < below && !told.contains(&step);
    if !(1..below).any(missing) || !path.is_file() {
        return Ok(0);
    }
    let records = trace::read(path)?;
    let mut filled = 0;
    for (step, group) in step_groups(&records, facts) {
        if !missing(step) {
            continue;
        }
        for mut u in group {
            if u["type"] == "state" {
                u["past"] = json!(true);
                hub.send(u);
            } else if hub.send(u) {
                filled += 1;
            }
        }
    }
    Ok(filled)
}

/// How often a live page's feed looks at the trace for steps the bus did not bring.
const TRACE_LOOK: std::time::Duration = std::time::Duration::from_secs(2);

/// Feeds the hub from the run's bus until `shutdown`: first what `trace` already holds (a run watched
/// late), then its events and telemetry, and who comes and goes (liveliness tokens, so a restart shows as a
/// participant gone and back). A step the bus did not bring (its event went out while the subscription was
/// still on its way to the router, before the trace held it) is read from the trace as soon as it is there.
pub async fn feed_from_bus(
    hub: Hub,
    session: zenoh::Session,
    run: RunId,
    trace: Option<&Path>,
    facts: RunFacts,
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
        feed_from_trace(&hub, path, false, &facts)?;
    }
    hub.send(json!({"type": "info", "text": format!("watching run {run} on the bus")}));
    let mut look = tokio::time::interval(TRACE_LOOK);
    let mut trace_len = None;
    tokio::pin!(shutdown);
    loop {
        let sample = tokio::select! {
            _ = &mut shutdown => break,
            s = events.recv_async() => s,
            s = states.recv_async() => s,
            _ = look.tick() => {
                // A gap below the newest step told is filled from the trace once the trace has grown.
                if let (Some(path), Some(&newest)) = (trace, hub.steps().last()) {
                    let len = std::fs::metadata(path).map(|m| m.len()).ok();
                    if len != trace_len {
                        trace_len = len;
                        if let Err(e) = fill_from_trace(&hub, path, newest, &facts) {
                            tracing::warn!(error = %e, "watch: the trace could not be read for missing steps");
                        }
                    }
                }
                continue;
            }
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
                    if u["type"] == "step" {
                        // The steps before this one come first, from the trace if the bus missed them.
                        let step = u["step"].as_u64().unwrap_or(0) as u32;
                        if let Some(path) = trace {
                            if let Err(e) = fill_from_trace(&hub, path, step, &facts) {
                                tracing::warn!(error = %e, "watch: the trace could not be read for missing steps");
                            }
                        }
                    }
                    hub.send(u);
                }
            }
            Err(e) => tracing::warn!(key = %sample.key_expr(), error = %e, "watch: a message could not be decoded"),
        }
    }
    let _ = session.close().await;
    Ok(())
}

/// A query string's value of `name` as a number (`for=MS`, `from=N`).
fn query_number(query: Option<&str>, name: &str) -> Option<u64> {
    let prefix = format!("{name}=");
    query?.split('&').find_map(|kv| kv.strip_prefix(prefix.as_str())).and_then(|v| v.parse::<u64>().ok())
}

/// The `for=MS` of a query string: how long a page wants live updates before it is complete (for
/// snapshots: a headless browser dumps or shoots the page once it has loaded).
fn window_of(query: Option<&str>) -> Option<std::time::Duration> {
    query_number(query, "for").map(std::time::Duration::from_millis)
}

/// One update as an inline script of the page (`</` escaped, so no text can end the script early).
fn script(update: &str) -> String {
    format!("<script>d2a({})</script>\n", update.replace("</", "<\\/"))
}

/// The live updates after the first `next`, as text, until the hub closes.
fn live_after(
    rx: broadcast::Receiver<(usize, String)>,
    next: usize,
) -> impl futures::Stream<Item = String> + Send + 'static {
    futures::stream::unfold((rx, next), |(mut rx, next)| async move {
        loop {
            match rx.recv().await {
                Ok((seq, _)) if seq < next => continue,
                Ok((_, text)) => return Some((text, (rx, next))),
                Err(broadcast::error::RecvError::Lagged(_)) => {
                    let note = json!({"type": "info", "text": "the page fell behind; reload it for the full history"});
                    return Some((note.to_string(), (rx, next)));
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    })
}

/// Whether an update is the end of the run (after it nothing more comes).
fn ends_the_run(text: &str) -> bool {
    serde_json::from_str::<Value>(text).is_ok_and(|u| u["type"] == "step" && u["finished"] == true)
}

/// The page. Its text holds every update so far, drawn by the page's script as it loads, so the page
/// shows the run as it stands without waiting for anything. Without `for`, it then listens for live
/// updates by server-sent events. With `?for=MS` the live updates come in the page's own text instead,
/// for MS milliseconds or until the run ends, and only then is the page complete: how a headless browser
/// (`chromium --headless --dump-dom`, `--screenshot`), which captures a page once it has loaded, captures
/// a live run.
async fn page(hub: Hub, uri: axum::http::Uri) -> axum::response::Response {
    use futures::StreamExt;
    let window = window_of(uri.query());
    let (history, rx) = hub.subscribe();
    tracing::info!(
        history = history.len(),
        window_ms = window.map(|w| w.as_millis() as u64),
        "a page subscribed to live updates"
    );
    let (head, tail) = PAGE.split_once(UPDATES_MARKER).expect("the page has its updates marker");
    let next = history.len();
    let finished = history.iter().any(|h| ends_the_run(h));
    let mut text = String::from(head);
    for h in &history {
        text.push_str(&script(h));
    }
    let Some(window) = window else {
        text.push_str(&format!("<script>d2aLive({next})</script>\n"));
        text.push_str(tail);
        return Html(text).into_response();
    };
    text.push_str(&script(&json!({"type": "live"}).to_string()));
    let end = format!("{}{tail}", script(&json!({"type": "end"}).to_string()));
    let live: futures::stream::BoxStream<'static, String> = if finished {
        futures::stream::empty().boxed()
    } else {
        // Up to and including the end of the run, within the window.
        let until_end = live_after(rx, next).scan(false, |ended, u| {
            let out = (!*ended).then(|| {
                *ended = ends_the_run(&u);
                u
            });
            futures::future::ready(out)
        });
        until_end.take_until(tokio::time::sleep(window)).map(|u| script(&u)).boxed()
    };
    let body = futures::stream::iter([text]).chain(live).chain(futures::stream::iter([end]));
    let body = axum::body::Body::from_stream(body.map(Ok::<_, Infallible>));
    ([("content-type", "text/html; charset=utf-8")], body).into_response()
}

async fn events(hub: Hub, uri: axum::http::Uri) -> Sse<impl futures::Stream<Item = Result<Event, Infallible>>> {
    use futures::StreamExt;
    let window = window_of(uri.query());
    let from = query_number(uri.query(), "from").unwrap_or(0) as usize;
    let (history, rx) = hub.subscribe();
    tracing::info!(
        history = history.len(),
        from,
        window_ms = window.map(|w| w.as_millis() as u64),
        "a page subscribed to live updates"
    );
    let next = history.len();
    let data = |v: Value| Ok(Event::default().data(v.to_string()));
    // The history (after what the page's text held), then a marker (the page notes how much it had before
    // live updates), then live updates.
    let replay = futures::stream::iter(history.into_iter().skip(from).map(|h| Ok(Event::default().data(h))))
        .chain(futures::stream::iter([data(json!({"type": "live"}))]));
    let live = live_after(rx, next).map(|text| Ok(Event::default().data(text)));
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
    let pages = hub.clone();
    let app = axum::Router::new()
        .route("/", get(move |uri: axum::http::Uri| page(pages.clone(), uri)))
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
        let updates = updates_from_records(&records, &RunFacts::default());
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

    #[test]
    fn each_step_is_told_once_and_a_step_the_bus_missed_comes_from_the_trace_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("trace.jsonl");
        let line = |step: u32| {
            format!(
                r#"{{"run":"r","step":{step},"agent":"Alice","kind":"d2a","start":"s{step}","end":"e","action":"a{step}","outcome":"o","desires":{{"hunger":3}},"expected":{{"hunger":2.0}},"dissatisfaction":1.0,"llm":{{}}}}"#
            )
        };
        std::fs::write(&path, [line(1), line(2), line(3)].join("\n")).unwrap();
        let facts = RunFacts { total_steps: Some(30), lower_is_better: [("hunger".to_owned(), true)].into() };
        let hub = Hub::new();
        feed_from_trace(&hub, &path, false, &facts).unwrap();
        // Step 4 went out on the bus before the page's subscription; step 5 is the first it hears.
        std::fs::write(&path, [line(1), line(2), line(3), line(4)].join("\n")).unwrap();
        assert_eq!(fill_from_trace(&hub, &path, 5, &facts).unwrap(), 1);
        assert!(hub.send(json!({"type": "step", "step": 5, "total_steps": 30, "entries": [], "finished": false})));
        assert!(!hub.send(json!({"type": "step", "step": 5, "total_steps": 30, "entries": [], "finished": false})));
        assert!(hub.send(json!({"type": "step", "step": 5, "total_steps": 30, "entries": [], "finished": true})));
        assert!(!hub.send(json!({"type": "step", "step": 5, "total_steps": 30, "entries": [], "finished": true})));
        let steps: Vec<(u64, bool)> = hub
            .history()
            .iter()
            .map(|h| serde_json::from_str::<Value>(h).unwrap())
            .filter(|u| u["type"] == "step")
            .map(|u| {
                assert_eq!(u["total_steps"], 30, "the run's own step count, not the trace's: {u}");
                (u["step"].as_u64().unwrap(), u["finished"] == true)
            })
            .collect();
        assert_eq!(steps, [(1, false), (2, false), (3, false), (4, false), (5, false), (5, true)]);
        let filled_state = hub
            .history()
            .iter()
            .map(|h| serde_json::from_str::<Value>(h).unwrap())
            .find(|u| u["type"] == "state" && u["step"] == 4);
        let filled_state = filled_state.expect("step 4's state");
        assert_eq!(filled_state["past"], true, "a state read back late leaves the gauges alone");
        assert_eq!(filled_state["desires"][0]["lower_is_better"], true);
    }

    #[test]
    fn the_page_holds_the_updates_so_far_as_scripts_no_text_can_end() {
        assert_eq!(script(r#"{"text":"</script><b>"}"#), "<script>d2a({\"text\":\"<\\/script><b>\"})</script>\n");
        assert!(PAGE.contains(UPDATES_MARKER));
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
