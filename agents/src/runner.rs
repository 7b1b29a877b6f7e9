//! The bus loop of a participant: receive turns, answer each once, repeat the answer when the GM repeats a
//! turn, publish telemetry, leave when the GM announces the end of the run or shutdown is requested.
//!
//! A restarted participant resumes from its own journal (`--state-dir`); when it has none, or it missed
//! turns while it was down, it catches up from the GM's `gm/history/<agent>` before answering.

use crate::error::AgentError;
use crate::gm_presence::{self, GmPresence};
use crate::snapshot::{Snapshot, SnapshotFile};
use crate::Mind;
use bus_schema::process::new_instance_id;
use bus_schema::{
    decode_sample, publish, query_gm, Action, ActionId, AgentState, BusError, Departure, HistoryReply, ParticipantName,
    Role, RunId, RunKeys, StatusReply, StepEvents, Turn, TurnReply,
};
use llm::LlmClient;
use scenario::{Participant, Scenario};
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;
use zenoh::Session;

/// Everything a participant process needs to know.
#[derive(Debug, Clone)]
pub struct AgentConfig {
    /// The run to take part in.
    pub run: RunId,
    /// The scenario (shared with the GM).
    pub scenario: Arc<Scenario>,
    /// Who this process plays.
    pub me: Participant,
    /// The run seed.
    pub seed: u64,
    /// The seed of what the scenario leaves open in the agent (traits, initial values): the run seed, or an
    /// experiment's initialisation seed, so that its trials share one initialisation.
    pub init_seed: u64,
    /// How a human player is asked for actions (only for `kind = "human"`).
    pub human: crate::minds::human::HumanOptions,
    /// Router endpoints.
    pub connect: Vec<String>,
    /// How the session authenticates to a `--secure` router (default: it does not).
    pub security: bus_schema::ClientSecurity,
    /// Where the participant's snapshot is kept, so a restart resumes (none: nothing is saved).
    pub state_dir: Option<std::path::PathBuf>,
    /// How long to wait without a live GM on the bus (none yet, or gone) before leaving (None: for ever).
    pub gm_wait: Option<Duration>,
}

fn zerr(e: impl std::fmt::Display) -> AgentError {
    AgentError::Bus(BusError::Zenoh(e.to_string()))
}

