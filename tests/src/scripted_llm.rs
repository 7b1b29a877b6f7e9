//! TEST DOUBLE: a scripted OpenAI-compatible chat-completions server on 127.0.0.1.
//!
//! It answers each request from the schema name the caller attached (`proposal`, `resolve`, ...) with a
//! fixed, schema-valid answer, reading only what a real model would read: the prompt. A `Fault` queue lets
//! tests make it fail (429, 500, hang, truncated body, schema-violating answer) before answering.

use axum::body::Bytes;
use axum::extract::State as Shared;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use serde_json::{json, Value};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A failure to inject for the next request.
#[derive(Debug, Clone)]
pub enum Fault {
    /// Answer with this HTTP status and a short body.
    Status(u16),
    /// Hold the request this long before answering normally.
    Hang(Duration),
    /// Send a body cut off in the middle of its JSON.
    Truncated,
    /// Answer 200 with content that violates the schema.
    BadContent,
    /// Answer 200 with this content instead of the script's answer.
    Content(String),
}

/// One request as the double saw it.
#[derive(Debug, Clone)]
pub struct Seen {
    /// The schema name, or empty for prose requests.
    pub schema: String,
    /// The request body.
    pub body: Value,
    /// When it arrived, counted from the double's start (its answer leaves one latency later).
    pub arrived: Duration,
    /// When its answer was ready to leave, on the same clock (None until then, or if the caller gave up
    /// first): `arrived` plus the double's own work, plus the latency for a scripted answer or the hang
    /// injected; an injected failure answers without the latency.
    pub answered: Option<Duration>,
}

struct State {
    started: std::time::Instant,
    latency: Duration,
    faults: Mutex<VecDeque<Fault>>,
    /// Faults for the next requests asking for one schema (by name), before the queue of any request's.
    schema_faults: Mutex<std::collections::HashMap<String, VecDeque<Fault>>>,
    seen: Mutex<Vec<Seen>>,
    /// While true, requests wait before they are answered (see [`ScriptedLlm::hold`]).
    held: tokio::sync::watch::Sender<bool>,
    /// The schema whose next request starts a hold (see [`ScriptedLlm::hold_from`]).
    hold_from: Mutex<Option<String>>,
    /// Requests received so far (its condition variable is `arrivals`, for [`ScriptedLlm::wait_served`]).
    served: Mutex<usize>,
    /// Notified as each request comes in.
    arrivals: std::sync::Condvar,
}

/// Which API a request came through: the answer is wrapped the way that API wraps it.
#[derive(Clone, Copy)]
enum Api {
    OpenAi,
    Ollama,
}

fn json_response(status: StatusCode, body: &[u8]) -> Response {
    (status, [(header::CONTENT_TYPE, "application/json")], body.to_vec()).into_response()
}

