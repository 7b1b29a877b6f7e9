//! Getting JSON out of an answer: strictly when the server honoured the schema, leniently when it did not.

/// Whether an answer is a template's placeholder rather than content (`<what happens>`, `...`): small
/// models copy the slots of the example answer a prompt shows.
pub fn is_placeholder(text: &str) -> bool {
    let t = text.trim();
    (t.starts_with('<') && t.ends_with('>')) || t.chars().all(|c| c.is_ascii_punctuation() || c.is_whitespace())
}

/// The first piece of a template's placeholder copied into a text (`... or<the place where Alice is>`,
/// `</one sentence ...`, `{name of the party}`): small models weave the example's slots into their
/// answers. A slot opens with `<` and a letter or `/`, or with `{` and a letter (`x < 3 and y > 2` holds
/// none, nor does `{"a": 1}`); one never closed counts too (`<where Bob is at the end of these minutes and
/// what he has ...`: the embedded model starts with a slot's opening and runs on into the instructions).
/// At most its first 60 characters are returned, for the re-ask to quote.
pub fn placeholder_fragment(text: &str) -> Option<&str> {
    const SHOWN: usize = 60;
    let mut from = 0;
    while let Some(found) = text[from..].find(['<', '{']) {
        let rest = &text[from + found..];
        let (opens_slot, close) = match rest.strip_prefix('<') {
            Some(inside) => (inside.starts_with(|c: char| c.is_alphabetic() || c == '/'), '>'),
            None => (rest[1..].starts_with(char::is_alphabetic), '}'),
        };
        if opens_slot {
            let slot = rest.find(close).map_or(rest, |end| &rest[..=end]);
            let end = slot.char_indices().nth(SHOWN).map_or(slot.len(), |(i, _)| i);
            return Some(&slot[..end]);
        }
        from += found + 1;
    }
    None
}

/// What is wrong with a text field of an answer, if anything: empty, a copied placeholder, or a text with a
/// placeholder woven in. `what` names the field in the reason, which the re-ask shows the model.
pub fn content_problem(what: &str, text: &str) -> Option<String> {
    let t = text.trim();
    if t.is_empty() {
        Some(format!("{what} is missing or empty"))
    } else if is_placeholder(t) {
        Some(format!("{what} is a placeholder ({t:?})"))
    } else {
        placeholder_fragment(t).map(|f| format!("{what} copies the placeholder {f:?} instead of saying what happens"))
    }
}

/// A JSON Schema `pattern` for a small model's free text under a grammar: `head` (a regular expression,
/// e.g. the actor's name and a verb), then `min..=max` characters none of which can open or close a
/// template's slot (`<`, `>`, `{`, `}`, `[`, `]`), a quote, a backslash or a line break. The embedded
/// model then cannot copy a placeholder at all; it has to write something.
pub fn slotless_pattern(head: &str, min: usize, max: usize) -> String {
    format!(r#"^{head}[^<>{{}}\[\]"\\\n]{{{min},{max}}}$"#)
}

/// `text` as a regular expression that matches it literally.
pub fn regex_literal(text: &str) -> String {
    text.chars().fold(String::new(), |mut out, c| {
        if "\\.+*?()|[]{}^$#&-~".contains(c) {
            out.push('\\');
        }
        out.push(c);
        out
    })
}

/// Shortest run of words an answer must share with a source line to count as copied from it.
const COPIED_WORDS: usize = 6;

/// The line of `sources` an answer copies, if any: a run of at least six words in a row shared with that
/// line that makes up most (60 %) of the answer. A small model answers its own profile, its starting
/// observation or an instruction back ("Bob is a staff member at the party; he's in the networking
/// lounge."), which says nothing that happens. Case, punctuation and spacing do not count.
pub fn copied_from<'a>(text: &str, sources: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    let answer = words(text);
    if answer.len() < COPIED_WORDS {
        return None;
    }
    sources.into_iter().find(|line| {
        let shared = longest_shared_run(&answer, &words(line));
        shared >= COPIED_WORDS && shared * 10 >= answer.len() * 6
    })
}

/// Shortest run of words in a row an answer must share with an action to tell of it.
const FOLLOWING_WORDS: usize = 4;

