//! The simultaneous-move turn protocol, driven from the journaled run state.
//!
//! For each step the GM sends every roster member its turn, re-sending until that member's action is in
//! (and at once when a member's liveliness token appears, e.g. after a restart). A member whose token goes
//! away gets a grace period to come back; after it, the member is marked absent for that step and the run
//! goes on. The collected actions are journaled, resolved in parallel, the resolution journaled, and the
//! events published. A restarted GM replays its journal and carries on with the pending phase: the same
//! turns again, or the resolution of actions it had already collected.

use crate::error::GmError;
use crate::initiative;
use crate::queries::{serve_history, serve_join, serve_status, serve_turn, JoinInfo};
use crate::resolve::{resolve, Situation, StepAction, StepContext, Window};
use crate::shared::{lock, Shared, SharedRef};
use crate::state::{GmRecord, Phase, RunState};
use crate::trace::TraceWriter;
use crate::world::WorldNote;
use bus_schema::process::new_instance_id;
use bus_schema::{
    decode_sample, open_client_secure, publish, Action, AgentState, Departure, EventEntry, InstanceId, Outcome,
    ParticipantName, Role, RunId, RunKeys, StepEvents, Turn,
};
use futures::future::try_join_all;
use journal::Journal;
use llm::LlmClient;
use scenario::Scenario;
use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::time::Instant;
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
    /// The scenario file's text, handed to NPCs that join from another host.
    pub scenario_toml: String,
    /// The run seed, handed to joining NPCs.
    pub seed: u64,
    /// Steps to simulate.
    pub steps: u32,
    /// Router endpoints.
    pub connect: Vec<String>,
    /// How the session authenticates to a `--secure` router (default: it does not).
    pub security: bus_schema::ClientSecurity,
    /// Where the run's files go (`trace.jsonl`, `gm.journal`).
    pub run_dir: PathBuf,
    /// How often a turn is re-sent to a member whose action is not in yet.
    pub resend_every: Duration,
    /// How long a member that went away may take to come back before it is marked absent for the step.
    pub grace: Duration,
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

/// Longest the GM stays on the bus after the end of the run, confirming it to participants that ask.
const LINGER: Duration = Duration::from_secs(10);

struct Gm {
    config: GmConfig,
    llm: LlmClient,
    session: Session,
    keys: RunKeys,
    shared: SharedRef,
    actions: Sub,
    alive: Sub,
    leaves: Sub,
    trace: TraceWriter,
    /// When each member's last token went away (cleared when one comes back).
    gone_since: BTreeMap<ParticipantName, Instant>,
    /// Since when this GM has had no router (None while it has one): meanwhile every token looks gone, so
    /// nobody is marked absent until the link is back and each has had a grace period after it.
    offline_since: Option<Instant>,
    /// The members' incarnations whose tokens were there as this GM started: the first turns it sends
    /// reach them, so their tokens showing through the liveliness history send no second copy.
    first_turn_covers: BTreeSet<(ParticipantName, InstanceId)>,
}

/// How often a GM without a router checks whether the link is back (zenoh reconnects by itself).
const OFFLINE_POLL: Duration = Duration::from_millis(200);

/// The journal file of a run directory.
pub fn journal_path(run_dir: &std::path::Path) -> PathBuf {
    run_dir.join("gm.journal")
}

