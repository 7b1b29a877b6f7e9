#![no_main]
//! The bus decoder of `Action`, then the GM's containment of what it received: afterwards the action is
//! within every limit.
use bus_schema::limits::{contain_action, desire_problem, MAX_ACTION_CHARS};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Some(mut action) = d2a_fuzz::message::<bus_schema::Action>(data) {
        contain_action(&mut action);
        assert!(action.text.chars().count() <= MAX_ACTION_CHARS);
        assert!(action.settled.as_ref().and_then(desire_problem).is_none());
        assert!(action.acted_on.as_ref().and_then(desire_problem).is_none());
        assert!(contain_action(&mut action).is_empty(), "containment is idempotent");
    }
});
