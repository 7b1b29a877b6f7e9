//! The planner's proposal (the paper's equation 3): N candidate activities, each filling one numbered slot.
//!
//! By default ([`free`]) every slot is the model's own choice, as in the paper. As an aid for small models
//! ([`slots`], `--proposal slots`) the candidates differ in company by construction (each person present and
//! "alone" in turn), so selection chooses between socially different activities. Measured on the embedded
//! 135M model: asked for three candidates each naming a companion, it named the same person in all three at
//! every step and seed tried, so the imagined states had nothing to tell apart.

use bus_schema::ParticipantName;
use llm::{content_problem, slotless_pattern, Schema};
use serde::Deserialize;
use serde_json::json;
use std::collections::BTreeMap;

/// Who a slot's activity is done with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Company {
    /// With this person, who is present.
    With(String),
    /// On one's own.
    Alone,
    /// Whoever the model chooses (the activity's text says who, if anyone).
    Chosen,
}

/// One candidate to propose: its label (the JSON key the model fills) and its company.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Slot {
    /// The key in the answer, numbered so that every JSON library keeps the slots in order.
    pub key: String,
    /// Who the activity is done with.
    pub company: Company,
}

/// `width` slots of the model's own choosing (the paper's free proposal).
pub fn free(width: usize) -> Vec<Slot> {
    if width <= 1 {
        return slots(1, &[], 0);
    }
    (1..=width).map(|i| Slot { key: format!("{i}. activity"), company: Company::Chosen }).collect()
}

/// The company slots for `width` candidates; `others` are the people present, in the order to offer them (the
/// caller draws it per step, so that a model's bias for the first option favours no one in particular).
/// `alone_at` is where "alone" goes among the options (0..=others.len()), drawn the same way.
pub fn slots(width: usize, others: &[&str], alone_at: usize) -> Vec<Slot> {
    if width <= 1 {
        return vec![Slot { key: "1. with anyone or alone".into(), company: Company::Chosen }];
    }
    let mut options: Vec<Company> = others.iter().map(|o| Company::With((*o).to_owned())).collect();
    options.insert(alone_at.min(options.len()), Company::Alone);
    (0..width)
        .map(|i| {
            let company = options[i % options.len()].clone();
            let label = match &company {
                Company::With(name) => format!("with {name}"),
                Company::Alone => "alone".into(),
                Company::Chosen => unreachable!("only a single slot is chosen"),
            };
            Slot { key: format!("{}. {label}", i + 1), company }
        })
        .collect()
}

/// Verbs a company slot's activity starts with. Company slots are the aid for small models (the embedded
/// default), and measured on the 135M model an activity left free came back as a statement ("The party is
/// going to be a fun one, I'm excited about it!") or a copy of the agent's profile: under the grammar it
/// starts with one of these and cannot hold a template's slot. (The embedded default now chooses from the
/// scenario's menu instead, see [`deal`]; this grammar serves a small model on a scenario without one.)
/// "Attend", "Cool" and "Do" are not here: the 135M model answered "Attend the party" and "Cool the Cups".
pub const ACTIVITY_VERBS: &[&str] = &[
    "Ask", "Browse", "Chat", "Dance", "Drink", "Eat", "Explore", "Find", "Get", "Go", "Grab", "Have", "Help", "Join",
    "Learn", "Lie", "Listen", "Look", "Make", "Meditate", "Meet", "Nap", "Order", "Paint", "Play", "Practice", "Read",
    "Relax", "Rest", "Share", "Sing", "Sip", "Sit", "Snack", "Stretch", "Take", "Talk", "Try", "Visit", "Walk",
    "Watch",
];

/// The scenario's menu ([`scenario::Scenario::menu`]) dealt into `width` lists, one per slot, after a shuffle
/// drawn per step: each slot then chooses among different activities (so the candidates differ), and the
/// lists change from step to step (so that a small model's liking for one line does not fix the day).
pub fn deal(menu: &[String], width: usize, rng: &mut impl rand::Rng) -> Vec<Vec<String>> {
    use rand::seq::SliceRandom;
    let mut shuffled = menu.to_vec();
    shuffled.shuffle(rng);
    let mut lists = vec![Vec::new(); width.max(1)];
    for (i, activity) in shuffled.into_iter().enumerate() {
        lists[i % width.max(1)].push(activity);
    }
    lists
}

