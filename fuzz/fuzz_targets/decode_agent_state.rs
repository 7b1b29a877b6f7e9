#![no_main]
//! The bus decoder of `AgentState`, then the GM's soundness check of telemetry.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Some(state) = d2a_fuzz::message::<bus_schema::AgentState>(data) {
        let _ = bus_schema::limits::state_problem(&state);
    }
});
