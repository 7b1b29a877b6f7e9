//! The simultaneous-move turn protocol.
//!
//! For each step the GM sends every roster member its turn, re-sending until that member's action is in
//! (and at once when a member's liveliness token appears, e.g. after a restart), resolves all actions in
//! parallel, writes the previous step's trace records (completed by the desires each agent settled at the
//! start of this step), publishes the events, and carries outcomes and perceptions into the next turns.
//! After the last step a closing turn lets desire-driven agents settle the last outcome.

use crate::error::GmError;
use crate::perceive::perceptions;
use crate::resolve::{resolve, StepAction, Window};
use crate::trace::{TraceRecord, TraceWriter, UsageSummary};
use bus_schema::process::new_instance_id;
use bus_schema::{
    decode_sample, encode, open_client, publish, Action, EventEntry, MemberStatus, Outcome, ParticipantName,
    PurposeUsage, Role, RunId, RunKeys, StatusReply, StepEvents, Turn, WireMessage,
};
use futures::future::try_join_all;
use llm::LlmClient;
use scenario::{AgentKind, Scenario};
use std::collections::BTreeMap;
use std::future::Future;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

/// What the GM needs to run a party.
#[derive(Debug, Clone)]
pub struct GmConfig {
    /// The run.
    pub run: RunId,
    /// The world.
    pub scenario: Arc<Scenario>,
    /// Steps to simulate.
    pub steps: u32,
    /// Router endpoints.
    pub connect: Vec<String>,
    /// Where the run's files go (`trace.jsonl`).
    pub run_dir: PathBuf,
    /// How often a turn is re-sent to a member whose action is not in yet.
    pub resend_every: Duration,
}

/// What a finished run produced.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// The trace file.
    pub trace: PathBuf,
    /// Steps simulated.
    pub steps: u32,
}

type Sub = Subscriber<FifoChannelHandler<Sample>>;

struct Gm {
    config: GmConfig,
    llm: LlmClient,
    session: Session,
    keys: RunKeys,
    roster: Vec<ParticipantName>,
    actions: Sub,
    alive: Sub,
    status: Arc<Mutex<StatusReply>>,
    trace: TraceWriter,
}

/// Runs the party to the end (or until `shutdown`), writing the trace.
pub async fn run(config: GmConfig, llm: LlmClient, shutdown: impl Future<Output = ()>) -> Result<RunSummary, GmError> {
    let trace = TraceWriter::open(&config.run_dir)?;
    let session = open_client(&config.connect).await?;
    let keys = RunKeys::new(config.run.clone());
    let roster: Vec<ParticipantName> = config.scenario.participants.iter().map(|p| p.name.clone()).collect();
    let actions = session.declare_subscriber(keys.act_all()).await.map_err(GmError::zenoh)?;
    let alive = session
        .liveliness()
        .declare_subscriber(keys.alive_role(Role::Agent))
        .history(true)
        .await
        .map_err(GmError::zenoh)?;
    let status = Arc::new(Mutex::new(StatusReply {
        step: 0,
        total_steps: config.steps,
        finished: false,
        members: roster.iter().map(|n| MemberStatus { name: n.clone(), alive: false, acted: false }).collect(),
    }));
    let status_task = tokio::spawn(serve_status(session.clone(), keys.gm_status(), status.clone()));
    let _token = session
        .liveliness()
        .declare_token(keys.alive(Role::Gm, "gm", &new_instance_id()))
        .await
        .map_err(GmError::zenoh)?;
    tracing::info!(run = %config.run, steps = config.steps, llm = %llm.backend_id(), "game master up");

    let mut gm = Gm { config, llm, session: session.clone(), keys, roster, actions, alive, status, trace };
    let result = tokio::select! {
        r = gm.drive() => r,
        _ = shutdown => {
            tracing::warn!("interrupted; the trace holds every completed step");
            Err(GmError::Interrupted)
        }
    };
    status_task.abort();
    let _ = session.close().await;
    result
}

async fn serve_status(session: Session, key: String, status: Arc<Mutex<StatusReply>>) {
    let Ok(queryable) = session.declare_queryable(&key).await else {
        tracing::error!(%key, "cannot serve the status queryable");
        return;
    };
    while let Ok(query) = queryable.recv_async().await {
        let reply = encode(&*status.lock().unwrap_or_else(|e| e.into_inner()));
        if let Err(e) = query.reply(&key, reply).encoding(StatusReply::encoding()).await {
            tracing::warn!(error = %e, "status reply failed");
        }
    }
}

