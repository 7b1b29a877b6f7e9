#![no_main]
//! The stand-alone NPC file parser and validator (`d2a join --npc FILE`).
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = scenario::parse_npc(&String::from_utf8_lossy(data));
});
