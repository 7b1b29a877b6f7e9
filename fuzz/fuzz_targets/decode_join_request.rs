#![no_main]
//! The bus decoder of `JoinRequest`, then the GM's admission check of a newcomer's profile.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Some(request) = d2a_fuzz::message::<bus_schema::JoinRequest>(data) {
        let _ = bus_schema::limits::join_problem(&request);
    }
});