/// Runs the party to the end (or until `shutdown`), resuming from the run directory's journal if there is one.
pub async fn run(config: GmConfig, llm: LlmClient, shutdown: impl Future<Output = ()>) -> Result<RunSummary, GmError> {
    let (journal, records, recovery) = Journal::<GmRecord>::open(journal_path(&config.run_dir))?;
    let mut state = RunState::new(config.run.clone(), config.scenario.clone());
    for record in &records {
        state.apply(record).map_err(|e| GmError::Journal(e.to_string()))?;
    }
    let recovered = !records.is_empty();
    let scenario_sha256 = scenario::text_sha256(&config.scenario_toml);
    if recovered {
        // A resume must be the same run: another seed, scenario or length would mix two runs in one trace.
        if state.total_steps() != config.steps {
            return Err(GmError::Journal(format!(
                "the journal is of a {}-step run, but --steps is {}",
                state.total_steps(),
                config.steps
            )));
        }
        match state.started_with() {
            Some((seed, _)) if seed != config.seed => {
                return Err(GmError::Journal(format!(
                    "the journal is of a run with seed {seed}, but --seed is {}",
                    config.seed
                )))
            }
            Some((_, hash)) if hash != scenario_sha256 => {
                return Err(GmError::Journal(format!(
                    "the journal is of a run of another scenario (sha256 {hash}, this one is {scenario_sha256})"
                )))
            }
            Some(_) => {}
            None => return Err(GmError::Journal("the journal does not start with the run's start record".into())),
        }
    }
    let trace = TraceWriter::open(&config.run_dir, state.trace())?;
    state.mark_trace_written();
    let gm_instance = new_instance_id();
    let shared = Shared::new(state, journal, gm_instance.clone());
    if recovered {
        tracing::info!(records = records.len(), cut_bytes = recovery.cut_bytes, phase = ?lock(&shared).state.phase(),
                       "recovered from the journal");
    } else {
        lock(&shared).commit(GmRecord::Started {
            run: config.run.clone(),
            steps: config.steps,
            seed: config.seed,
            scenario_sha256,
        })?;
    }

    let session = open_client_secure(&config.connect, &config.security).await?;
    let keys = RunKeys::new(config.run.clone());
    let actions = session.declare_subscriber(keys.act_all()).await.map_err(GmError::zenoh)?;
    let leaves = session.declare_subscriber(keys.leave_all()).await.map_err(GmError::zenoh)?;
    // The members already there, whom the first turns will reach: their tokens, arriving again through the
    // subscriber's history, are then no reason to send a turn twice. Asked before the subscriber is
    // declared: once it is, zenoh answers a liveliness query from what the subscriber has received so far,
    // which is nothing yet. Only remembered, never taken for presence: a token gone before the subscriber
    // is declared brings no Delete.
    let present = session.liveliness().get(keys.alive_role(Role::Agent)).await.map_err(GmError::zenoh)?;
    let mut first_turn_covers = BTreeSet::new();
    while let Ok(reply) = present.recv_async().await {
        if let Some((_, Role::Agent, name, instance)) =
            reply.result().ok().and_then(|sample| RunKeys::parse_alive(sample.key_expr().as_str()))
        {
            first_turn_covers.insert((name, instance));
        }
    }
    let alive = session
        .liveliness()
        .declare_subscriber(keys.alive_role(Role::Agent))
        .history(true)
        .await
        .map_err(GmError::zenoh)?;
    let states = session.declare_subscriber(keys.state_all()).await.map_err(GmError::zenoh)?;
    let info = JoinInfo { scenario_toml: config.scenario_toml.clone(), seed: config.seed };
    // Declared before the liveliness token: a GM whose token is visible answers its queryables.
    let status_q = session.declare_queryable(keys.gm_status()).await.map_err(GmError::zenoh)?;
    let turn_q = session.declare_queryable(keys.gm_turn_all()).await.map_err(GmError::zenoh)?;
    let history_q = session.declare_queryable(keys.gm_history_all()).await.map_err(GmError::zenoh)?;
    let join_q = session.declare_queryable(keys.gm_join()).await.map_err(GmError::zenoh)?;
    let tasks = [
        tokio::spawn(serve_status(status_q, keys.clone(), shared.clone())),
        tokio::spawn(serve_turn(turn_q, shared.clone())),
        tokio::spawn(serve_history(history_q, shared.clone())),
        tokio::spawn(serve_join(join_q, keys.clone(), shared.clone(), info)),
        tokio::spawn(keep_states(states, shared.clone())),
    ];
    let _token =
        session.liveliness().declare_token(keys.alive(Role::Gm, "gm", &gm_instance)).await.map_err(GmError::zenoh)?;
    tracing::info!(run = %config.run, steps = config.steps, llm = %llm.backend_id(), recovered, "game master up");

    let mut gm = Gm {
        config,
        llm,
        session: session.clone(),
        keys,
        shared,
        actions,
        alive,
        leaves,
        trace,
        gone_since: BTreeMap::new(),
        offline_since: None,
        first_turn_covers,
    };
    let result = tokio::select! {
        r = gm.drive(recovered) => r,
        _ = shutdown => {
            tracing::warn!("interrupted; the journal holds every completed phase and the run can be resumed");
            Err(GmError::Interrupted)
        }
    };
    tasks.iter().for_each(|t| t.abort());
    let _ = session.close().await;
    result
}