/// Whether `text` tells of `action`: they share a run of at least four words in a row, counting a word and
/// its form with a final "s" as one ("Alice chats and makes new friends" tells of "Chat and make new
/// friends"). A small model's outcome that retells the actor's own action is no copy of another's line,
/// even where the two lines read alike (both chose the same activity of a menu).
pub fn tells_of(text: &str, action: &str) -> bool {
    let stems = |t: &str| -> Vec<String> {
        words(t)
            .into_iter()
            .map(|w| w.strip_suffix('s').filter(|s| s.len() > 2).map_or(w.clone(), str::to_owned))
            .collect()
    };
    longest_shared_run(&stems(text), &stems(action)) >= FOLLOWING_WORDS
}

/// The words of a text, lower-cased, without punctuation.
fn words(text: &str) -> Vec<String> {
    text.split(|c: char| !c.is_alphanumeric() && c != '\'').filter(|w| !w.is_empty()).map(str::to_lowercase).collect()
}

/// The length of the longest run of words in a row that `a` and `b` share.
fn longest_shared_run(a: &[String], b: &[String]) -> usize {
    let mut best = 0;
    let mut previous = vec![0usize; b.len() + 1];
    for x in a {
        let mut current = vec![0usize; b.len() + 1];
        for (j, y) in b.iter().enumerate() {
            if x == y {
                current[j + 1] = previous[j] + 1;
                best = best.max(current[j + 1]);
            }
        }
        previous = current;
    }
    best
}

/// Finds the JSON object in an answer that may wrap it in prose or a code fence, or that has raw control
/// characters (newlines, tabs) inside its strings, as some servers' grammars let through.
///
/// Returns the whole text when it parses; otherwise the first balanced `{...}` that parses.
pub fn extract_json(text: &str) -> Option<serde_json::Value> {
    find_object(text).or_else(|| {
        let repaired = escape_control_chars_in_strings(text);
        (repaired != text).then(|| find_object(&repaired)).flatten()
    })
}

/// Escapes control characters that stand raw inside JSON string literals (JSON requires `\n`, not a newline).
pub fn escape_control_chars_in_strings(text: &str) -> String {
    let (mut out, mut in_str, mut escaped) = (String::with_capacity(text.len()), false, false);
    for c in text.chars() {
        if in_str {
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_str = false;
            } else if (c as u32) < 0x20 {
                match c {
                    '\n' => out.push_str("\\n"),
                    '\t' => out.push_str("\\t"),
                    '\r' => out.push_str("\\r"),
                    other => out.push_str(&format!("\\u{:04x}", other as u32)),
                }
                continue;
            }
        } else if c == '"' {
            in_str = true;
        }
        out.push(c);
    }
    out
}

