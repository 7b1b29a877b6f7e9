//! The paper's six action categories (appendix "the distribution of action categories"), assigned to each
//! action by the evaluator's model with a constrained choice (a JSON schema whose items are the six names;
//! an action may belong to several), and counted per agent kind.

use crate::error::EvalError;
use crate::model::{seed_of, Evaluator};
use bus_schema::PurposeUsage;
use llm::{ChatMessage, Purpose, Schema};
use serde::Deserialize;
use serde_json::json;
use std::collections::BTreeMap;

/// The six categories, as the paper names them.
pub const CATEGORIES: [&str; 6] = [
    "Eating and Drinking",
    "Socializing",
    "Entertainment and Joy",
    "Creative and Artistic Expression",
    "Resting and Relaxing",
    "Mental and Spiritual Well-being",
];

/// The answer's schema: one to six of the categories (repeats are dropped on reading).
pub fn schema() -> Schema {
    Schema::new(
        "action_categories",
        json!({"type": "object", "additionalProperties": false, "required": ["categories"],
               "properties": {"categories": {"type": "array", "minItems": 1, "maxItems": 6,
                                             "items": {"type": "string", "enum": CATEGORIES}}}}),
    )
}

#[derive(Deserialize)]
struct Answer {
    categories: Vec<String>,
}

/// The categories of one action, as the model assigns them.
pub async fn categorise(evaluator: &Evaluator, action: &str) -> Result<(Vec<String>, Vec<PurposeUsage>), EvalError> {
    let client = evaluator.client(seed_of(&["categories", action]));
    let list = CATEGORIES.iter().map(|c| format!("- {c}")).collect::<Vec<_>>().join("\n");
    let messages = vec![
        ChatMessage::system("You classify what a person does during a day into activity categories."),
        ChatMessage::user(format!(
            "Activity: \"{action}\"\n\nWhich of these categories does the activity belong to? Choose every one \
             that applies, at least one.\n{list}\n\nAnswer with a JSON object {{\"categories\": [...]}}."
        )),
    ];
    let answer: Answer = client
        .json_checked(Purpose::Judge, messages, &schema(), 80, |a: &Answer| {
            if a.categories.is_empty() {
                Err("choose at least one category".into())
            } else if let Some(bad) = a.categories.iter().find(|c| !CATEGORIES.contains(&c.as_str())) {
                Err(format!("{bad:?} is not one of the categories"))
            } else {
                Ok(())
            }
        })
        .await?;
    let mut cats: Vec<String> = Vec::new();
    for c in answer.categories {
        if !cats.contains(&c) {
            cats.push(c);
        }
    }
    Ok((cats, client.usage()))
}

/// Counts per category: how many actions fall in each (an action in two categories counts in both).
pub fn count<'a>(assigned: impl IntoIterator<Item = &'a Vec<String>>) -> BTreeMap<String, usize> {
    let mut counts: BTreeMap<String, usize> = CATEGORIES.iter().map(|c| (c.to_string(), 0)).collect();
    for cats in assigned {
        for c in cats {
            *counts.entry(c.clone()).or_default() += 1;
        }
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_every_category_an_action_belongs_to_and_keeps_empty_ones() {
        let a = vec!["Socializing".to_owned(), "Eating and Drinking".to_owned()];
        let b = vec!["Socializing".to_owned()];
        let counts = count([&a, &b]);
        assert_eq!(counts["Socializing"], 2);
        assert_eq!(counts["Eating and Drinking"], 1);
        assert_eq!(counts["Resting and Relaxing"], 0);
        assert_eq!(counts.len(), 6);
    }

    #[test]
    fn the_schema_allows_only_the_six_names() {
        let s = schema();
        assert_eq!(s.schema["properties"]["categories"]["items"]["enum"].as_array().unwrap().len(), 6);
    }
}
