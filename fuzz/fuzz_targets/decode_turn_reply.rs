#![no_main]
//! The bus decoder of `TurnReply`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    d2a_fuzz::message::<bus_schema::TurnReply>(data);
});