/// Answers one request: waits while the double is held, records it, then answers as scripted (after the
/// latency) or as the next injected fault says. Requests are served concurrently, as a model server
/// serves them; only the bookkeeping is behind locks, never the waiting nor the working out of answers.
async fn respond(state: Arc<State>, api: Api, request: Bytes) -> Response {
    // The model's time starts once the request's body has been received: parsing it is the server's work,
    // not the caller's (benchmarks count everything before this, receiving the body too, as the caller's).
    let received = state.started.elapsed();
    let raw: Value = serde_json::from_slice(&request).unwrap_or(Value::Null);
    let body = match api {
        Api::OpenAi => raw,
        Api::Ollama => from_ollama(raw),
    };
    let schema = body["response_format"]["json_schema"]["name"].as_str().unwrap_or("").to_owned();
    {
        let mut hold_from = state.hold_from.lock().unwrap();
        if hold_from.as_deref() == Some(schema.as_str()) {
            *hold_from = None;
            state.held.send_replace(true);
        }
    }
    let mut held = state.held.subscribe();
    let was_held = *held.borrow();
    // The sender lives in `state`, so the channel cannot close while a request is served.
    let _ = held.wait_for(|held| !*held).await;
    // A held request arrives, for its caller, when it is let go.
    let arrived = if was_held { state.started.elapsed() } else { received };
    // Worked out before the body is kept (moved, not copied) and outside every lock; unused when a fault
    // answers instead.
    let scripted = answer(&body);
    // The request is recorded and its fault taken under one lock, so the k-th request seen is the one that
    // got the k-th fault even when requests come in together.
    let (index, fault) = {
        let mut seen = state.seen.lock().unwrap();
        let for_schema = state.schema_faults.lock().unwrap().get_mut(&schema).and_then(|q| q.pop_front());
        seen.push(Seen { schema, body, arrived, answered: None });
        (seen.len() - 1, for_schema.or_else(|| state.faults.lock().unwrap().pop_front()))
    };
    *state.served.lock().unwrap() += 1;
    state.arrivals.notify_all();
    let wrap = |content: &str| match api {
        Api::OpenAi => completion(content),
        Api::Ollama => {
            json!({"model": "scripted", "message": {"role": "assistant", "content": content}, "done": true,
                               "prompt_eval_count": 11, "eval_count": 7})
        }
    };
    let (delay, status, bytes) = match fault {
        None => (state.latency, StatusCode::OK, wrap(&scripted).to_string().into_bytes()),
        Some(Fault::Status(code)) => (
            Duration::ZERO,
            StatusCode::from_u16(code).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR),
            json!({"error": {"message": "scripted failure"}}).to_string().into_bytes(),
        ),
        Some(Fault::Hang(d)) => (d, StatusCode::OK, wrap(&scripted).to_string().into_bytes()),
        Some(Fault::Truncated) => {
            let full = wrap(&scripted).to_string().into_bytes();
            (Duration::ZERO, StatusCode::OK, full[..full.len() / 2].to_vec())
        }
        Some(Fault::BadContent) => {
            (Duration::ZERO, StatusCode::OK, wrap("this is not json at all").to_string().into_bytes())
        }
        Some(Fault::Content(content)) => (Duration::ZERO, StatusCode::OK, wrap(&content).to_string().into_bytes()),
    };
    // No timer at all for an instant double: even a zero sleep waits for the timer wheel's next tick.
    if !delay.is_zero() {
        tokio::time::sleep(delay).await;
    }
    state.seen.lock().unwrap()[index].answered = Some(state.started.elapsed());
    json_response(status, &bytes)
}

