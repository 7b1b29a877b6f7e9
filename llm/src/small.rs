//! Grammars for small models (the embedded default): an answer that starts with a doing verb and ends at one
//! of the scenario's places. Measured on the 135M model, free text under a mere "no placeholder" grammar came
//! back as the prompt's own lines with a name changed ("Charlie is at the party in Central Park's dining
//! area"), as a profile ("Bob is a staff member ...") or as a sentence cut off mid-word at the length limit.

use crate::parse::{regex_literal, slotless_pattern};

/// Verbs, in the third person, that an actor's sentence may start with after the name: each one says what
/// someone does (none says where someone merely is; "tries" is not here: the 135M model answered "Charlie
/// tries to: Alice sits ...", another's action copied after it).
pub const DOING_VERBS: &[&str] = &[
    "asks",
    "brings",
    "browses",
    "calls",
    "carries",
    "chats",
    "checks",
    "cleans",
    "dances",
    "drinks",
    "eats",
    "finds",
    "fixes",
    "gets",
    "gives",
    "goes",
    "greets",
    "grabs",
    "guides",
    "helps",
    "hands",
    "invites",
    "joins",
    "leads",
    "listens",
    "looks",
    "makes",
    "meditates",
    "meets",
    "moves",
    "offers",
    "orders",
    "paints",
    "plays",
    "pours",
    "prepares",
    "reads",
    "rests",
    "runs",
    "serves",
    "sets",
    "shares",
    "shows",
    "sings",
    "sits",
    "sips",
    "smiles",
    "stands",
    "starts",
    "stretches",
    "takes",
    "talks",
    "tells",
    "tidies",
    "visits",
    "walks",
    "watches",
    "waves",
    "welcomes",
];

/// Characters the free middle of a grounded answer may not hold: a template's slot, a quote, a line break,
/// and the marks that end a clause or open a quoted line (one clause, so a small model cannot run on into a
/// second sentence or "X tells Alice: <another's line>").
const MIDDLE: &str = r#"[^<>{}\[\]"\\\n.;:!?]"#;

/// A JSON Schema `pattern`: `head` (a regular expression, e.g. a name and a verb), `min..=max` characters of
/// one clause, then " at the <place>" (or by, in, on, near) with the place one of `places`. Without places it
/// is [`slotless_pattern`] with 30 more characters: the answer's end is then the model's.
pub fn grounded_pattern(head: &str, min: usize, max: usize, places: &[String]) -> String {
    if places.is_empty() {
        return slotless_pattern(head, min, max.max(min) + 30);
    }
    let places: Vec<String> = places.iter().map(|p| regex_literal(p)).collect();
    format!("^{head}{MIDDLE}{{{min},{max}}} (at|by|in|on|near) the ({})$", places.join("|"))
}

/// A JSON Schema `pattern` for a narration: `head`, then `min..=max` characters with no template slot, quote,
/// line break, colon or semicolon (a small model's "X tries to: <another's line>" cannot be written).
pub fn narration_pattern(head: &str, min: usize, max: usize) -> String {
    format!(r#"^{head}[^<>{{}}\[\]"\\\n:;]{{{min},{max}}}$"#)
}

/// [`grounded_pattern`] after `name` and one of [`DOING_VERBS`]: "Bob welcomes the guests at the networking
/// lounges".
pub fn doing_pattern(name: &str, min: usize, max: usize, places: &[String]) -> String {
    grounded_pattern(&format!("{} ({}) ", regex_literal(name), DOING_VERBS.join("|")), min, max, places)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matches(pattern: &str, text: &str) -> bool {
        regex::Regex::new(pattern).unwrap().is_match(text)
    }

    #[test]
    fn a_grounded_pattern_ends_at_one_of_the_places() {
        let places = vec!["dance floor".to_owned(), "food trucks".to_owned()];
        let p = doing_pattern("Bob", 3, 60, &places);
        assert!(p.starts_with("^Bob (asks|brings|"), "{p}");
        assert!(p.ends_with(" (at|by|in|on|near) the (dance floor|food trucks)$"), "{p}");
        assert!(matches(&p, "Bob welcomes the guests, all smiles, at the food trucks"));
        assert!(!matches(&p, "Bob welcomes the guests at the food trucks. He is a staff member at the dance floor"));
        assert!(!matches(&p, "Bob is a staff member at the dance floor"), "no verb says where someone merely is");
        assert!(!matches(&p, "Bob dances at the moon"), "only the scenario's places");
        assert!(!matches(&p, "Bob tells Alice: Charlie sits at the dance floor"), "no quoted line");
        let told = narration_pattern("Alice (dances) ", 3, 60);
        assert!(matches(&told, "Alice dances with Bob at the dance floor. They laugh."));
        assert!(!matches(&told, "Alice dances to: Bob sits"), "no colon");
        let free = grounded_pattern("Alice ", 3, 60, &[]);
        assert!(free.ends_with("{3,90}$"), "{free}");
    }
}
