#![no_main]
//! The scenario parser and validator, then what every process does with a valid scenario at start:
//! furnish it from a seed and look its participants up.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(scenario) = scenario::parse(&text) {
        let names: Vec<String> = scenario.participants.iter().map(|p| p.name.as_str().to_owned()).collect();
        for name in &names {
            assert!(scenario.participant(name).is_some());
            let _ = scenario.arrival_of(name);
        }
        let _ = scenario.furnished(data.len() as u64);
    }
});