impl Gm {
    fn window(&self, step: u32) -> Window {
        let minutes = self.config.scenario.step_minutes;
        let start = self.config.scenario.start.plus((step - 1) * minutes);
        Window { step, start: start.label(), end: start.plus(minutes).label(), minutes }
    }

    fn kind_of(&self, name: &ParticipantName) -> AgentKind {
        self.config.scenario.participant(name.as_str()).map_or(AgentKind::Npc, |p| p.kind)
    }

    fn set_status(&self, f: impl FnOnce(&mut StatusReply)) {
        f(&mut self.status.lock().unwrap_or_else(|e| e.into_inner()));
    }

    async fn drive(&mut self) -> Result<RunSummary, GmError> {
        let total = self.config.steps;
        let mut last_outcomes: BTreeMap<ParticipantName, Outcome> = BTreeMap::new();
        let mut perceived: BTreeMap<ParticipantName, Vec<String>> = BTreeMap::new();
        let mut pending: Vec<TraceRecord> = Vec::new();
        let mut last_entries = Vec::new();

        for step in 1..=total + 1 {
            let closing = step > total;
            let window = self.window(step);
            let turns: BTreeMap<ParticipantName, Turn> = self
                .roster
                .iter()
                .map(|n| {
                    let turn = Turn {
                        step,
                        total_steps: total,
                        start: window.start.clone(),
                        end: window.end.clone(),
                        step_minutes: window.minutes,
                        closing,
                        last_outcome: last_outcomes.get(n).cloned(),
                        perceptions: perceived.get(n).cloned().unwrap_or_default(),
                        roster: self.roster.clone(),
                    };
                    (n.clone(), turn)
                })
                .collect();
            self.set_status(|s| {
                s.step = step.min(total);
                s.members.iter_mut().for_each(|m| m.acted = false);
            });
            if closing {
                tracing::info!("closing turn: agents settle the last outcome");
            } else {
                tracing::info!(step, start = %window.start, "step begins");
            }
            let actions = self.collect(step, &turns).await?;

            // The actions of this step carry the desires settled from the previous step's outcomes.
            for record in &mut pending {
                if let Some(a) = ParticipantName::new(record.agent.clone()).ok().and_then(|n| actions.get(&n)) {
                    record.set_desires(a.settled.as_ref(), None);
                    if closing {
                        record.llm = merge_usage(&record.llm, &a.usage);
                    }
                }
            }
            if !pending.is_empty() {
                self.trace.append(&pending)?;
                pending.clear();
            }
            if closing {
                break;
            }

            let everyone: Vec<StepAction> =
                actions.iter().map(|(n, a)| StepAction { agent: n.to_string(), text: a.text.clone() }).collect();
            let this = &*self;
            let (everyone, window_ref, actions_ref) = (&everyone, &window, &actions);
            let outcomes: Vec<Outcome> = try_join_all(this.roster.iter().map(|n| async move {
                resolve(&this.llm, &this.config.scenario, &this.roster, window_ref, everyone, n, &actions_ref[n].text)
                    .await
            }))
            .await?;

            last_entries = outcomes
                .iter()
                .map(|o| EventEntry {
                    agent: o.agent.clone(),
                    action: o.action.clone(),
                    outcome: o.text.clone(),
                    failed: o.failed,
                    absent: false,
                })
                .collect();
            for o in &outcomes {
                let action = &actions[&o.agent];
                let mut record = TraceRecord {
                    run: self.config.run.to_string(),
                    step,
                    agent: o.agent.to_string(),
                    kind: match self.kind_of(&o.agent) {
                        AgentKind::D2a => "d2a".into(),
                        AgentKind::Npc => "npc".into(),
                    },
                    start: window.start.clone(),
                    end: window.end.clone(),
                    action: o.action.clone(),
                    outcome: o.text.clone(),
                    failed: o.failed,
                    absent: false,
                    perceived: turns[&o.agent].perceptions.clone(),
                    desires: None,
                    expected: None,
                    dissatisfaction: None,
                    dissatisfaction_by_dimension: None,
                    desires_before: None,
                    descriptions: None,
                    llm: UsageSummary::from_usage(&action.usage),
                };
                record.set_desires(None, action.acted_on.as_ref());
                pending.push(record);
            }
            perceived = self.roster.iter().map(|n| (n.clone(), perceptions(n, &window.start, &outcomes))).collect();
            last_outcomes = outcomes.into_iter().map(|o| (o.agent.clone(), o)).collect();
            let events = StepEvents {
                step,
                total_steps: total,
                start: window.start.clone(),
                end: window.end.clone(),
                entries: last_entries.clone(),
                finished: false,
            };
            publish(&self.session, &self.keys.event(), &events).await?;
            tracing::info!(step, "step resolved");
        }

        self.set_status(|s| s.finished = true);
        let window = self.window(total);
        let finished = StepEvents {
            step: total,
            total_steps: total,
            start: window.start,
            end: window.end,
            entries: last_entries,
            finished: true,
        };
        publish(&self.session, &self.keys.event(), &finished).await?;
        tracing::info!(trace = %self.trace.path().display(), "run finished");
        Ok(RunSummary { trace: self.trace.path().to_owned(), steps: total })
    }