/// Keeps each participant's last telemetry, for `gm/history` and for holding back re-sent turns.
async fn keep_states(states: Sub, shared: SharedRef) {
    while let Ok(sample) = states.recv_async().await {
        match decode_sample::<AgentState>(&sample) {
            // Only a participant's own key speaks for it (a "thinking" report holds back re-sent turns).
            Ok(s) if RunKeys::last_chunk(sample.key_expr().as_str()).as_ref() == Some(&s.agent) => {
                match bus_schema::limits::state_problem(&s) {
                    None => {
                        lock(&shared).last_state.insert(s.agent.clone(), s);
                    }
                    Some(problem) => tracing::warn!(agent = %s.agent, %problem, "ignoring unsound telemetry"),
                }
            }
            Ok(s) => {
                tracing::warn!(key = %sample.key_expr(), agent = %s.agent, "ignoring telemetry sent under another's key")
            }
            Err(e) => tracing::debug!(error = %e, "ignoring unreadable telemetry"),
        }
    }
}

impl Gm {
    fn window(&self, step: u32) -> Window {
        let minutes = self.config.scenario.step_minutes;
        let start = self.config.scenario.start.plus((step - 1) * minutes);
        Window { step, start: start.label(), end: start.plus(minutes).label(), minutes }
    }

    async fn drive(&mut self, recovered: bool) -> Result<RunSummary, GmError> {
        let total = self.config.steps;
        let phase = lock(&self.shared).state.phase();
        if let (true, Phase::Collect(s) | Phase::Resolve(s)) = (recovered, phase) {
            // The events of the last resolved step may not have gone out before the crash.
            if s > 1 {
                self.publish_events((s - 1).min(total), false).await?;
            }
        }
        loop {
            let phase = lock(&self.shared).state.phase();
            match phase {
                Phase::Collect(step) => {
                    if step > total {
                        tracing::info!("closing turn: agents settle the last outcome");
                    } else {
                        tracing::info!(step, start = %self.window(step).start, "step begins");
                    }
                    let turns = lock(&self.shared).state.turns(step);
                    let (actions, absent) = self.collect(step, &turns).await?;
                    // The history has long come through by now; what is left of the start-up's view is stale.
                    self.first_turn_covers.clear();
                    tracing::debug!(step, "every action collected");
                    let new_records = {
                        let mut s = lock(&self.shared);
                        s.commit(GmRecord::Collected { step, actions, absent })?;
                        s.state.take_new_trace()
                    };
                    tracing::debug!(step, "collection journaled");
                    self.trace.append(&new_records)?;
                    tracing::debug!(step, "trace written");
                }
                Phase::Resolve(step) => {
                    let (outcomes, notes) = self.resolve_step(step).await?;
                    tracing::debug!(step, "step's actions resolved");
                    lock(&self.shared).commit(GmRecord::Resolved { step, outcomes, notes })?;
                    tracing::debug!(step, "resolution journaled");
                    self.publish_events(step, false).await?;
                    tracing::info!(step, "step resolved");
                }
                Phase::Done => break,
            }
        }
        // The end goes out first: the GM's status says "finished" from the journal's last record on, and a
        // tap that asks then waits for this event.
        self.publish_events(total, true).await?;
        self.trace.finish()?;
        tracing::info!(trace = %self.trace.path().display(), "run finished");
        self.linger().await;
        Ok(RunSummary { trace: self.trace.path().to_owned(), steps: total })
    }

