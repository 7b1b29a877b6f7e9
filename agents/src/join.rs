//! Entering a running party as a new process: an NPC defined only by its own file asks the GM (`gm/join`)
//! and receives the scenario and the first step it takes part in.

use crate::error::AgentError;
use bus_schema::process::new_instance_id;
use bus_schema::{encode, query_gm, ClientSecurity, JoinReply, JoinRequest, NpcProfile, RunId, RunKeys};
use scenario::{AgentKind, Participant, Scenario};
use std::time::Duration;

/// What the GM granted.
#[derive(Debug, Clone)]
pub struct Admission {
    /// The run's scenario, as the GM has it.
    pub scenario: Scenario,
    /// The run seed.
    pub seed: u64,
    /// The first step the newcomer takes part in.
    pub first_step: u32,
}

/// Asks the GM of `run` to admit `npc`, waiting for a GM to answer up to `gm_wait` (None: as long as it
/// takes); a refusal is an error that says why.
pub async fn enter(
    connect: &[String],
    security: &ClientSecurity,
    run: &RunId,
    npc: &Participant,
    gm_wait: Option<Duration>,
) -> Result<Admission, AgentError> {
    if npc.kind != AgentKind::Npc {
        return Err(AgentError::Config(format!("{}: only NPCs (kind = \"npc\") can join a running party", npc.name)));
    }
    let (session, since_start) = crate::gm_presence::open_within(connect, security, gm_wait).await?;
    let keys = RunKeys::new(run.clone());
    let request = JoinRequest {
        name: npc.name.clone(),
        instance: new_instance_id(),
        profile: NpcProfile { goal: npc.goal.clone(), profile: npc.profile.clone(), backstory: npc.backstory.clone() },
    };
    let gives_up_at = since_start.gives_up_at(gm_wait);
    let reply = loop {
        match ask(&session, &keys, &request).await {
            Some(reply) => break reply,
            None if gives_up_at.is_some_and(|at| std::time::Instant::now() >= at) => {
                let waited_secs = gm_wait.map_or(0, |w| w.as_secs());
                // A live GM whose replies never read is another fault than no GM at all: say which.
                let gm_live = crate::gm_presence::GmPresence::new().look(&session, &keys).await;
                let _ = session.close().await;
                return Err(if gm_live {
                    AgentError::JoinUnanswered { waited_secs }
                } else {
                    AgentError::NoGm { waited_secs }
                });
            }
            None => {
                tracing::info!(%run, "waiting for the GM to answer the join request");
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    };
    let _ = session.close().await;
    if !reply.accepted {
        return Err(AgentError::JoinRefused(reply.reason));
    }
    let scenario = scenario::parse(&reply.scenario_toml)
        .map_err(|e| AgentError::Config(format!("the scenario the GM sent does not load: {e}")))?
        .furnished(reply.seed);
    tracing::info!(%run, first_step = reply.first_step, "admitted to the party");
    Ok(Admission { scenario, seed: reply.seed, first_step: reply.first_step })
}

/// Only a reply of the live GM counts: a stale process answering `gm/join` cannot admit or refuse anyone.
async fn ask(session: &zenoh::Session, keys: &RunKeys, request: &JoinRequest) -> Option<JoinReply> {
    query_gm::<JoinReply>(session, keys, &keys.gm_join(), Some(encode(request))).await
}
