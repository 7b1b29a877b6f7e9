#![no_main]
//! The bus decoder of `StatusReply`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    d2a_fuzz::message::<bus_schema::StatusReply>(data);
});