    /// Resolves a step's actions in an initiative order drawn from (seed, step) (see [`crate::initiative`]):
    /// actions that touch each other one after another, each seeing the outcomes before it, so they get
    /// outcomes that agree; groups that do not touch at the same time. A restarted GM draws the same order.
    async fn resolve_step(&self, step: u32) -> Result<(Vec<Outcome>, Vec<WorldNote>), GmError> {
        let (actions, roster, world) = {
            let s = lock(&self.shared);
            (s.state.actions(step), s.state.roster_at(step), s.state.world().clone())
        };
        let window = self.window(step);
        let everyone: Vec<StepAction> =
            actions.iter().map(|a| StepAction { agent: a.id.agent.to_string(), text: a.text.clone() }).collect();
        let order = initiative::order(actions, self.config.seed, step);
        let context =
            StepContext { scenario: &self.config.scenario, roster: &roster, window: &window, everyone: &everyone };
        let (context, world, roster, order) = (&context, &world, &roster, &order);
        let resolved = try_join_all(initiative::groups(order).into_iter().map(|group| async move {
            let mut done: Vec<(usize, Outcome, WorldNote)> = Vec::new();
            for i in group {
                let a = &order[i];
                let settled = done.iter().map(|(_, o, _)| o.clone()).collect();
                let situation = Situation { world: world.view(&a.id.agent, &a.text, roster), settled };
                let (outcome, note) = resolve(&self.llm, context, &situation, &a.id.agent, &a.text).await?;
                done.push((i, outcome, note));
            }
            Ok::<_, GmError>(done)
        }))
        .await?;
        let mut all: Vec<(usize, Outcome, WorldNote)> = resolved.into_iter().flatten().collect();
        all.sort_by_key(|(i, _, _)| *i);
        Ok(all.into_iter().map(|(_, o, n)| (o, n)).unzip())
    }

    async fn publish_events(&self, step: u32, finished: bool) -> Result<(), GmError> {
        let (outcomes, absent) = {
            let s = lock(&self.shared);
            (s.state.outcomes(step), s.state.absent(step))
        };
        let window = self.window(step.max(1));
        let mut entries: Vec<EventEntry> = outcomes
            .into_iter()
            .map(|o| EventEntry { agent: o.agent, action: o.action, outcome: o.text, failed: o.failed, absent: false })
            .collect();
        entries.extend(absent.into_iter().map(|n| EventEntry {
            outcome: format!("{n} was away."),
            agent: n,
            action: String::new(),
            failed: false,
            absent: true,
        }));
        let events = StepEvents {
            step,
            total_steps: self.config.steps,
            start: window.start,
            end: window.end,
            entries,
            finished,
        };
        Ok(publish(&self.session, &self.keys.event(), &events).await?)
    }

    /// After the end of the run, keeps answering `gm/status` (finished) until every participant's token is
    /// gone, for at most [`LINGER`]: a participant believes an end of run only when the live GM confirms it.
    async fn linger(&mut self) {
        let until = Instant::now() + LINGER;
        // A GM restarted after the end waits for those there as it started too, their tokens perhaps not
        // yet through the history (a stale one costs at most the LINGER).
        {
            let mut s = lock(&self.shared);
            for (name, instance) in &self.first_turn_covers {
                s.alive.entry(name.clone()).or_default().insert(instance.clone());
            }
        }
        while lock(&self.shared).alive.values().any(|set| !set.is_empty()) {
            let Ok(Ok(sample)) = tokio::time::timeout_at(until, self.alive.recv_async()).await else { break };
            if let Some((_, _, name, instance)) = RunKeys::parse_alive(sample.key_expr().as_str()) {
                let mut s = lock(&self.shared);
                let set = s.alive.entry(name).or_default();
                if sample.kind() == SampleKind::Put {
                    set.insert(instance);
                } else {
                    set.remove(&instance);
                }
            }
        }
    }