/// Takes part in the run until the GM finishes it or `shutdown` resolves.
pub async fn run(config: AgentConfig, llm: LlmClient, shutdown: impl Future<Output = ()>) -> Result<(), AgentError> {
    let name: ParticipantName = config.me.name.clone();
    let keys = RunKeys::new(config.run.clone());
    let instance = new_instance_id();
    let (phases, mut phase_rx) = crate::phase::PhaseReporter::channel();
    let mut mind = Mind::new(
        config.scenario.clone(),
        &config.me,
        llm.clone(),
        config.seed,
        config.init_seed,
        &config.human,
        phases,
    );

    let mut snapshots = match &config.state_dir {
        Some(dir) => Some(SnapshotFile::open(dir, name.as_str())?),
        None => None,
    };
    let mut answered: Option<Action> = None;
    if let Some(saved) = snapshots.as_ref().and_then(SnapshotFile::last) {
        if saved.answered.as_ref().is_some_and(|a| a.id.run == config.run) {
            mind.restore(&saved.mind);
            answered = saved.answered.clone();
            tracing::info!(
                step = answered.as_ref().map(|a| a.id.step),
                memories = saved.mind.memory.len(),
                "resumed from the snapshot"
            );
        }
    }

    let (session, mut gm_presence) =
        gm_presence::open_within(&config.connect, &config.security, config.gm_wait).await?;
    let turns = session.declare_subscriber(keys.turn(&name)).await.map_err(zerr)?;
    let events = session.declare_subscriber(keys.event()).await.map_err(zerr)?;
    let mut gm_looks = config.gm_wait.map(|wait| {
        let mut looks = tokio::time::interval(GmPresence::look_every(wait));
        looks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        looks
    });
    // Declared last: the GM sends turns once it sees this token, and by then we are subscribed.
    let _token =
        session.liveliness().declare_token(keys.alive(Role::Agent, name.as_str(), &instance)).await.map_err(zerr)?;
    tracing::info!(run = %config.run, agent = %name, %instance, width = config.scenario.d2a.width,
                   initial = ?config.me.initial, "joined the run");

    let state = |step: u32, phase: &str, mind: &Mind| AgentState {
        agent: name.clone(),
        step,
        phase: phase.to_owned(),
        desires: mind.desires(),
        usage: llm.usage(),
    };
    publish(&session, &keys.state(&name), &state(0, AgentState::IDLE, &mind)).await?;

    tokio::pin!(shutdown);
    let leave = |answered: &Option<Action>| Departure {
        agent: name.clone(),
        instance: instance.clone(),
        last_step: answered.as_ref().map_or(0, |a| a.id.step),
    };
    // Whether the last turn read was one the GM had not issued: the next is then confirmed before it is
    // thought about.
    let mut rejected_last = false;
    let outcome = 'run: loop {
        let gm_gives_up_at = gm_presence.gives_up_at(config.gm_wait);
        tokio::select! {
            _ = &mut shutdown => {
                tracing::info!("leaving the party");
                publish(&session, &keys.leave(&name), &leave(&answered)).await?;
                break Ok(());
            }
            _ = gm_presence::next_look(&mut gm_looks) => {
                gm_presence.look(&session, &keys).await;
            }
            _ = gm_presence::until(gm_gives_up_at) => {
                // One last look: a GM that came since the last one keeps us here.
                if gm_presence.look(&session, &keys).await {
                    continue;
                }
                let waited_secs = config.gm_wait.map_or(0, |w| w.as_secs());
                tracing::error!(waited_secs, "no live GM on the bus for the whole wait; leaving");
                // Said anyway, for a GM that is live but out of this process's sight; the error below is
                // what matters, so a failure to say it is not.
                let _ = publish(&session, &keys.leave(&name), &leave(&answered)).await;
                break Err(AgentError::NoGm { waited_secs });
            }
            sample = turns.recv_async() => {
                let sample = sample.map_err(zerr)?;
                let turn: Turn = match decode_sample(&sample) {
                    Ok(t) => t,
                    Err(e) => { tracing::warn!(key = %sample.key_expr(), error = %e, "ignoring an unreadable turn"); continue; }
                };
                if turn.step == 0 || turn.step > turn.total_steps.saturating_add(1) || turn.step_minutes == 0 {
                    tracing::warn!(step = turn.step, total = turn.total_steps, "ignoring a turn whose numbers make no sense");
                    continue;
                }
                if let Some(prev) = &answered {
                    if turn.step == prev.id.step {
                        publish(&session, &keys.act(&name), prev).await?; // the GM missed it: repeat, don't rethink
                        continue;
                    }
                    if turn.step < prev.id.step {
                        tracing::debug!(step = turn.step, "ignoring a stale turn");
                        continue;
                    }
                }
                tracing::debug!(step = turn.step, "turn received");
                // A turn counts only when it is the one the live GM waits on from us: a turn from a stale or
                // buggy process (from the future, or of the GM's step but saying something else) would
                // otherwise be answered, and make the real ones look stale or repeat a forged answer.
                // Asking the GM is a round trip through the router, on every turn's critical path; so a copy
                // of the mind thinks the turn through meanwhile, and is kept only once the GM confirms it (a
                // rejected turn's thinking is dropped there and then). Confirmed before anything else: a
                // turn that needs a catch-up first, a person's, one that does not follow from what this
                // participant knows, and every turn after a rejected one until a turn is confirmed (a forger
                // gets at most one turn thought about, and its model calls, per real turn).
                let known = answered.as_ref().map_or(0, |a| a.id.step);
                let follows = turn.step == known + 1
                    && turn.last_outcome.as_ref().is_none_or(|o| o.step < turn.step && o.agent == name);
                let mut draft = if follows && !rejected_last { mind.draft() } else { None };
                let mut confirmed = draft.is_none();
                if confirmed {
                    if !gm_issued(&session, &keys, &name, &turn).await {
                        tracing::warn!(step = turn.step, closing = turn.closing,
                                       "ignoring a turn the live GM has not issued (it re-sends the real one)");
                        rejected_last = true;
                        continue;
                    }
                    tracing::debug!(step = turn.step, "turn confirmed by the live GM");
                    gm_presence.seen();
                    if turn.step > known + 1 {
                        catch_up(&session, &keys, &name, &mut mind, known, turn.step).await;
                    }
                }
                rejected_last = false;
                // Said once the turn is confirmed: now, or as the GM's answer comes in.
                let thinking = state(turn.step, AgentState::THINKING, &mind);
                if confirmed {
                    publish(&session, &keys.state(&name), &thinking).await?;
                }
                // A phase left unseen from an earlier turn (a dropped copy's) is not this turn's.
                phase_rx.borrow_and_update();
                let before = llm.usage();
                let decision = {
                    let thinker = match draft.as_mut() {
                        Some(copy) => copy,
                        None => &mut mind,
                    };
                    let answer = thinker.answer(&turn);
                    tokio::pin!(answer);
                    let confirmation = gm_issued(&session, &keys, &name, &turn);
                    tokio::pin!(confirmation);
                    // The answer (once thought through) and whether the GM issued the turn, whichever comes
                    // first: a turn thought through before the GM answers (an instant model) waits for it.
                    let mut thought = None;
                    loop {
                        tokio::select! {
                            d = &mut answer, if thought.is_none() => {
                                thought = Some(d);
                                if confirmed {
                                    break;
                                }
                            }
                            issued = &mut confirmation, if !confirmed => {
                                if !issued {
                                    thought = None;
                                    break;
                                }
                                confirmed = true;
                                tracing::debug!(step = turn.step, "turn confirmed by the live GM");
                                gm_presence.seen();
                                publish(&session, &keys.state(&name), &thinking).await?;
                                if thought.is_some() {
                                    break;
                                }
                            }
                            _ = &mut shutdown => {
                                tracing::info!("leaving the party");
                                publish(&session, &keys.leave(&name), &leave(&answered)).await?;
                                break 'run Ok(());
                            }
                            Ok(()) = phase_rx.changed(), if confirmed => {
                                // What the mind is doing now, for progress displays and taps.
                                let phase = format!("{}: {}", AgentState::THINKING, *phase_rx.borrow_and_update());
                                let report = AgentState { agent: name.clone(), step: turn.step, phase, desires: None, usage: llm.usage() };
                                publish(&session, &keys.state(&name), &report).await?;
                            }
                        }
                    }
                    thought
                };
                let decision = match decision {
                    Some(decision) => decision?,
                    // Rejected, while thought or once thought through (or failed): the copy that thought it is
                    // dropped, the mind is as it was, and nothing said it was thinking.
                    _ => {
                        tracing::warn!(step = turn.step, closing = turn.closing,
                                       "dropping the thinking of a turn the live GM has not issued (it re-sends the real one)");
                        rejected_last = true;
                        continue;
                    }
                };
                if let Some(copy) = draft {
                    mind = copy;
                }
                let mut text = decision.text;
                if bus_schema::limits::truncate_chars(&mut text, bus_schema::limits::MAX_ACTION_CHARS) {
                    tracing::warn!(step = turn.step, limit = bus_schema::limits::MAX_ACTION_CHARS, "action truncated to the limit");
                }
                let action = Action {
                    id: ActionId { run: config.run.clone(), agent: name.clone(), step: turn.step },
                    instance: instance.clone(),
                    text,
                    settled: decision.settled,
                    acted_on: decision.acted_on,
                    usage: llm::usage_delta(&before, &llm.usage()),
                    reasoning: decision.reasoning,
                };
                tracing::info!(step = turn.step, action = %action.text, "acting");
                tracing::debug!(step = turn.step, "answer decided");
                if let Some(file) = &mut snapshots {
                    // Saved before sending: an answer the GM may have seen is never forgotten.
                    file.save(&Snapshot { answered: Some(action.clone()), mind: mind.state() })?;
                }
                tracing::debug!(step = turn.step, "answer saved");
                publish(&session, &keys.act(&name), &action).await?;
                publish(&session, &keys.state(&name), &state(turn.step, AgentState::IDLE, &mind)).await?;
                answered = Some(action);
            }
            sample = events.recv_async() => {
                let sample = sample.map_err(zerr)?;
                match decode_sample::<StepEvents>(&sample) {
                    // Only the live GM ends the run: a stray "finished" would make every agent leave early.
                    Ok(ev) if ev.finished => match query_gm::<StatusReply>(&session, &keys, &keys.gm_status(), None).await {
                        Some(status) if status.finished => { tracing::info!("the run is finished"); break Ok(()); }
                        Some(_) => tracing::warn!("ignoring an end of run the live GM does not confirm"),
                        None => tracing::warn!("ignoring an end of run: no live GM confirms it"),
                    },
                    Ok(_) => {}
                    Err(e) => tracing::warn!(error = %e, "ignoring an unreadable event"),
                }
            }
        }
    };
    let _ = session.close().await;
    outcome
}

