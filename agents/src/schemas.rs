//! The JSON schemas of every structured answer the agents ask for. Servers get them as `response_format` /
//! `format`; the embedded model decodes under them; tests check the embedded model against the same ones.

use llm::Schema;
use serde_json::json;

/// Letters of the multiple-choice rating, one per value 0..=10.
pub const LETTERS: [&str; 11] = ["a", "b", "c", "d", "e", "f", "g", "h", "i", "j", "k"];

/// Exactly `width` candidate activities.
pub fn proposal(width: usize) -> Schema {
    Schema::new(
        "proposal",
        json!({"type": "object", "additionalProperties": false, "required": ["activities"],
               "properties": {"activities": {"type": "array", "minItems": width, "maxItems": width,
                              "items": {"type": "string", "minLength": 5, "maxLength": 200}}}}),
    )
}

/// One imagined state sentence per desire dimension.
pub fn imagine(dimensions: &[&str]) -> Schema {
    let properties: serde_json::Map<String, serde_json::Value> = dimensions
        .iter()
        .map(|d| (d.to_string(), json!({"type": "string", "minLength": 3, "maxLength": 90})))
        .collect();
    Schema::new(
        "imagine",
        json!({"type": "object", "additionalProperties": false, "required": dimensions, "properties": properties}),
    )
}

/// The number of the chosen candidate, 1..=width.
pub fn select(width: usize) -> Schema {
    Schema::new(
        "select",
        json!({"type": "object", "additionalProperties": false, "required": ["choice"],
               "properties": {"choice": {"type": "integer", "minimum": 1, "maximum": width}}}),
    )
}

/// A short reason, then the letter of the new value.
pub fn value_update() -> Schema {
    Schema::new(
        "value_update",
        json!({"type": "object", "additionalProperties": false, "required": ["reason", "answer"],
               "properties": {"reason": {"type": "string", "maxLength": 160}, "answer": {"type": "string", "enum": LETTERS}}}),
    )
}

/// (a) yes or (b) no.
pub fn check() -> Schema {
    Schema::new(
        "check",
        json!({"type": "object", "additionalProperties": false, "required": ["answer"],
               "properties": {"answer": {"type": "string", "enum": ["a", "b"]}}}),
    )
}

/// An NPC's action for the step.
pub fn npc_act() -> Schema {
    Schema::new(
        "npc_act",
        json!({"type": "object", "additionalProperties": false, "required": ["action"],
               "properties": {"action": {"type": "string", "minLength": 5, "maxLength": 200}}}),
    )
}