    /// Takes in one liveliness change of a member: its presence, a turn at once for a member that is back
    /// and `awaited` (it may have missed the last one), the start of its grace period when its last token
    /// went away, and its return to the roster when it had left.
    async fn on_alive(
        &mut self,
        sample: &Sample,
        step: u32,
        turns: &BTreeMap<ParticipantName, Turn>,
        awaited: impl Fn(&ParticipantName) -> bool,
    ) -> Result<(), GmError> {
        let Some((_, _, name, instance)) = RunKeys::parse_alive(sample.key_expr().as_str()) else { return Ok(()) };
        let present = sample.kind() == SampleKind::Put;
        // A token the start-up query found is no news to the first turns (see `first_turn_covers`).
        let covered = self.first_turn_covers.remove(&(name.clone(), instance.clone()));
        let (rejoin, new_incarnation) = {
            let mut s = lock(&self.shared);
            let set = s.alive.entry(name.clone()).or_default();
            let new_incarnation = if present {
                set.insert(instance.clone())
            } else {
                set.remove(&instance);
                false
            };
            if present {
                s.incarnations.insert((name.clone(), instance.clone()));
            }
            let known =
                s.state.joined_profile(&name).is_some() || self.config.scenario.participant(name.as_str()).is_some();
            (present && known && !s.state.is_member(&name), new_incarnation)
        };
        if present {
            if new_incarnation {
                tracing::info!(%name, %instance, "member present");
            }
            self.gone_since.remove(&name);
            if new_incarnation && !covered && awaited(&name) {
                if let Some(turn) = turns.get(&name) {
                    publish(&self.session, &self.keys.turn(&name), turn).await?;
                }
            }
        } else if !lock(&self.shared).is_alive(&name) {
            tracing::warn!(%name, %instance, grace_ms = self.config.grace.as_millis() as u64, "member went away");
            self.gone_since.insert(name.clone(), Instant::now());
        }
        if rejoin {
            tracing::info!(%name, first_step = step + 1, "a participant that had left is back");
            lock(&self.shared).commit(GmRecord::Joined { name, profile: None, first_step: step + 1 })?;
        }
        Ok(())
    }

    /// Notes whether this GM's session has a router. Returns when the link came back after a loss (None
    /// otherwise): a GM cut off from the router sees every member's token go, and must not take that for
    /// everyone leaving.
    async fn watch_router(&mut self) -> Option<Instant> {
        let connected = self.session.info().routers_zid().await.next().is_some();
        match (connected, self.offline_since) {
            (false, None) => {
                tracing::warn!("lost the router: nobody is marked absent until the link is back");
                self.offline_since = Some(Instant::now());
                None
            }
            (true, Some(since)) => {
                let back = Instant::now();
                tracing::info!(offline_ms = (back - since).as_millis() as u64, "the router is back");
                self.offline_since = None;
                Some(back)
            }
            _ => None,
        }
    }

