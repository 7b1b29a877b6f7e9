//! The GM re-sends a pending turn only to a member that has not said it is working on it: a model that takes
//! minutes per step must not fill the bus (and every tap) with copies of the same turn and action; and a
//! member already there when the GM starts is not sent its first turn twice (once for the start, once more
//! when its token arrives through the liveliness history).

use bus_schema::{decode_sample, AgentState, RunKeys, StepEvents, Turn};
use std::collections::BTreeMap;
use std::time::Duration;
use test_support::party::{HandMadeParty, OUTDOOR, STALL};
use test_support::procs::{within, within_while};
use test_support::scripted_llm::ScriptedLlm;

#[tokio::test(flavor = "multi_thread")]
async fn a_member_thinking_about_its_turn_is_not_sent_it_again() {
    // Every answer takes 100 ms: Alice thinks for seconds per step, the GM's re-send period is 100 ms.
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(100));
    let party = HandMadeParty::start("quiet", OUTDOOR, llm.url(), 5);
    let session = party.session().await;
    let keys = party.keys();
    // One subscriber for both kinds, so they arrive in the order the router forwards them.
    let everything = session.declare_subscriber(keys.all()).await.unwrap();
    let mut gm = party.gm("gm", 2, &["--resend-ms", "100"]);
    let _agents: Vec<_> = ["Alice", "Bob", "Charlie"].iter().map(|n| party.agent(n, n, &[])).collect();

    // Per (agent, step): turns seen in all, and turns seen after the agent said it was thinking about it.
    let mut turns: BTreeMap<(String, u32), (usize, usize)> = BTreeMap::new();
    let mut thinking: BTreeMap<String, u32> = BTreeMap::new();
    // Every (agent, step) a "thinking" report was seen for: without them the check below would hold vacuously.
    let mut thought: std::collections::BTreeSet<(String, u32)> = std::collections::BTreeSet::new();
    within_while(STALL, "the end of the run", &mut gm, &party.log("gm"), async {
        while let Ok(sample) = everything.recv_async().await {
            // d2a/<run>/<kind>/<agent>
            let key = sample.key_expr().as_str().to_owned();
            match key.split('/').nth(2) {
                Some("turn") => {
                    let agent = RunKeys::last_chunk(&key).unwrap().to_string();
                    let turn: Turn = decode_sample(&sample).unwrap();
                    let entry = turns.entry((agent.clone(), turn.step)).or_default();
                    entry.0 += 1;
                    if thinking.get(&agent) == Some(&turn.step) {
                        entry.1 += 1;
                    }
                }
                Some("state") => {
                    let s: AgentState = decode_sample(&sample).unwrap();
                    if s.phase == AgentState::THINKING {
                        thinking.insert(s.agent.to_string(), s.step);
                        thought.insert((s.agent.to_string(), s.step));
                    }
                }
                Some("event") if decode_sample::<StepEvents>(&sample).unwrap().finished => break,
                _ => {}
            }
        }
    })
    .await;
    let status = party.exit_of(gm, "gm").await;
    assert!(status.success(), "{}", std::fs::read_to_string(party.log("gm")).unwrap());

    for agent in ["Alice", "Bob", "Charlie"] {
        for step in 1..=2 {
            let key = (agent.to_owned(), step);
            assert!(turns.contains_key(&key), "{agent} got her or his turn of step {step}: {turns:?}");
            assert!(thought.contains(&key), "{agent} said it was thinking about step {step}: {thought:?}");
        }
    }
    for ((agent, step), (all, after_thinking)) in &turns {
        // One may cross the "thinking" report on its way; more would be re-sends to a member known to have it.
        assert!(
            *after_thinking <= 1,
            "{agent} was sent step {step} {after_thinking} times while thinking ({all} in all)"
        );
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn members_there_before_the_gm_get_each_turn_once() {
    let llm = ScriptedLlm::start_with_latency(Duration::from_millis(20));
    let party = HandMadeParty::start("once", OUTDOOR, llm.url(), 5);
    let session = party.session().await;
    let keys = party.keys();
    let everything = session.declare_subscriber(keys.all()).await.unwrap();
    let tokens = session.liveliness().declare_subscriber(keys.alive_role(bus_schema::Role::Agent)).await.unwrap();
    let _agents: Vec<_> = ["Alice", "Bob", "Charlie"].iter().map(|n| party.agent(n, n, &[])).collect();
    // Every member is up (subscribed, since its token comes last) before the GM starts.
    within(STALL, "the three members' tokens", async {
        for _ in 0..3 {
            tokens.recv_async().await.unwrap();
        }
    })
    .await;
    // No timed re-sends: any second copy would come from the GM taking a member's token for news.
    let mut gm = party.gm("gm", 2, &["--resend-ms", "600000"]);

    let mut turns: BTreeMap<(String, u32), usize> = BTreeMap::new();
    within_while(STALL, "the end of the run", &mut gm, &party.log("gm"), async {
        while let Ok(sample) = everything.recv_async().await {
            let key = sample.key_expr().as_str().to_owned();
            match key.split('/').nth(2) {
                Some("turn") => {
                    let turn: Turn = decode_sample(&sample).unwrap();
                    *turns.entry((RunKeys::last_chunk(&key).unwrap().to_string(), turn.step)).or_default() += 1;
                }
                Some("event") if decode_sample::<StepEvents>(&sample).unwrap().finished => break,
                _ => {}
            }
        }
    })
    .await;
    let status = party.exit_of(gm, "gm").await;
    assert!(status.success(), "{}", std::fs::read_to_string(party.log("gm")).unwrap());
    // Two steps and the closing turn, each once to each of the three.
    assert_eq!(turns.len(), 9, "{turns:?}");
    assert!(turns.values().all(|n| *n == 1), "a member was sent a turn twice: {turns:?}");
}
