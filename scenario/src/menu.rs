//! A menu of concrete activities read off the facilities ("Food trucks offer a variety of cuisines" affords
//! "Eat something at the food trucks"), for small models (the embedded default) to choose from.
//!
//! Measured on the 135M model: asked to write an activity, even under a grammar that made it start with a
//! verb and end at a real place, it wrote "Ask 20 minutes ago, I was at the party and had to eat a meal of
//! at the food trucks". Choosing among written activities it can do; writing one it cannot. Capable
//! models never see the menu: they propose freely, as in the paper.

use crate::model::Scenario;
use crate::places::place_of;

/// What a facility's words afford: (words any of which the facility mentions, the activity in the
/// imperative, the same in the third person).
const AFFORDANCES: &[(&[&str], &str, &str)] = &[
    (
        &["cuisine", "food", "buffet", "snack", "bites", "meal", "bread", "pantry", "chocolate"],
        "Eat something",
        "eats something",
    ),
    (&["stove", "pots and pans", "microwave"], "Cook a meal", "cooks a meal"),
    (&["drink", "beverage", "juice", "soda", "smoothie", "blender"], "Have a drink", "has a drink"),
    (&["coffee"], "Have a coffee", "has a coffee"),
    (&["tea"], "Have a cup of tea", "has a cup of tea"),
    (&["bean bag", "seating", "chair", "sofa", "armchair", "bench", "cushion"], "Sit and relax", "sits and relaxes"),
    (&["resting", "quiet", "shaded", "shade"], "Rest for a while", "rests for a while"),
    (&["bed", "pillow", "mattress"], "Take a nap", "takes a nap"),
    (&["restroom", "toilet", "sanitizer", "soap", "towel"], "Freshen up", "freshens up"),
    (&["shower", "bath"], "Take a shower", "takes a shower"),
    (&["first aid", "medical"], "Get a quick check-up", "gets a quick check-up"),
    (&["yoga", "stretching", "fitness"], "Stretch and do some yoga", "stretches and does some yoga"),
    (&["networking", "social connection"], "Chat and make new friends", "chats and makes new friends"),
    (&["game"], "Play games", "plays games"),
    (&["photo booth", "photos", "camera"], "Take fun photos", "takes fun photos"),
    (&["music", "band", "dj", "speaker", "stereo"], "Listen to the music", "listens to the music"),
    (&["dance"], "Dance", "dances"),
    (&["comedy"], "Watch a comedy show", "watches a comedy show"),
    (&["painting", "crafts", "art corner"], "Paint and make crafts", "paints and makes crafts"),
    (&["workshop"], "Join a workshop", "joins a workshop"),
    (&["discussion", "panel"], "Join a discussion", "joins a discussion"),
    (&["meditation"], "Meditate", "meditates"),
    (&["nature walk", "path"], "Take a walk", "takes a walk"),
    (&["tv", "television"], "Watch TV", "watches TV"),
    (&["computer"], "Use the computer", "uses the computer"),
    (&["book", "novel", "magazine"], "Read a book", "reads a book"),
    (&["phone"], "Call a friend", "calls a friend"),
    (&["plant", "herb"], "Water the plants", "waters the plants"),
    (&["dishes", "dishwasher"], "Wash the dishes", "washes the dishes"),
    (&["wardrobe", "clothes"], "Change clothes", "changes clothes"),
];

/// One activity of the menu.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MenuActivity {
    /// As an activity to propose: "Eat something at the food trucks".
    pub imperative: String,
    /// As what someone does, after their name: "eats something at the food trucks".
    pub third_person: String,
}

/// Whether `text` (lower-cased) mentions `word` as a whole word or phrase, or its plural ("games" mentions
/// "game"; "watering" does not mention "water", nor "bedside" "bed"). A word before "table" names a table
/// ("a coffee table" holds no coffee).
fn mentions(text: &str, word: &str) -> bool {
    text.match_indices(word).any(|(at, _)| {
        let starts = at == 0 || !text.as_bytes()[at - 1].is_ascii_alphanumeric();
        let rest = &text[at + word.len()..];
        let rest = rest
            .strip_prefix("es")
            .or_else(|| rest.strip_prefix('s'))
            .filter(|r| !r.starts_with(char::is_alphanumeric))
            .unwrap_or(rest);
        let ends = !rest.starts_with(|c: char| c.is_alphanumeric());
        starts && ends && !rest.starts_with(" table")
    })
}

impl Scenario {
    /// The activities the facilities afford, each once, in facility order: every facility with a short
    /// place ([`Scenario::places`]) gives what its words afford there; one that affords nothing the table
    /// knows (waste bins, security staff) gives nothing. Empty when nothing is afforded: callers then
    /// leave the activity to the model.
    pub fn menu(&self) -> Vec<MenuActivity> {
        let mut menu: Vec<MenuActivity> = Vec::new();
        for facility in &self.facilities {
            let Some(place) = place_of(facility) else { continue };
            let room = facility.split_once(": ").is_some_and(|(r, _)| r.trim().to_lowercase() == place);
            let at = if room { "in the" } else { "at the" };
            let text = facility.to_lowercase();
            let afforded = AFFORDANCES
                .iter()
                .filter(|(words, _, _)| words.iter().any(|w| mentions(&text, w)))
                .map(|(_, imperative, third)| (*imperative, *third));
            for (imperative, third) in afforded {
                let activity = MenuActivity {
                    imperative: format!("{imperative} {at} {place}"),
                    third_person: format!("{third} {at} {place}"),
                };
                if !menu.contains(&activity) {
                    menu.push(activity);
                }
            }
        }
        menu
    }
}

#[cfg(test)]
mod tests {
    use super::mentions;

    #[test]
    fn a_word_is_mentioned_whole_or_as_its_plural() {
        assert!(mentions("interactive games are available", "game"));
        assert!(mentions("food trucks offer", "food"));
        assert!(mentions("dirty dishes", "dish"));
        assert!(!mentions("the theatre", "tea"));
        assert!(!mentions("a bedside table", "bed"));
        assert!(!mentions("a watering can", "water"));
        assert!(!mentions("a coffee table in front of the sofa", "coffee"), "a coffee table is a table");
        assert!(mentions("a coffee table in front of the sofa", "sofa"));
        assert!(mentions("coffee pods", "coffee"));
    }
}