/// The answer's shape: `{"activities": {"<slot key>": "<activity>", ...}}`, every slot required. With
/// `choices` (the small models' menu, one list per slot) each slot's activity is one of its list; company
/// slots without a menu hold each activity to a verb of [`ACTIVITY_VERBS`] first and no slot characters;
/// the free proposal leaves the text to the model.
pub fn schema(slots: &[Slot], choices: &[Vec<String>]) -> Schema {
    let slotted = slots.iter().any(|s| s.company != Company::Chosen);
    let text = |i: usize| match choices.get(i).filter(|c| !c.is_empty()) {
        Some(list) => json!({"type": "string", "enum": list}),
        None if slotted => json!({"type": "string",
                                  "pattern": slotless_pattern(&format!("({}) ", ACTIVITY_VERBS.join("|")), 4, 150)}),
        None => json!({"type": "string", "minLength": 5, "maxLength": 200}),
    };
    let properties: serde_json::Map<String, serde_json::Value> =
        slots.iter().enumerate().map(|(i, s)| (s.key.clone(), text(i))).collect();
    let keys: Vec<&str> = slots.iter().map(|s| s.key.as_str()).collect();
    Schema::new(
        "proposal",
        json!({"type": "object", "additionalProperties": false, "required": ["activities"],
               "properties": {"activities": {"type": "object", "additionalProperties": false,
                                             "required": keys, "properties": properties}}}),
    )
}

/// The answer as the prompt shows it, with `...` where each activity goes.
pub fn example(slots: &[Slot]) -> String {
    let fields: Vec<String> = slots.iter().map(|s| format!("\"{}\": \"...\"", s.key)).collect();
    format!("{{\"activities\": {{{}}}}}", fields.join(", "))
}

/// A proposal as the model answered it.
#[derive(Debug, Deserialize)]
pub struct Proposal {
    /// Slot key to activity.
    pub activities: BTreeMap<String, String>,
}

impl Proposal {
    /// The usable candidates as action texts, in slot order, and what was wrong with the others (a slot
    /// missing or empty, or a template placeholder copied from the prompt).
    pub fn candidates(&self, slots: &[Slot]) -> Candidates {
        let mut found = Candidates::default();
        for slot in slots {
            let activity = self.activities.get(&slot.key).map(|a| without_own_label(a.trim(), &slot.key)).unwrap_or("");
            let what = format!("the activity \"{}\"", slot.key);
            match content_problem(&what, activity).or_else(|| copied_label(&what, activity, slots)) {
                Some(problem) => found.problems.push(problem),
                None => found.usable.push(action_text(activity, &slot.company)),
            }
        }
        found
    }
}

/// The activity without a copy of its own slot's label before it ("1. with Bob: find Bob by the stage"):
/// what follows the label is still an activity.
fn without_own_label<'a>(activity: &'a str, key: &str) -> &'a str {
    match activity.get(..key.len()) {
        Some(head) if head.eq_ignore_ascii_case(key) => {
            activity[key.len()..].trim_start_matches(|c: char| c == ':' || c == '-' || c.is_whitespace())
        }
        _ => activity,
    }
}

/// Why an activity is not one, when it weaves in the proposal's slot labels ("Dance 2. with Bob 3. alone:"):
/// a small model runs on from its activity into the next slots of the example answer; or when it is
/// nothing but a label under another number ("4. with Bob" in a proposal of three), which the embedded
/// model answered and Alice then did.
fn copied_label(what: &str, activity: &str, slots: &[Slot]) -> Option<String> {
    let lower = activity.to_lowercase();
    if let Some(label) = slots.iter().find(|s| lower.contains(&s.key.to_lowercase())) {
        return Some(format!("{what} copies the slot label {:?} instead of saying what to do", label.key));
    }
    let numbered = lower.trim_end_matches(|c: char| c.is_ascii_punctuation() || c.is_whitespace());
    let (number, rest) = numbered.split_once('.')?;
    let (number, bare) = (number.trim(), rest.trim());
    let is_label = !number.is_empty()
        && number.bytes().all(|b| b.is_ascii_digit())
        && slots.iter().any(|s| s.key.split_once(". ").is_some_and(|(_, label)| label.to_lowercase() == bare));
    is_label.then(|| format!("{what} is a slot label ({activity:?}), not something to do"))
}

/// What a proposal offers to choose from.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Candidates {
    /// The usable activities as action texts, in slot order.
    pub usable: Vec<String>,
    /// Why the other slots were left out.
    pub problems: Vec<String>,
}