/// The running double on 127.0.0.1, served from its own thread and runtime (so it works from sync and
/// async tests alike). Dropping it stops the server.
pub struct ScriptedLlm {
    state: Arc<State>,
    url: String,
    address: std::net::SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ScriptedLlm {
    /// Starts the double on a free loopback port.
    pub fn start() -> Self {
        Self::start_with_latency(Duration::ZERO)
    }

    /// Starts the double answering every request after `latency`, so that a step lasts long enough for a
    /// test to act in the middle of it (killing a participant mid-step, joining during a step).
    pub fn start_with_latency(latency: Duration) -> Self {
        Self::start_on("127.0.0.1:0", latency)
    }

    /// Starts the double listening on `address` (e.g. `0.0.0.0:0`, so that processes in other network
    /// namespaces reach it).
    pub fn start_on(address: &str, latency: Duration) -> Self {
        let listener = std::net::TcpListener::bind(address).expect("bind the scripted server");
        listener.set_nonblocking(true).expect("a non-blocking listener");
        let bound = listener.local_addr().expect("the scripted server's address");
        let state = Arc::new(State {
            started: std::time::Instant::now(),
            latency,
            faults: Mutex::default(),
            schema_faults: Mutex::default(),
            seen: Mutex::default(),
            held: tokio::sync::watch::Sender::new(false),
            hold_from: Mutex::default(),
            served: Mutex::new(0),
            arrivals: std::sync::Condvar::new(),
        });
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let router = axum::Router::new()
            .route(
                "/v1/chat/completions",
                axum::routing::post(|Shared(state): Shared<Arc<State>>, body: Bytes| respond(state, Api::OpenAi, body)),
            )
            .route(
                "/api/chat",
                axum::routing::post(|Shared(state): Shared<Arc<State>>, body: Bytes| respond(state, Api::Ollama, body)),
            )
            // Any size, as wiremock took (axum refuses bodies over 2 MiB by default): tests send long prompts.
            .layer(axum::extract::DefaultBodyLimit::disable())
            .with_state(state.clone());
        let thread = std::thread::spawn(move || {
            let runtime =
                tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
            runtime.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener).expect("a tokio listener");
                // Stopping drops the runtime with this thread, which ends every connection and request.
                tokio::select! {
                    served = axum::serve(listener, router) => served.expect("the scripted server runs"),
                    _ = stopped => {}
                }
            });
        });
        let url = format!("http://{bound}/v1");
        Self { state, url, address: bound, stop: Some(stop), thread: Some(thread) }
    }

    /// The base URL to pass as `--base-url` for `--llm openai`.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The base URL to pass as `--base-url` for `--llm ollama`.
    pub fn ollama_url(&self) -> String {
        self.url.trim_end_matches("/v1").to_owned()
    }

    /// Queues faults for the next requests, in order.
    pub fn inject(&self, faults: impl IntoIterator<Item = Fault>) {
        self.state.faults.lock().unwrap().extend(faults);
    }

    /// Queues faults for the next requests that ask for the schema `name`, in order (other requests are
    /// answered as scripted): how a test aims bad answers at one purpose while other processes call too.
    pub fn inject_for(&self, name: &str, faults: impl IntoIterator<Item = Fault>) {
        self.state.schema_faults.lock().unwrap().entry(name.to_owned()).or_default().extend(faults);
    }

    /// Holds every request unanswered until [`release`](Self::release): the run cannot move on, so a
    /// test can be sure something (a page, a watcher) is in place before the next step happens.
    pub fn hold(&self) {
        self.state.held.send_replace(true);
    }

    /// Holds every request from the next one asking for the schema `name` on, that one included, until
    /// [`release`](Self::release): the run stops at a known point (the GM resolving, say) however fast it goes.
    pub fn hold_from(&self, name: &str) {
        *self.state.hold_from.lock().unwrap() = Some(name.to_owned());
    }

    /// Waits until requests are held (by [`hold`](Self::hold) or [`hold_from`](Self::hold_from)).
    pub async fn until_held(&self) {
        let mut held = self.state.held.subscribe();
        let _ = held.wait_for(|held| *held).await;
    }

    /// Answers the held requests, and the next ones as they come.
    pub fn release(&self) {
        self.state.held.send_replace(false);
    }

    /// Waits until `n` requests in all have been served, or `limit` has passed; whether they were.
    pub fn wait_served(&self, n: usize, limit: Duration) -> bool {
        let count = self.state.served.lock().unwrap();
        let (count, _) = self.state.arrivals.wait_timeout_while(count, limit, |c| *c < n).unwrap();
        *count >= n
    }

    /// Requests served so far.
    pub fn served(&self) -> usize {
        *self.state.served.lock().unwrap()
    }

    /// Every request seen so far.
    pub fn seen(&self) -> Vec<Seen> {
        self.state.seen.lock().unwrap().clone()
    }

    /// The requests seen after the first `from` (see [`Self::served`]), without copying the earlier ones.
    pub fn seen_since(&self, from: usize) -> Vec<Seen> {
        self.state.seen.lock().unwrap().get(from..).map_or_else(Vec::new, <[Seen]>::to_vec)
    }

    /// Time since the double started: the clock of [`Seen::arrived`].
    pub fn now(&self) -> Duration {
        self.state.started.elapsed()
    }

    /// The server's address.
    pub fn address(&self) -> std::net::SocketAddr {
        self.address
    }
}

