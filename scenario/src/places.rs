//! Short place names read off the facilities ("Food trucks offer a variety of cuisines" is at "food trucks";
//! "Kitchen: The fridge is stocked ..." is in "kitchen"), for the small-model grammars that make an activity
//! end at a real place of the scenario instead of wherever a 135M model's sentence wanders.

use crate::model::Scenario;

/// Words that end a facility's leading noun phrase: what follows says what the place offers or where it is.
const LINKING_WORDS: &[&str] = &[
    "are",
    "is",
    "offer",
    "offers",
    "provide",
    "provides",
    "serve",
    "serves",
    "supply",
    "supplies",
    "feature",
    "features",
    "facilitate",
    "facilitates",
    "ensure",
    "ensures",
    "entertain",
    "entertains",
    "host",
    "hosts",
    "hold",
    "holds",
    "sell",
    "sells",
    "give",
    "gives",
    "has",
    "have",
    "with",
    "for",
    "where",
    "that",
    "which",
    "on",
    "at",
    "in",
    "near",
    "throughout",
];

/// Longest place name kept, in words: a facility whose noun phrase runs on longer has no short name.
const MOST_WORDS: usize = 4;

/// The place a facility is at, lower-cased and without its article, if it has a short one.
pub fn place_of(facility: &str) -> Option<String> {
    if let Some((room, _)) = facility.split_once(": ") {
        let room = room.trim();
        if !room.is_empty() && room.split_whitespace().count() <= MOST_WORDS {
            return Some(room.to_lowercase());
        }
    }
    let mut words: Vec<&str> = Vec::new();
    for word in facility.split_whitespace() {
        let bare = word.trim_matches(|c: char| !c.is_alphanumeric() && c != '-').to_lowercase();
        if LINKING_WORDS.contains(&bare.as_str()) || word.ends_with([',', '.', ';', ':']) {
            if word.ends_with([',', '.', ';', ':']) && !LINKING_WORDS.contains(&bare.as_str()) {
                words.push(word.trim_end_matches([',', '.', ';', ':']));
            }
            break;
        }
        words.push(word);
    }
    if matches!(words.first().map(|w| w.to_lowercase()).as_deref(), Some("a" | "an" | "the")) {
        words.remove(0);
    }
    let place = words.join(" ").to_lowercase();
    let says_no_place = ["there", "here", "it", "this", "these", "they"].contains(&place.as_str());
    (!words.is_empty() && words.len() <= MOST_WORDS && !says_no_place).then_some(place)
}

impl Scenario {
    /// The short names of the scenario's places, in facility order, each once. Empty when no facility has
    /// one (the grammars then leave the place to the model).
    pub fn places(&self) -> Vec<String> {
        let mut places: Vec<String> = Vec::new();
        for place in self.facilities.iter().filter_map(|f| place_of(f)) {
            if !places.contains(&place) {
                places.push(place);
            }
        }
        places
    }
}

#[cfg(test)]
mod tests {
    use super::place_of;

    #[test]
    fn a_facility_is_at_its_leading_noun_phrase() {
        let at = |f: &str| place_of(f).unwrap_or_default();
        assert_eq!(at("Food trucks offer a variety of cuisines at Central Park"), "food trucks");
        assert_eq!(at("A dance floor with sound systems is set up at Central Park"), "dance floor");
        assert_eq!(at("An art corner supplies materials for painting or crafts"), "art corner");
        assert_eq!(at("Chill-out zones with bean bags are available at Central Park"), "chill-out zones");
        assert_eq!(at("Kitchen: The fridge is stocked with apple, sausages, pizza"), "kitchen");
        assert_eq!(at("Workshops offer short sessions on cooking or photography"), "workshops");
    }

    #[test]
    fn a_facility_without_a_short_noun_phrase_has_no_place() {
        assert_eq!(place_of("There is a sofa in the center of the room"), None);
        assert_eq!(place_of("Big old wooden tables and long benches of oak are here"), None);
        assert_eq!(place_of("Offers everything"), None);
    }
}
