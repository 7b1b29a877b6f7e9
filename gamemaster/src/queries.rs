//! The GM's queryables: `gm/status` (where the run stands), `gm/turn/<agent>` (the turn it waits on, so an
//! agent answers only turns it issued), `gm/history/<agent>` (what a restarted agent rebuilds itself from)
//! and `gm/join` (a new NPC process asking to enter the party).

use crate::shared::{lock, SharedRef};
use crate::state::{GmRecord, Phase};
use bus_schema::{
    decode, encode, HistoryReply, InstanceId, JoinReply, JoinRequest, ParticipantName, RunKeys, TurnReply, WireMessage,
    MAX_MESSAGE_BYTES,
};
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{Query, Queryable};

/// A declared queryable of the GM.
pub type Served = Queryable<FifoChannelHandler<Query>>;

/// What a join reply needs besides the state.
#[derive(Debug, Clone)]
pub struct JoinInfo {
    /// The scenario file's text.
    pub scenario_toml: String,
    /// The run seed.
    pub seed: u64,
}

/// Answers `gm/status` on `queryable` until the session closes.
pub async fn serve_status(queryable: Served, keys: RunKeys, shared: SharedRef) {
    let key = keys.gm_status();
    while let Ok(query) = queryable.recv_async().await {
        let reply = encode(&lock(&shared).status());
        if let Err(e) = query.reply(&key, reply).encoding(bus_schema::StatusReply::encoding()).await {
            tracing::warn!(error = %e, "status reply failed");
        }
    }
}

/// Answers `gm/turn/<agent>` on `queryable` until the session closes.
pub async fn serve_turn(queryable: Served, shared: SharedRef) {
    serve_per_agent(queryable, shared, "turn", |s, agent| TurnReply {
        issued: s.state.issued_turn(&agent),
        agent,
        gm: s.gm.clone(),
    })
    .await
}

/// Answers `gm/history/<agent>` on `queryable` until the session closes.
pub async fn serve_history(queryable: Served, shared: SharedRef) {
    serve_per_agent(queryable, shared, "history", |s, agent| HistoryReply {
        entries: s.state.history(&agent),
        last_state: s.last_state.get(&agent).cloned(),
        agent,
        gm: s.gm.clone(),
    })
    .await
}

/// Answers a queryable whose key ends in a participant's name with `reply` (made under the shared state's
/// lock), refusing an invalid name and a reply over the message limit, each with a log line naming `what`.
async fn serve_per_agent<R: WireMessage>(
    queryable: Served,
    shared: SharedRef,
    what: &str,
    reply: impl Fn(&crate::shared::Shared, ParticipantName) -> R,
) {
    while let Ok(query) = queryable.recv_async().await {
        let asked = query.key_expr().to_string();
        let Some(agent) = RunKeys::last_chunk(&asked) else {
            tracing::warn!(key = %asked, what, "asked for an invalid participant name");
            continue;
        };
        let answer = reply(&lock(&shared), agent.clone()); // the lock is let go before encoding
        let bytes = encode(&answer);
        if bytes.len() > MAX_MESSAGE_BYTES {
            tracing::error!(%agent, what, size = bytes.len(), "reply too large for one message; not sent");
            continue;
        }
        if let Err(e) = query.reply(&asked, bytes).encoding(R::encoding()).await {
            tracing::warn!(what, error = %e, "reply failed");
        }
    }
}

/// Answers `gm/join` on `queryable`: admits a new NPC (or a returning one) from the next step on, journaled
/// before it is told so.
pub async fn serve_join(queryable: Served, keys: RunKeys, shared: SharedRef, info: JoinInfo) {
    let key = keys.gm_join();
    while let Ok(query) = queryable.recv_async().await {
        let request = query.payload().map(|p| p.to_bytes().to_vec()).unwrap_or_default();
        let reply = match decode::<JoinRequest>(&request) {
            Ok(request) => admit(&shared, &request, &info),
            Err(e) => {
                tracing::warn!(error = %e, "ignoring an unreadable join request");
                refuse(format!("unreadable join request: {e}"), &info, &lock(&shared).gm)
            }
        };
        if let Err(e) = query.reply(&key, encode(&reply)).encoding(JoinReply::encoding()).await {
            tracing::warn!(error = %e, "join reply failed");
        }
    }
}

fn refuse(reason: String, info: &JoinInfo, gm: &InstanceId) -> JoinReply {
    JoinReply { accepted: false, reason, first_step: 0, scenario_toml: String::new(), seed: info.seed, gm: gm.clone() }
}

fn admit(shared: &SharedRef, request: &JoinRequest, info: &JoinInfo) -> JoinReply {
    let mut s = lock(shared);
    let name: &ParticipantName = &request.name;
    let step = s.state.current_step();
    let total = s.state.total_steps();
    let gm = s.gm.clone();
    let accept = |first_step| JoinReply {
        accepted: true,
        reason: String::new(),
        first_step,
        scenario_toml: info.scenario_toml.clone(),
        seed: info.seed,
        gm: gm.clone(),
    };
    if s.state.phase() == Phase::Done || step >= total {
        return refuse(format!("run is in its last step ({step} of {total}); nothing left to join"), info, &gm);
    }
    if s.state.is_member(name) {
        if s.state.joined_profile(name).is_some() {
            // The same NPC again (its process was restarted): it keeps its place.
            let first = s.state.history(name).first().map_or(step + 1, |e| e.turn.step);
            tracing::info!(%name, first, "a joined NPC came back");
            return accept(first);
        }
        return refuse(format!("{name} is already on the roster; pick another name"), info, &gm);
    }
    if let Some(problem) = bus_schema::limits::join_problem(request) {
        tracing::warn!(%name, %problem, "refusing an oversized join request");
        return refuse(format!("the join request is over the limits: {problem}"), info, &gm);
    }
    // Names are unique ignoring case: "alice" beside "Alice" would confuse every reader of the trace and
    // every prompt that names her.
    if let Some(taken) = s.state.name_taken_ignoring_case(name) {
        tracing::warn!(%name, %taken, "refusing a join whose name differs from a member's only in case");
        return refuse(format!("{name} differs from {taken} only in case; pick another name"), info, &gm);
    }
    let first_step = step + 1;
    let record = GmRecord::Joined { name: name.clone(), profile: Some(request.profile.clone()), first_step };
    match s.commit(record) {
        Ok(()) => {
            tracing::info!(%name, first_step, "a new participant joins");
            accept(first_step)
        }
        Err(e) => {
            tracing::error!(%name, error = %e, "could not journal a join");
            refuse(format!("the GM could not record the join: {e}"), info, &gm)
        }
    }
}