impl Drop for ScriptedLlm {
    fn drop(&mut self) {
        self.release();
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Rewrites an Ollama `/api/chat` body into the OpenAI shape the script reads, naming the schema by its
/// fields (Ollama requests carry the bare schema in `format`).
fn from_ollama(body: Value) -> Value {
    let mut normalised = json!({"messages": body["messages"].clone(), "ollama_options": body["options"].clone()});
    if let Some(format) = body.get("format").filter(|f| f.is_object()) {
        let props = &format["properties"];
        let name = if props.get("activities").is_some() {
            "proposal"
        } else if props.get("choice").is_some() {
            "select"
        } else if props.get("reason").is_some() {
            "value_update"
        } else if props.get("answer").is_some() {
            "check"
        } else if props.get("action").is_some() && message(&body, "system").contains("You are simulating") {
            "act"
        } else if props.get("action").is_some() {
            "npc_act"
        } else if props.get("feasible").is_some() {
            "resolve"
        } else if props.get("thought").is_some() {
            "react"
        } else if props.get("tasks").is_some() {
            "tasks"
        } else if props.get("plan").is_some() {
            "schedule"
        } else {
            "imagine"
        };
        normalised["response_format"] = json!({"type": "json_schema", "json_schema": {"name": name, "schema": format}});
    }
    normalised
}

fn completion(content: &str) -> Value {
    json!({
        "id": "scripted", "object": "chat.completion", "model": "scripted",
        "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}],
        "usage": {"prompt_tokens": 11, "completion_tokens": 7, "total_tokens": 18},
    })
}

fn message(body: &Value, role: &str) -> String {
    body["messages"]
        .as_array()
        .and_then(|ms| ms.iter().find(|m| m["role"] == role))
        .and_then(|m| m["content"].as_str())
        .unwrap_or("")
        .to_owned()
}

/// The text between `before` and the next `after` in `text`.
fn between<'a>(text: &'a str, before: &str, after: &str) -> Option<&'a str> {
    let start = text.find(before)? + before.len();
    let rest = &text[start..];
    Some(&rest[..rest.find(after)?])
}

/// The imagined feeling the double's selection favours.
pub const FAVOURED: &str = "completely refreshed and satisfied";
/// The double's hourly plan (the planning ablation).
pub const PLAN: &str = "PLAN: dance first, then lunch at the food trucks.";
/// The ReAct baseline's first action.
pub const REACT_FIRST: &str = "Get a fresh orange juice at the juice bars";
/// The BabyAGI baseline's first task list (prioritising puts the juice first).
pub const BABYAGI_FIRST: [&str; 4] = [
    "Greet Bob at the networking lounge",
    "Get a fresh orange juice at the juice bars",
    "Dance on the dance floor near the live music stage",
    "Rest on a bean bag in the chill-out zone",
];
/// The task the BabyAGI baseline adds after a result.
pub const BABYAGI_NEW_TASK: &str = "Take photos with Charlie at the photo booths";
/// The LLMob baseline's first planned activity (it needs a facility the party lacks, so it fails).
pub const LLMOB_FIRST: &str = "Swim a few lengths in the swimming pool";
/// The first activity of the LLMob baseline's plan after it re-planned.
pub const LLMOB_REPLANNED: &str = "Rest on a bean bag in the chill-out zone";
/// How the LLMob baseline's habits start.
pub const HABITS: &str = "HABITS:";
/// How the LLMob baseline's motivation starts.
pub const MOTIVATION: &str = "MOTIVATION:";
/// How the double's memory summaries start, so tests can find them in later prompts.
pub const SUMMARY: &str = "SUMMARY:";
/// The activity with Charlie the double proposes (and imagines best at 09:00).
pub const CHARLIE_ACTIVITY: &str = "Walk over to Charlie at the photo booths and ask him to take a picture together";
/// Where the double's resolutions put someone whose action mentions a place.
const PLACES: [(&str, &str); 6] = [
    ("juice", "the juice bars"),
    ("beverage", "the beverage stands"),
    ("bar", "the beverage stands"),
    ("dance floor", "the dance floor"),
    ("networking lounge", "the networking lounge"),
    ("photo booth", "the photo booths"),
];
/// How the double's reflections start, so tests can find them in later prompts.
pub const REFLECTION: &str = "REFLECTION:";
/// How the double's imagination analyses start, so tests can find them in selection prompts.
pub const ANALYSIS: &str = "ANALYSIS:";
/// How the double's BabyAGI analyses (why an action did or did not succeed) start.
pub const WHY: &str = "WHY:";
/// What the double's LLMob does when its act prompt holds no plan.
pub const LLMOB_UNPLANNED: &str = "Alice looks around the party without a plan";

