//! Property tests of the codec: every message type survives a round trip, and no byte string makes
//! `decode` panic.

use bus_schema::*;
use proptest::prelude::*;

fn name() -> impl Strategy<Value = ParticipantName> {
    "[A-Za-z0-9_-]{1,12}".prop_map(|s| ParticipantName::new(s).unwrap())
}
fn run() -> impl Strategy<Value = RunId> {
    "[a-z0-9-]{1,16}".prop_map(|s| RunId::new(s).unwrap())
}
fn instance() -> impl Strategy<Value = InstanceId> {
    "[a-f0-9]{1,16}".prop_map(|s| InstanceId::new(s).unwrap())
}
fn text() -> impl Strategy<Value = String> {
    ".{0,40}"
}
fn usage() -> impl Strategy<Value = PurposeUsage> {
    (text(), any::<u64>(), any::<u64>(), any::<u64>(), any::<u64>(), any::<[u64; 3]>()).prop_map(
        |(purpose, calls, p, c, ms, [asks, reasked, fell_back])| PurposeUsage {
            purpose,
            calls,
            prompt_tokens: p,
            completion_tokens: c,
            millis: ms,
            asks,
            reasked,
            fell_back,
        },
    )
}
fn report() -> impl Strategy<Value = DesireReport> {
    (prop::collection::vec((text(), 0i32..=10, -20.0f64..20.0, any::<bool>(), text()), 0..4), -100.0f64..100.0)
        .prop_map(|(rs, dissatisfaction)| DesireReport {
            readings: rs
                .into_iter()
                .map(|(dimension, value, expected, lower_is_better, description)| DesireReading {
                    dimension,
                    value,
                    expected,
                    lower_is_better,
                    description,
                })
                .collect(),
            dissatisfaction,
        })
}
fn outcome() -> impl Strategy<Value = Outcome> {
    (any::<u32>(), name(), text(), text(), any::<bool>()).prop_map(|(step, agent, action, text, failed)| Outcome {
        step,
        agent,
        action,
        text,
        failed,
    })
}
fn turn() -> impl Strategy<Value = Turn> {
    (
        any::<u32>(),
        any::<u32>(),
        text(),
        text(),
        any::<u32>(),
        any::<bool>(),
        prop::option::of(outcome()),
        prop::collection::vec(text(), 0..3),
        prop::collection::vec(name(), 0..3),
    )
        .prop_map(|(step, total_steps, start, end, step_minutes, closing, last_outcome, perceptions, roster)| {
            Turn { step, total_steps, start, end, step_minutes, closing, last_outcome, perceptions, roster }
        })
}
fn action() -> impl Strategy<Value = Action> {
    (
        run(),
        name(),
        any::<u32>(),
        instance(),
        text(),
        prop::option::of(report()),
        prop::option::of(report()),
        prop::collection::vec(usage(), 0..3),
        prop::option::of(reasoning()),
    )
        .prop_map(|(run, agent, step, instance, text, settled, acted_on, usage, reasoning)| Action {
            id: ActionId { run, agent, step },
            instance,
            text,
            settled,
            acted_on,
            usage,
            reasoning,
        })
}
fn reasoning() -> impl Strategy<Value = Reasoning> {
    let candidate = (text(), prop::collection::vec((text(), text()), 0..3))
        .prop_map(|(activity, imagined)| CandidateRecord { activity, imagined });
    let plan = (prop::collection::vec(candidate, 0..3), prop::option::of(any::<u32>()))
        .prop_map(|(candidates, choice)| PlanRecord { candidates, choice });
    let attempt = (any::<i32>(), text(), any::<bool>(), prop::option::of(text()))
        .prop_map(|(value, reason, reasonable, reflection)| RatingAttempt { value, reason, reasonable, reflection });
    let update = (text(), any::<i32>(), any::<i32>(), prop::collection::vec(attempt, 0..3))
        .prop_map(|(dimension, previous, value, attempts)| ValueUpdateRecord { dimension, previous, value, attempts });
    (prop::option::of(plan), prop::collection::vec(update, 0..3))
        .prop_map(|(plan, updates)| Reasoning { plan, updates })
}
fn state() -> impl Strategy<Value = AgentState> {
    (name(), any::<u32>(), text(), prop::option::of(report()), prop::collection::vec(usage(), 0..3))
        .prop_map(|(agent, step, phase, desires, usage)| AgentState { agent, step, phase, desires, usage })
}
fn events() -> impl Strategy<Value = StepEvents> {
    (
        any::<u32>(),
        any::<u32>(),
        text(),
        text(),
        prop::collection::vec((name(), text(), text(), any::<bool>(), any::<bool>()), 0..4),
        any::<bool>(),
    )
        .prop_map(|(step, total_steps, start, end, es, finished)| StepEvents {
            step,
            total_steps,
            start,
            end,
            entries: es
                .into_iter()
                .map(|(agent, action, outcome, failed, absent)| EventEntry { agent, action, outcome, failed, absent })
                .collect(),
            finished,
        })
}
fn profile() -> impl Strategy<Value = NpcProfile> {
    (text(), text(), prop::collection::vec(text(), 0..3)).prop_map(|(goal, profile, backstory)| NpcProfile {
        goal,
        profile,
        backstory,
    })
}