    /// When a member still missing must be given up on for this step (None: wait for it).
    fn deadline(&self, s: &Shared, name: &ParticipantName, step: u32, started: Instant) -> Option<Instant> {
        if s.is_alive(name) {
            return None;
        }
        if let Some(since) = self.gone_since.get(name) {
            return Some(*since + self.config.grace);
        }
        // There as this GM started, its token not yet through the subscriber's history (which zenoh sends
        // after the subscriber is declared): a grace period, not absence at once.
        if self.first_turn_covers.iter().any(|(n, _)| n == name) {
            return Some(started + self.config.grace);
        }
        if step > 1 && s.state.absent(step - 1).contains(name) {
            return Some(started); // still away: no second grace period
        }
        // A newcomer admitted through gm/join announced itself: if it never shows up, it gets the grace
        // period like anyone who went away (otherwise the party would wait for it forever).
        if s.state.joined_profile(name).is_some() {
            return Some(started + self.config.grace);
        }
        // Never seen and never acted: still starting up (a first model download can take minutes).
        (s.state.took_part(name) || s.was_seen(name)).then_some(started + self.config.grace)
    }

    /// Collects one action per roster member for `step`, re-sending turns until each is in, the member is
    /// marked absent, or it leaves.
    async fn collect(
        &mut self,
        step: u32,
        turns: &BTreeMap<ParticipantName, Turn>,
    ) -> Result<(Vec<Action>, Vec<ParticipantName>), GmError> {
        let mut got: BTreeMap<ParticipantName, Action> = BTreeMap::new();
        let mut absent: BTreeSet<ParticipantName> = BTreeSet::new();
        lock(&self.shared).acted.clear();
        let mut started = Instant::now();
        // The turns go out at once, then again every `resend_every` to whoever has not answered. (Not the
        // interval's own first tick: a due timer still waits for the timer's next millisecond.)
        let mut send_now = true;
        let mut resend =
            tokio::time::interval_at(tokio::time::Instant::now() + self.config.resend_every, self.config.resend_every);
        loop {
            // Comings and goings queued while the GM was busy (a long resolution, a burst of samples) are
            // read before anyone is judged absent: a member that is back must not be marked away.
            while let Ok(Some(sample)) = self.alive.try_recv() {
                let awaited =
                    |n: &ParticipantName| turns.contains_key(n) && !got.contains_key(n) && !absent.contains(n);
                self.on_alive(&sample, step, turns, awaited).await?;
            }
            if let Some(back) = self.watch_router().await {
                // Nobody could be seen while the link was down: everyone gets a grace period from now.
                for since in self.gone_since.values_mut() {
                    *since = (*since).max(back);
                }
                started = started.max(back);
            }
            let offline = self.offline_since.is_some();
            let (pending, next_deadline) = {
                let s = lock(&self.shared);
                let pending: Vec<ParticipantName> = turns
                    .keys()
                    .filter(|n| !got.contains_key(*n) && !absent.contains(*n) && s.state.is_member(n))
                    .cloned()
                    .collect();
                let mut next: Option<Instant> = None;
                let now = Instant::now();
                for n in pending.iter().filter(|_| !offline) {
                    if let Some(d) = self.deadline(&s, n, step, started) {
                        if d <= now {
                            tracing::warn!(agent = %n, step, grace_ms = self.config.grace.as_millis() as u64,
                                           "down past the grace period: absent for this step");
                            absent.insert(n.clone());
                        } else {
                            next = Some(next.map_or(d, |x: Instant| x.min(d)));
                        }
                    }
                }
                if offline {
                    next = Some(now + OFFLINE_POLL);
                }
                (pending.into_iter().filter(|n| !absent.contains(n)).collect::<Vec<_>>(), next)
            };
            if pending.is_empty() {
                let mut actions: Vec<Action> = got.into_values().collect();
                actions.sort_by(|a, b| a.id.agent.cmp(&b.id.agent));
                return Ok((actions, absent.into_iter().collect()));
            }
            let grace_timer = async {
                match next_deadline {
                    Some(d) => tokio::time::sleep_until(d).await,
                    None => std::future::pending().await,
                }
            };
            let sending = async {
                if !send_now {
                    resend.tick().await;
                }
            };
            tokio::select! {
                () = sending => {
                    send_now = false;
                    // Not to a member that said it is working on this turn (a model may take minutes): a
                    // restarted member says "idle" first, and its new liveliness token gets the turn at once.
                    let lost: Vec<&ParticipantName> = {
                        let s = lock(&self.shared);
                        pending.iter().filter(|n| !s.last_state.get(*n).is_some_and(|st| st.is_working_on(step))).collect()
                    };
                    for name in &lost {
                        publish(&self.session, &self.keys.turn(name), &turns[*name]).await?;
                    }
                    if !lost.is_empty() {
                        tracing::debug!(step, to = lost.len(), "turns sent");
                    }
                }
                _ = grace_timer => {}
                sample = self.actions.recv_async() => {
                    let sample = sample.map_err(GmError::zenoh)?;
                    let mut action: Action = match decode_sample(&sample) {
                        Ok(a) => a,
                        Err(e) => { tracing::warn!(key = %sample.key_expr(), error = %e, "ignoring an unreadable action"); continue; }
                    };
                    let sender = RunKeys::last_chunk(sample.key_expr().as_str());
                    if action.id.run != self.config.run || sender.as_ref() != Some(&action.id.agent) {
                        tracing::warn!(key = %sample.key_expr(), id = ?action.id, "ignoring an action that does not belong here");
                        continue;
                    }
                    if action.id.step != step || !pending.contains(&action.id.agent) {
                        tracing::debug!(id = ?action.id, "ignoring an action not awaited (a re-send or another step)");
                        continue; // a re-sent action is a no-op
                    }
                    // Within the limits before it is journaled: an oversized text would overflow the
                    // resolution prompt, a NaN desire the trace, and either would repeat on every replay.
                    let notes = bus_schema::limits::contain_action(&mut action);
                    if !notes.is_empty() {
                        tracing::warn!(agent = %action.id.agent, step, notes = ?notes, "action contained: {}", notes.join("; "));
                    }
                    lock(&self.shared).acted.insert(action.id.agent.clone());
                    got.insert(action.id.agent.clone(), action);
                }
                sample = self.alive.recv_async() => {
                    let sample = sample.map_err(GmError::zenoh)?;
                    self.on_alive(&sample, step, turns, |n| pending.contains(n)).await?;
                }
                sample = self.leaves.recv_async() => {
                    let sample = sample.map_err(GmError::zenoh)?;
                    let departure: Departure = match decode_sample(&sample) {
                        Ok(d) => d,
                        Err(e) => { tracing::warn!(error = %e, "ignoring an unreadable departure"); continue; }
                    };
                    if RunKeys::last_chunk(sample.key_expr().as_str()).as_ref() != Some(&departure.agent) {
                        tracing::warn!(key = %sample.key_expr(), agent = %departure.agent,
                                       "ignoring a departure sent under another's key");
                        continue;
                    }
                    let mut s = lock(&self.shared);
                    // Only an incarnation the GM has seen can leave, and only while no newer one runs: a forged
                    // departure, or an old incarnation's while a new one is up, is ignored.
                    let incarnation = (departure.agent.clone(), departure.instance.clone());
                    // Seen through the subscriber, or found there as this GM started.
                    let known = s.incarnations.contains(&incarnation) || self.first_turn_covers.contains(&incarnation);
                    let newer = s.alive.get(&departure.agent).is_some_and(|set| set.iter().any(|i| i != &departure.instance));
                    if !s.state.is_member(&departure.agent) || !known || newer {
                        tracing::warn!(agent = %departure.agent, instance = %departure.instance,
                                       "ignoring a departure from an incarnation that is not live");
                        continue;
                    }
                    let from_step = if got.contains_key(&departure.agent) { step + 1 } else { step };
                    tracing::info!(agent = %departure.agent, from_step, "a participant left the party");
                    s.commit(GmRecord::Left { name: departure.agent.clone(), from_step })?;
                }
            }
        }
    }
}