/// Whether `turn` is, word for word, the turn the live GM sent `name` and is collecting actions for now.
pub async fn gm_issued(session: &Session, keys: &RunKeys, name: &ParticipantName, turn: &Turn) -> bool {
    match query_gm::<TurnReply>(session, keys, &keys.gm_turn(name), None).await {
        Some(reply) => &reply.agent == name && reply.issued.as_ref() == Some(turn),
        None => false,
    }
}

/// Asks the GM for this participant's history, a few times (the GM may itself be restarting). Only a reply
/// of the live GM counts.
pub async fn fetch_history(session: &Session, keys: &RunKeys, name: &ParticipantName) -> Option<HistoryReply> {
    for attempt in 1..=5u32 {
        match query_gm::<HistoryReply>(session, keys, &keys.gm_history(name), None).await {
            Some(h) if &h.agent == name => return Some(h),
            Some(_) => tracing::warn!("the GM answered with another participant's history"),
            None => {}
        }
        tracing::info!(attempt, "no history from the GM yet");
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    None
}

/// Replays the turns between what this process knows (`known`) and the turn it is asked (`now`).
async fn catch_up(session: &Session, keys: &RunKeys, name: &ParticipantName, mind: &mut Mind, known: u32, now: u32) {
    let Some(history) = fetch_history(session, keys, name).await else {
        tracing::warn!(known, now, "missed turns but got no history; answering from what I remember");
        return;
    };
    let missed: Vec<_> = history.entries.iter().filter(|e| e.turn.step > known && e.turn.step < now).collect();
    for e in &missed {
        mind.catch_up(&e.turn, e.action.as_ref());
    }
    tracing::info!(known, now, replayed = missed.len(), "caught up from the GM's history");
}
