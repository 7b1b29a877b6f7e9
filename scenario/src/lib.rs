//! Scenario and NPC files: their types, loading, and validation whose errors name the offending key.
//!
//! The scenario is the single source of the world: facilities, desire dimensions, participants and the
//! clock. The launcher, the GM and every agent load the same file, so they agree without talking.

pub mod clock;
mod document;
pub mod draw;
mod error;
mod menu;
mod model;
mod places;
mod validate;

pub use clock::ClockTime;
pub use error::{Problem, ScenarioError};
pub use menu::MenuActivity;
pub use model::*;
pub use places::place_of;

use std::path::Path;

/// Reads, parses and validates a scenario file.
pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
    load_with_text(path).map(|(scenario, _)| scenario)
}

/// [`load`], also returning the file's text (the GM hands it to newcomers), so the file is read once.
pub fn load_with_text(path: &Path) -> Result<(Scenario, String), ScenarioError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ScenarioError::Read { path: path.display().to_string(), source })?;
    let scenario = parse(&text).map_err(|e| e.in_file(path))?;
    Ok((scenario, text))
}

/// The SHA-256 of a scenario file's text, in hex: what a run's journal records, so that resuming the run
/// with another scenario is refused.
pub fn text_sha256(text: &str) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(text.as_bytes()).iter().map(|b| format!("{b:02x}")).collect()
}

/// Parses and validates scenario text (the file name is attached by [`load`]), reporting every problem.
pub fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    document::read(text, validate::scenario)
        .map_err(|problems| ScenarioError::Invalid { path: String::new(), problems })
}

/// Reads and validates a stand-alone NPC file (for NPCs that join a running party), reporting every problem.
pub fn load_npc(path: &Path) -> Result<Participant, ScenarioError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ScenarioError::Read { path: path.display().to_string(), source })?;
    parse_npc(&text).map_err(|e| e.in_file(path))
}

/// Parses and validates NPC text (the file name is attached by [`load_npc`]): the one entry point of the NPC
/// parser, so the fuzz target reaches exactly what `d2a join` reads.
pub fn parse_npc(text: &str) -> Result<Participant, ScenarioError> {
    let rules = |npc: &Participant| {
        let mut broken = validate::Broken::default();
        validate::npc(npc, "", &mut broken);
        broken
    };
    document::read(text, rules).map_err(|problems| ScenarioError::Invalid { path: String::new(), problems })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_house() -> Scenario {
        load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/indoor-random.toml"))).unwrap()
    }

    #[test]
    fn the_plain_goal_is_read_checked_and_defaulted() {
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml")).unwrap();
        let line = text.lines().find(|l| l.starts_with("plain_goal = ")).expect("the outdoor party has one");
        assert_eq!(
            parse(&text).unwrap().plain_goal_of("Alice"),
            "Alice wants to enjoy the party in a comfortable way, and also satisfy her desires."
        );
        let without = text.replace(line, "");
        assert_eq!(
            parse(&without).unwrap().plain_goal_of("Alice"),
            "Alice wants to spend the day here and choose proper actions."
        );
        for bad in [r#""  ""#, r#""{who} wants to dance""#, r#""{name wants to dance""#] {
            let e = parse(&text.replace(line, &format!("plain_goal = {bad}"))).unwrap_err().to_string();
            assert!(e.contains("key `plain_goal`"), "{bad}: {e}");
        }
    }

    #[test]
    fn the_party_and_the_house_have_menus_of_things_to_do_at_their_places() {
        let party = load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml"))).unwrap();
        let menu: Vec<String> = party.menu().into_iter().map(|a| a.imperative).collect();
        for expected in
            ["Eat something at the food trucks", "Dance at the dance floor", "Meditate at the meditation zones"]
        {
            assert!(menu.iter().any(|m| m == expected), "{expected} in {menu:?}");
        }
        assert!(menu.len() >= 20, "{menu:?}");
        assert!(!menu.iter().any(|m| m.contains("security") || m.contains("waste")), "{menu:?}");
        let places = party.places();
        assert!(places.contains(&"food trucks".to_owned()) && places.len() >= 25, "{places:?}");
        let house = random_house().furnished(1);
        let third: Vec<String> = house.menu().into_iter().map(|a| a.third_person).collect();
        assert!(third.contains(&"takes a nap in the bedroom".to_owned()), "{third:?}");
        assert!(third.contains(&"cooks a meal in the kitchen".to_owned()), "{third:?}");
    }

    #[test]
    fn one_seed_furnishes_one_house_and_another_seed_another() {
        let (a, again, b) = (random_house().furnished(1), random_house().furnished(1), random_house().furnished(2));
        assert_eq!(a.facilities, again.facilities);
        assert_eq!(a.environment, again.environment);
        assert_ne!(a.facilities, b.facilities, "another seed, another house");
        for house in [&a, &b] {
            for basic in ["Bedroom: A bed with a soft mattress", "Kitchen: A stove for cooking", "Bathroom: A toilet"] {
                assert!(house.facilities.iter().any(|f| f.starts_with(basic)), "every house has {basic:?}");
            }
            let bedroom = house.facilities.iter().filter(|f| f.starts_with("Bedroom: ")).count();
            assert!((2 + 2..=2 + 4).contains(&bedroom), "2 basic and 2 to 4 optional items: {bedroom}");
            for f in &house.facilities {
                let item = f.split_once(": ").unwrap().1;
                let mut c = item.chars();
                let lower: String = c.next().unwrap().to_lowercase().chain(c).collect();
                assert!(house.environment.contains(&lower), "the environment text tells of {item:?}");
            }
            assert!(house.rooms.is_empty(), "furnished once");
        }
    }
}