fn round_trip<T: WireMessage + PartialEq + std::fmt::Debug>(m: T) {
    let bytes = encode(&m);
    assert_eq!(decode::<T>(&bytes).unwrap(), m);
    let json = decode_to_json(&T::encoding(), &bytes).unwrap();
    assert!(json.is_object());
}

proptest! {
    #[test]
    fn turn_round_trips(m in turn()) { round_trip(m) }
    #[test]
    fn action_round_trips(m in action()) { round_trip(m) }
    #[test]
    fn events_round_trip(m in events()) { round_trip(m) }
    #[test]
    fn state_round_trips(m in state()) { round_trip(m) }
    #[test]
    fn status_round_trips(step in any::<u32>(), total in any::<u32>(), finished in any::<bool>(),
                          ms in prop::collection::vec((name(), any::<bool>(), any::<bool>()), 0..4)) {
        round_trip(StatusReply { step, total_steps: total, finished, gm: InstanceId::new("gm1").unwrap(),
            members: ms.into_iter().map(|(name, alive, acted)| MemberStatus { name, alive, acted }).collect() })
    }
    #[test]
    fn turn_reply_round_trips(agent in name(), issued in prop::option::of(turn())) {
        round_trip(TurnReply { agent, issued, gm: InstanceId::new("gm1").unwrap() })
    }
    #[test]
    fn history_round_trips(agent in name(), es in prop::collection::vec((turn(), prop::option::of(action()), prop::option::of(outcome())), 0..3),
                           last_state in prop::option::of(state())) {
        round_trip(HistoryReply { agent, last_state, gm: InstanceId::new("gm1").unwrap(),
            entries: es.into_iter().map(|(turn, action, outcome)| HistoryEntry { turn, action, outcome }).collect() })
    }
    #[test]
    fn join_round_trips(name in name(), instance in instance(), profile in profile(),
                        accepted in any::<bool>(), reason in text(), first_step in any::<u32>(), seed in any::<u64>()) {
        round_trip(JoinRequest { name: name.clone(), instance: instance.clone(), profile });
        round_trip(JoinReply { accepted, reason: reason.clone(), first_step, scenario_toml: reason, seed, gm: instance.clone() });
        round_trip(Departure { agent: name, instance, last_step: first_step });
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode::<Turn>(&bytes);
        let _ = decode::<Action>(&bytes);
        let _ = decode::<StepEvents>(&bytes);
        let _ = decode::<HistoryReply>(&bytes);
        let _ = decode_to_json(&Action::encoding(), &bytes);
    }

    #[test]
    fn mutated_messages_never_panic(m in action(), flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6)) {
        let mut bytes = encode(&m);
        for (i, b) in flips { let i = i.index(bytes.len()); bytes[i] ^= b; }
        let _ = decode::<Action>(&bytes);
    }
}

#[test]
fn wrong_version_is_an_error() {
    let mut bytes = encode(&JoinReply {
        accepted: true,
        reason: String::new(),
        first_step: 2,
        scenario_toml: String::new(),
        seed: 1,
        gm: InstanceId::new("gm1").unwrap(),
    });
    bytes[0] = 7; // varint schema version lives in the first byte
    assert_eq!(decode::<JoinReply>(&bytes), Err(DecodeError::WrongVersion { found: 7, expected: SCHEMA_VERSION }));
}

#[test]
fn trailing_bytes_are_an_error() {
    let mut bytes = encode(&JoinReply {
        accepted: true,
        reason: "x".into(),
        first_step: 2,
        scenario_toml: String::new(),
        seed: 1,
        gm: InstanceId::new("gm1").unwrap(),
    });
    bytes.push(0);
    assert_eq!(decode::<JoinReply>(&bytes), Err(DecodeError::TrailingBytes(1)));
}

#[test]
fn oversized_input_is_refused_before_parsing() {
    let bytes = vec![1u8; MAX_MESSAGE_BYTES + 1];
    assert!(matches!(decode::<Turn>(&bytes), Err(DecodeError::TooLarge { .. })));
}

#[test]
fn an_invalid_id_inside_a_message_is_an_error() {
    let good = JoinRequest {
        name: ParticipantName::new("Dora").unwrap(),
        instance: InstanceId::new("i1").unwrap(),
        profile: NpcProfile { goal: String::new(), profile: String::new(), backstory: vec![] },
    };
    let mut bytes = encode(&good);
    // The name "Dora" sits right after the version and its length byte; turn it into "Do/a".
    let pos = bytes.windows(4).position(|w| w == b"Dora").unwrap();
    bytes[pos + 2] = b'/';
    let err = decode::<JoinRequest>(&bytes).unwrap_err();
    assert!(err.to_string().contains("may only contain"), "{err}");
}

#[test]
fn unknown_encoding_is_an_error() {
    assert!(matches!(decode_to_json("text/plain", b"x"), Err(DecodeError::UnknownEncoding(_))));
}