    /// Collects one action per roster member for `step`, re-sending turns until each is in.
    async fn collect(
        &mut self,
        step: u32,
        turns: &BTreeMap<ParticipantName, Turn>,
    ) -> Result<BTreeMap<ParticipantName, Action>, GmError> {
        let mut got: BTreeMap<ParticipantName, Action> = BTreeMap::new();
        let mut resend = tokio::time::interval(self.config.resend_every);
        loop {
            if got.len() == turns.len() {
                return Ok(got);
            }
            tokio::select! {
                _ = resend.tick() => {
                    for (name, turn) in turns.iter().filter(|(n, _)| !got.contains_key(*n)) {
                        publish(&self.session, &self.keys.turn(name), turn).await?;
                    }
                }
                sample = self.actions.recv_async() => {
                    let sample = sample.map_err(GmError::zenoh)?;
                    let action: Action = match decode_sample(&sample) {
                        Ok(a) => a,
                        Err(e) => { tracing::warn!(key = %sample.key_expr(), error = %e, "ignoring an unreadable action"); continue; }
                    };
                    let sender = RunKeys::last_chunk(sample.key_expr().as_str());
                    if action.id.run != self.config.run || sender.as_ref() != Some(&action.id.agent) || !turns.contains_key(&action.id.agent) {
                        tracing::warn!(key = %sample.key_expr(), id = ?action.id, "ignoring an action that does not belong here");
                        continue;
                    }
                    if action.id.step != step {
                        tracing::debug!(id = ?action.id, "ignoring an action of another step (a re-send)");
                        continue;
                    }
                    if got.contains_key(&action.id.agent) {
                        continue; // a re-sent action is a no-op
                    }
                    self.set_status(|s| s.members.iter_mut().filter(|m| m.name == action.id.agent).for_each(|m| m.acted = true));
                    got.insert(action.id.agent.clone(), action);
                }
                sample = self.alive.recv_async() => {
                    let sample = sample.map_err(GmError::zenoh)?;
                    let Some((_, _, name, instance)) = RunKeys::parse_alive(sample.key_expr().as_str()) else { continue };
                    let present = sample.kind() == SampleKind::Put;
                    tracing::info!(%name, %instance, present, "membership change");
                    self.set_status(|s| s.members.iter_mut().filter(|m| m.name == name).for_each(|m| m.alive = present));
                    if present && !got.contains_key(&name) {
                        if let Some(turn) = turns.get(&name) {
                            publish(&self.session, &self.keys.turn(&name), turn).await?;
                        }
                    }
                }
            }
        }
    }
}

fn merge_usage(summary: &UsageSummary, extra: &[PurposeUsage]) -> UsageSummary {
    let mut all: Vec<PurposeUsage> = summary.by_purpose.values().cloned().collect();
    for e in extra {
        match all.iter_mut().find(|u| u.purpose == e.purpose) {
            Some(u) => {
                u.calls += e.calls;
                u.prompt_tokens += e.prompt_tokens;
                u.completion_tokens += e.completion_tokens;
                u.millis += e.millis;
            }
            None => all.push(e.clone()),
        }
    }
    UsageSummary::from_usage(&all)
}