fn find_object(text: &str) -> Option<serde_json::Value> {
    let trimmed = text.trim();
    if let Ok(v) = serde_json::from_str(trimmed) {
        return Some(v);
    }
    let bytes = trimmed.as_bytes();
    let mut start = 0;
    while let Some(open) = trimmed[start..].find('{').map(|i| i + start) {
        let (mut depth, mut in_str, mut escaped) = (0i32, false, false);
        for (i, &b) in bytes.iter().enumerate().skip(open) {
            if in_str {
                match b {
                    _ if escaped => escaped = false,
                    b'\\' => escaped = true,
                    b'"' => in_str = false,
                    _ => {}
                }
                continue;
            }
            match b {
                b'"' => in_str = true,
                b'{' => depth += 1,
                b'}' => {
                    depth -= 1;
                    if depth == 0 {
                        if let Ok(v) = serde_json::from_str(&trimmed[open..=i]) {
                            return Some(v);
                        }
                        break;
                    }
                }
                _ => {}
            }
        }
        start = open + 1;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_outcome_tells_of_the_action_it_retells() {
        assert!(tells_of(
            "Alice chats and makes new friends at the networking lounge",
            "Chat and make new friends at the networking lounges, with Bob"
        ));
        assert!(!tells_of("Alice takes fun photos at the networking lounges", "Dance at the dance floor, with Bob"));
        assert!(!tells_of("Alice dances", "Dance at the dance floor"), "fewer than four words in a row");
    }

    #[test]
    fn placeholders_woven_into_a_text_are_found() {
        assert_eq!(
            placeholder_fragment("Alice dances; or<the place where Alice is>"),
            Some("<the place where Alice is>")
        );
        assert_eq!(
            placeholder_fragment("Bob waits.</one sentence in the third person, starting with Bob>"),
            Some("</one sentence in the third person, starting with Bob>")
        );
        assert_eq!(placeholder_fragment("Bob dances with Alice by the stage."), None);
        assert_eq!(placeholder_fragment("a <> b"), None);
        assert!(content_problem("the outcome", "x <where Bob is at>").unwrap().contains("copies the placeholder"));
    }

    #[test]
    fn a_slot_opened_and_never_closed_is_a_placeholder_too() {
        // As the embedded model resolved Bob's action in a run of the outdoor party.
        let copied = "<where Bob is at the end of these minutes and what he has with him/using it up (or nothing),";
        assert_eq!(placeholder_fragment(copied), Some("<where Bob is at the end of these minutes and what he has wi"));
        assert!(content_problem("the outcome", copied).unwrap().contains("copies the placeholder"));
        assert_eq!(placeholder_fragment("Bob waits; then </one sentence"), Some("</one sentence"));
        // A comparison is no slot, and does not hide a real slot after it.
        assert_eq!(placeholder_fragment("Alice has < 3 cups left and x<2"), None);
    }

    #[test]
    fn a_slot_in_braces_is_a_placeholder_and_json_is_not() {
        let copied = "Alice walks to {name of the party's venue} with Bob";
        assert_eq!(placeholder_fragment(copied), Some("{name of the party's venue}"));
        assert!(content_problem("the action", copied).unwrap().contains("copies the placeholder"));
        assert_eq!(placeholder_fragment("Bob waits {for ever"), Some("{for ever"));
        assert_eq!(placeholder_fragment(r#"Bob says {"a": 1} and {} and { 2 }"#), None);
        assert_eq!(placeholder_fragment("x < 3 and y > 2"), None);
        assert_eq!(placeholder_fragment("fewer than < 3, then <the place>"), Some("<the place>"));
        // A long closed slot is quoted by its first 60 characters too; non-ASCII text is cut on a character.
        let long = "é<où Bob est à la fin de ces minutes et ce qu'il a avec lui, ou ce qu'il utilise>";
        assert_eq!(placeholder_fragment(long).map(|f| f.chars().count()), Some(60));
    }

    #[test]
    fn a_slotless_pattern_names_its_head_and_forbids_slot_characters() {
        assert_eq!(slotless_pattern("Bob (walks|sits) ", 8, 180), r#"^Bob (walks|sits) [^<>{}\[\]"\\\n]{8,180}$"#);
        assert_eq!(regex_literal("Dr. O'Neil (x)"), r"Dr\. O'Neil \(x\)");
    }

    #[test]
    fn an_answer_that_is_mostly_a_line_of_the_prompt_is_a_copy() {
        let profile = "Bob is a staff member at the party; he's in the networking lounge.";
        let observation = "Bob is at the party and has just arrived.";
        let sources = [observation, profile];
        assert_eq!(
            copied_from("Bob is a staff member at the party; he's in the networking lounge. Hi", sources),
            Some(profile)
        );
        assert_eq!(copied_from("BOB is at the party, and has just arrived!", sources), Some(observation));
        // Sharing a few words, or a long answer quoting a short part, is no copy.
        assert_eq!(copied_from("Bob greets the new guests at the networking lounge with a smile.", sources), None);
        assert_eq!(copied_from("Bob is at the party", sources), None, "too short to tell");
        let long = "Bob is at the party and has just arrived, so he walks to the food trucks and orders tacos for \
                    everyone on his team and then sits down in the shade to eat them slowly";
        assert_eq!(copied_from(long, sources), None);
    }

    #[test]
    fn finds_json_in_prose_and_fences() {
        assert_eq!(extract_json(r#"{"a":1}"#).unwrap()["a"], 1);
        assert_eq!(extract_json("Sure! ```json\n{\"a\": \"}\"}\n```").unwrap()["a"], "}");
        assert_eq!(extract_json("x {bad} then {\"b\":2}").unwrap()["b"], 2);
        assert!(extract_json("no json here").is_none());
        assert!(extract_json("{\"a\":").is_none());
    }

    #[test]
    fn repairs_raw_control_characters_inside_strings() {
        let raw = "{ \"activities\":[ \"dance\nthen eat\", \"rest\tquietly\"] }";
        assert!(serde_json::from_str::<serde_json::Value>(raw).is_err(), "raw newlines are invalid JSON");
        let v = extract_json(raw).unwrap();
        assert_eq!(v["activities"][0], "dance\nthen eat");
        assert_eq!(v["activities"][1], "rest\tquietly");
        // Outside strings, whitespace control characters are left alone.
        assert_eq!(escape_control_chars_in_strings("{\n\"a\": 1\n}"), "{\n\"a\": 1\n}");
    }
}