/// Words by which the double's evaluator puts an activity in one of the paper's six categories.
pub const CATEGORY_WORDS: [(&str, &str); 8] = [
    ("juice", "Eating and Drinking"),
    ("lunch", "Eating and Drinking"),
    ("charlie", "Socializing"),
    ("bob", "Socializing"),
    ("greet", "Socializing"),
    ("dance", "Entertainment and Joy"),
    ("photo", "Creative and Artistic Expression"),
    ("rest", "Resting and Relaxing"),
];

/// Things the scripted participants sometimes want that the party does not have.
const ABSENT_THINGS: [&str; 2] = ["swimming pool", "sports car"];

fn answer(body: &Value) -> String {
    let schema_name = body["response_format"]["json_schema"]["name"].as_str().unwrap_or("");
    let schema = &body["response_format"]["json_schema"]["schema"];
    let system = message(body, "system");
    let user = message(body, "user");
    match schema_name {
        "proposal" => {
            // One activity per slot the schema asks for. Free slots ("1. activity") offer Charlie, the juice,
            // then others; company slots get an activity in that company, "alone" ones the juice first.
            let alone = [
                "Get a fresh orange juice at the juice bars",
                "Join the networking lounge and introduce herself to the guests",
                "Dance on the dance floor near the live music stage",
                "Rest on a bean bag in the chill-out zone",
            ];
            let free = [
                CHARLIE_ACTIVITY,
                "Get a fresh orange juice at the juice bars",
                "Dance on the dance floor near the live music stage",
                "Rest on a bean bag in the chill-out zone",
            ];
            let slots = schema["properties"]["activities"]["properties"].as_object().cloned().unwrap_or_default();
            let mut alone = alone.iter().cycle();
            let mut free = free.iter().cycle();
            let activities: serde_json::Map<String, Value> = slots
                .keys()
                .map(|key| {
                    let activity = if key.ends_with(". activity") {
                        free.next().expect("cycled")
                    } else if key.ends_with("with Charlie") {
                        CHARLIE_ACTIVITY
                    } else if key.ends_with("with Bob") {
                        "Find Bob by the live music stage and talk about the band"
                    } else if key.contains("with ") && !key.contains("anyone") {
                        "Say hello at the networking lounge"
                    } else {
                        alone.next().expect("cycled")
                    };
                    (key.clone(), json!(activity))
                })
                .collect();
            json!({ "activities": activities }).to_string()
        }
        "imagine" => {
            // Imagining is where the double has an opinion: at 09:00 talking to Charlie would leave Alice
            // fully satisfied, later a juice would.
            let activity = between(&user, "on this activity: ", "\n").unwrap_or("");
            let wanted = if user.contains("It is 09:00 AM") { "Charlie" } else { "juice" };
            let feeling = if activity.contains(wanted) { FAVOURED } else { "about the same as now" };
            let props = schema["properties"].as_object().cloned().unwrap_or_default();
            let analysis = format!("{ANALYSIS} doing \"{activity}\" would move some desires and leave the rest");
            let states: serde_json::Map<String, Value> = props
                .keys()
                .map(|k| (k.clone(), json!(if k == "analysis" { analysis.as_str() } else { feeling })))
                .collect();
            Value::Object(states).to_string()
        }
        "select" => {
            // Picks the activity whose imagined feelings are best, reading them from the prompt.
            let choice = (1..=10)
                .find(|i| {
                    between(&user, &format!("Feelings after activity {i}:"), "Activity ")
                        .or_else(|| between(&user, &format!("Feelings after activity {i}:"), "Choose"))
                        .is_some_and(|block| block.contains(FAVOURED))
                })
                .unwrap_or(1);
            json!({"choice": choice}).to_string()
        }
        "value_update" => {
            // A first rating jumps five steps; once a reflection is in the prompt it moves one step.
            let previous: i64 = between(&user, "Before this step, ", ".")
                .and_then(|s| s.rsplit(' ').next())
                .and_then(|v| v.trim().parse().ok())
                .unwrap_or(5);
            let step = if user.contains(REFLECTION) { 1 } else { 5 };
            json!({"reason": "the event touched this desire", "value": (previous + step).clamp(0, 10)}).to_string()
        }
        "check" => {
            // A change of more than three steps in one 20-minute activity is judged unreasonable.
            let rating = between(&user, "A rating set ", "\n").unwrap_or("");
            let from: i64 = between(rating, " from ", " to ").and_then(|v| v.trim().parse().ok()).unwrap_or(0);
            let to: i64 = between(rating, " to ", ".").and_then(|v| v.trim().parse().ok()).unwrap_or(0);
            json!({"answer": if (to - from).abs() > 3 { "b" } else { "a" }}).to_string()
        }
        "npc_act" => {
            let name = between(&system, "You play ", " at").unwrap_or("Someone");
            let action = if user.contains("turned to you") {
                format!("{name} smiles and answers the guest who spoke to {name}, then keeps chatting")
            } else if name == "Bob" && user.contains("It is 09:00 AM") {
                format!("{name} goes for a swim in the swimming pool")
            } else {
                format!("{name} greets the guests in the networking lounge")
            };
            json!({"action": action}).to_string()
        }
        "resolve" => {
            let agent = between(&user, "Resolve what ", " attempted").unwrap_or("Someone");
            let action = between(&user, "attempted: \"", "\"").unwrap_or("");
            let facilities: Vec<&str> = system.lines().filter(|l| l.starts_with("- ")).collect();
            let absent = ABSENT_THINGS
                .iter()
                .find(|thing| action.contains(*thing) && !facilities.iter().any(|f| f.to_lowercase().contains(*thing)));
            let place = PLACES.iter().find(|(word, _)| action.contains(word)).map_or("", |(_, place)| place);
            // Someone the action involves: the double reads where the world record says they are, and
            // whether their outcome is already settled this step, and makes its outcome agree with it.
            let people =
                format!("{}\n", between(&user, "Where people are as these minutes begin:\n", "\n\n").unwrap_or(""));
            let settled =
                format!("{}\n", between(&user, "Already settled for these minutes", "\n\nResolve what").unwrap_or(""));
            let involved = ["Alice", "Bob", "Charlie"].into_iter().find(|n| *n != agent && action.contains(n));
            let mut outcome = format!("{agent} does it: {action}.");
            if let Some(other) = involved {
                if let Some(theirs) = between(&settled, &format!("- {other}: "), "\n") {
                    outcome = format!("{agent} looks for {other}, but {other} is busy: {theirs}");
                }
                if let Some(at) = between(&people, &format!("- {other}: at "), "\n") {
                    outcome.push_str(&format!(" ({other} was at {at}.)"));
                }
            }
            match absent {
                Some(thing) => json!({"feasible": false, "missing": format!("a {thing}"), "outcome": format!("{agent} looks around in vain."),
                                      "place": "", "holding": "", "change": ""}),
                None => json!({"feasible": true, "missing": "", "outcome": outcome, "place": place, "holding": "", "change": ""}),
            }
            .to_string()
        }
        "" if user.contains("plan for the next few hours") => PLAN.to_owned(),
        "react" => {
            let action = if user.contains("It is 09:00 AM") {
                REACT_FIRST
            } else {
                "Dance on the dance floor near the live music stage"
            };
            json!({"thought": "Alice wants something to do", "action": action}).to_string()
        }
        "tasks" => {
            let max = schema["properties"]["tasks"]["maxItems"].as_u64().unwrap_or(3) as usize;
            let min = schema["properties"]["tasks"]["minItems"].as_u64().unwrap_or(0) as usize;
            let tasks: Vec<String> = if min == max && user.contains("put these tasks in the order") {
                // Prioritising: the listed tasks with the juice first, the others in their order.
                let listed: Vec<String> = user
                    .lines()
                    .filter_map(|l| {
                        l.split_once(". ").filter(|(n, _)| n.parse::<u32>().is_ok()).map(|(_, t)| t.to_owned())
                    })
                    .collect();
                let (juice, rest): (Vec<String>, Vec<String>) = listed.into_iter().partition(|t| t.contains("juice"));
                juice.into_iter().chain(rest).collect()
            } else if user.contains("last task:") {
                vec![BABYAGI_NEW_TASK.to_owned()]
            } else {
                BABYAGI_FIRST.iter().take(max).map(|t| t.to_string()).collect()
            };
            json!({"tasks": tasks}).to_string()
        }
        "schedule" => {
            // An hourly plan for the rest of the day, its first hour as the time asks.
            let first = if user.contains("It is 09:00 AM") { LLMOB_FIRST } else { LLMOB_REPLANNED };
            let plan = [
                format!("[09:00 - 10:00] {first}"),
                "[10:00 - 11:00] Enjoy the party, part 1".to_owned(),
                "[11:00 - 12:00] Enjoy the party, part 2".to_owned(),
            ];
            json!({"plan": plan}).to_string()
        }
        "act" => {
            // LLMob acts on the first line of the plan its prompt holds.
            let action = between(&user, "plan for the rest of the day:\n", "\n")
                .filter(|l| l.starts_with('['))
                .and_then(|l| l.split_once("] "))
                .map_or(LLMOB_UNPLANNED.to_owned(), |(_, a)| a.to_owned());
            json!({"action": action}).to_string()
        }
        "replan" => json!({"answer": if user.contains("is not available here") { "a" } else { "b" }}).to_string(),
        "" if user.contains("would likely do the following") => format!("{HABITS} dance and chat."),
        "" if user.contains("habits here") => format!("{HABITS} greets people first, then finds a drink."),
        "" if user.contains("why the action did or did not succeed") => {
            let action = between(&user, "action: ", "\n").unwrap_or("");
            format!("{WHY} \"{action}\" went as the place allowed.")
        }
        "" if user.contains("motivation for the rest of the day") => format!("{MOTIVATION} to enjoy the party."),
        "" if user.contains("memory of the day") => {
            // Keeps the oldest thing it knows (the summary's start, or the first folded line) and adds the newest.
            let older = between(&user, "Older moments of the day:\n", "\nWrite ").unwrap_or("").trim();
            let first = between(&user, "remembers of earlier today: ", "\n")
                .map(|s| s.trim_start_matches(SUMMARY).split(" Later: ").next().unwrap_or("").trim().to_owned())
                .or_else(|| older.lines().next().map(|l| l.trim_start_matches("- ").to_owned()))
                .unwrap_or_default();
            let last = older.lines().last().unwrap_or("").trim_start_matches("- ");
            format!("{SUMMARY} {first} Later: {last}")
        }
        "" if user.contains("judged unreasonable") => format!("{REFLECTION} one activity cannot change it that much."),
        "" if user.contains("Rewrite this activity sequence") => {
            // The evaluator's style rewrite: the lines as given, in a uniform "REWRITTEN:" wording.
            let lines = user.split("\n\n").nth(1).unwrap_or("");
            lines.lines().map(|l| l.replacen("]: ", "]: REWRITTEN: ", 1)).collect::<Vec<_>>().join("\n")
        }
        "action_categories" => {
            // The evaluator's category choice, read from the activity's words.
            let activity = between(&user, "Activity: \"", "\"").unwrap_or("").to_lowercase();
            let mut cats = Vec::new();
            for (word, cat) in CATEGORY_WORDS {
                if activity.contains(word) && !cats.contains(&cat) {
                    cats.push(cat);
                }
            }
            if cats.is_empty() {
                cats.push("Mental and Spiritual Well-being");
            }
            json!({"categories": cats}).to_string()
        }
        "judge" => {
            // The evaluator's judge prefers the sequence with fewer steps that could not be done or were
            // missed, whichever position it is shown in; equal counts are a tie.
            let one = between(&user, "Sequence one:\n", "\n\nSequence two:").unwrap_or("");
            let two = between(&user, "Sequence two:\n", "\n\nAnswer").unwrap_or("");
            let bad = |s: &str| s.matches("(could not be done)").count() + s.matches("(absent)").count();
            let (b1, b2) = (bad(one), bad(two));
            let score = |b: usize| 5 - b.min(5) as i64;
            let scores = |b| json!({"naturalness": score(b), "coherence": score(b), "plausibility": score(b)});
            let choice = if b1 < b2 {
                "one"
            } else if b2 < b1 {
                "two"
            } else {
                "tie"
            };
            json!({"sequence_one": scores(b1), "sequence_two": scores(b2), "reasoning": "fewer failed steps",
                   "more_human_like": choice})
            .to_string()
        }
        "" => "feels steady and calm".to_owned(),
        other => json!({"error": format!("the scripted server has no answer for schema {other}")}).to_string(),
    }
}