impl Candidates {
    /// Leaves out the candidates that repeat `last` (what the agent did the step before), with the reason.
    /// The aid for small models: measured on the 135M model, greedy decoding proposed the same activity from
    /// the same kind of prompt step after step, so an agent did one thing all party long.
    pub fn without_repeat(mut self, last: Option<&str>) -> Self {
        let Some(last) = last.map(|l| l.trim().trim_end_matches('.').to_lowercase()) else { return self };
        let (repeats, fresh): (Vec<String>, Vec<String>) =
            self.usable.into_iter().partition(|c| c.trim().trim_end_matches('.').to_lowercase() == last);
        self.problems
            .extend(repeats.iter().map(|r| format!("the activity {r:?} repeats the last step's; propose another")));
        self.usable = fresh;
        self
    }

    /// A proposal is worth keeping when at least one activity is usable (the rest are left out, logged).
    pub fn check(&self) -> Result<(), String> {
        if self.usable.is_empty() {
            Err(self.problems.join("; "))
        } else {
            Ok(())
        }
    }
}

/// The activity as the action text: a companion is named, so the GM tells them.
fn action_text(activity: &str, company: &Company) -> String {
    let activity = activity.trim_end_matches('.');
    match company {
        Company::With(name) if !ParticipantName::new(name).is_ok_and(|n| n.is_named_in(activity)) => {
            format!("{activity}, with {name}")
        }
        _ => activity.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(slots: &[Slot]) -> Vec<&str> {
        slots.iter().map(|s| s.key.as_str()).collect()
    }

    /// A proposal answering the first slots with `texts`, in order.
    fn answered(slots: &[Slot], texts: &[&str]) -> Proposal {
        Proposal { activities: slots.iter().zip(texts).map(|(s, t)| (s.key.clone(), (*t).to_owned())).collect() }
    }

    #[test]
    fn candidates_cover_every_company_before_repeating_one() {
        let three = slots(3, &["Charlie", "Bob"], 1);
        assert_eq!(keys(&three), ["1. with Charlie", "2. alone", "3. with Bob"]);
        let five = slots(5, &["Bob", "Charlie"], 2);
        assert_eq!(keys(&five), ["1. with Bob", "2. with Charlie", "3. alone", "4. with Bob", "5. with Charlie"]);
        assert_eq!(keys(&slots(3, &[], 0)), ["1. alone", "2. alone", "3. alone"], "nobody else is present");
        assert_eq!(slots(1, &["Bob"], 0)[0].company, Company::Chosen, "one candidate: the model chooses");
    }

    #[test]
    fn free_slots_leave_company_to_the_model() {
        let three = free(3);
        assert_eq!(keys(&three), ["1. activity", "2. activity", "3. activity"]);
        assert!(three.iter().all(|s| s.company == Company::Chosen));
        assert_eq!(keys(&free(1)), ["1. with anyone or alone"]);
    }

    #[test]
    fn the_companion_is_named_in_the_action_once() {
        let s = slots(3, &["Charlie", "Bob"], 2);
        let answer = |texts: [&str; 3]| Proposal {
            activities: s.iter().zip(texts).map(|(s, t)| (s.key.clone(), t.to_owned())).collect(),
        };
        let got =
            answer(["Take photos at the photo booths.", "Ask Bob about the band", "Rest on a bean bag"]).candidates(&s);
        assert_eq!(
            got.usable,
            ["Take photos at the photo booths, with Charlie", "Ask Bob about the band", "Rest on a bean bag"]
        );
        assert!(got.problems.is_empty() && got.check().is_ok());
    }

    #[test]
    fn missing_empty_and_placeholder_activities_are_left_out_by_name() {
        let s = slots(2, &["Bob"], 1);
        let p = |a: &str, b: &str| Proposal {
            activities: [(s[0].key.clone(), a.to_owned()), (s[1].key.clone(), b.to_owned())].into_iter().collect(),
        };
        let one_left = p("<what, where>", "Rest on a bean bag").candidates(&s);
        assert_eq!(one_left.usable, ["Rest on a bean bag"]);
        assert!(one_left.problems[0].contains("placeholder") && one_left.check().is_ok());
        let none = p(".....", "  ").candidates(&s);
        let reason = none.check().unwrap_err();
        assert!(
            reason.contains("\"1. with Bob\" is a placeholder") && reason.contains("\"2. alone\" is missing"),
            "{reason}"
        );
        let only_one = Proposal { activities: [(s[0].key.clone(), "Dance".to_owned())].into_iter().collect() };
        assert_eq!(only_one.candidates(&s).problems.len(), 1);
    }

    #[test]
    fn an_activity_that_weaves_in_the_slot_labels_is_left_out() {
        let s = slots(3, &["Bob", "Charlie"], 2);
        let p = answered(
            &s,
            &[
                "Dance by the stage 2. with Charlie 3. alone:",
                "Share a juice with Charlie",
                "Rest on a bean bag, alone and content",
            ],
        );
        let got = p.candidates(&s);
        assert_eq!(got.usable, ["Share a juice with Charlie", "Rest on a bean bag, alone and content"]);
        assert_eq!(got.problems.len(), 1);
        assert!(got.problems[0].contains("copies the slot label \"2. with Charlie\""), "{:?}", got.problems);
        // Its own label before it is dropped: what follows is still the activity.
        let own = answered(&s, &["1. With Bob: find Bob by the stage", "2. with Charlie"]);
        let got = own.candidates(&s);
        assert_eq!(got.usable, ["find Bob by the stage"]);
        assert!(
            got.problems.iter().any(|p| p.contains("\"2. with Charlie\" is missing or empty")),
            "{:?}",
            got.problems
        );
    }

    #[test]
    fn a_label_under_another_number_is_not_an_activity() {
        let s = slots(3, &["Charlie", "Bob"], 1);
        let p = answered(&s, &["4. with Bob", "5. Alone.", "Find Bob by the stage"]);
        let got = p.candidates(&s);
        assert_eq!(got.usable, ["Find Bob by the stage"]);
        assert_eq!(got.problems.len(), 2, "{:?}", got.problems);
        assert!(got.problems[0].contains("is a slot label (\"4. with Bob\")"), "{:?}", got.problems);
        // A numbered activity that is more than a label is still one.
        let more = answered(&s, &["4. with Bob, dance by the stage"]);
        assert_eq!(more.candidates(&s).usable.len(), 1);
    }

    #[test]
    fn a_repeat_of_the_last_step_is_left_out_and_alone_it_is_no_proposal() {
        let s = slots(2, &["Bob"], 1);
        let p = answered(&s, &["Dance at the dance floor", "Rest at the quiet tents"]);
        let got = p.candidates(&s).without_repeat(Some("Dance at the dance floor, with Bob."));
        assert_eq!(got.usable, ["Rest at the quiet tents"]);
        assert!(got.problems[0].contains("repeats the last step's"), "{:?}", got.problems);
        let same = answered(&s, &["Dance at the dance floor", "Dance at the dance floor"]);
        let reason = same.candidates(&s).without_repeat(Some("dance at the dance floor")).check();
        assert!(reason.is_ok(), "the with-Bob one differs: {reason:?}");
        let alone = answered(&slots(2, &[], 0), &["Rest at the quiet tents", "rest at the quiet tents."]);
        assert!(alone.candidates(&slots(2, &[], 0)).without_repeat(Some("Rest at the quiet tents")).check().is_err());
        assert_eq!(p.candidates(&s).without_repeat(None).usable.len(), 2, "nothing done yet, nothing left out");
    }

    #[test]
    fn the_schema_requires_exactly_the_slots_and_the_example_shows_them() {
        let s = slots(3, &["Bob", "Charlie"], 0);
        let schema = schema(&s, &[]).schema;
        assert_eq!(
            schema["properties"]["activities"]["required"],
            json!(["1. alone", "2. with Bob", "3. with Charlie"])
        );
        let example: serde_json::Value = serde_json::from_str(&example(&s)).unwrap();
        assert_eq!(example["activities"].as_object().unwrap().len(), 3);
        let pattern = schema["properties"]["activities"]["properties"]["2. with Bob"]["pattern"].as_str().unwrap();
        assert!(
            pattern.starts_with("^(Ask|Browse|") && pattern.ends_with("{4,150}$"),
            "company slots start with a verb: {pattern}"
        );
        let free = super::schema(&free(3), &[]).schema;
        assert!(free["properties"]["activities"]["properties"]["1. activity"].get("pattern").is_none());
        let menu: Vec<String> = (1..=7).map(|i| format!("Activity {i}")).collect();
        let lists = deal(&menu, 3, &mut crate::random::rng_for(1, "Alice", 1, "menu"));
        assert_eq!(lists.iter().map(Vec::len).collect::<Vec<_>>(), [3, 2, 2]);
        let mut all: Vec<&String> = lists.iter().flatten().collect();
        all.sort();
        assert_eq!(all, menu.iter().collect::<Vec<_>>(), "every activity dealt once");
        let chosen = super::schema(&s, &lists).schema;
        assert_eq!(chosen["properties"]["activities"]["properties"]["2. with Bob"]["enum"], json!(lists[1]));
    }
}
