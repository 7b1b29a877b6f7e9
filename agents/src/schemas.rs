//! The JSON schemas of every structured answer the agents ask for. Servers get them as `response_format` /
//! `format`; the embedded model decodes under them; tests check the embedded model against the same ones.

use llm::Schema;
use serde_json::json;

/// The key of an imagination's analysis, which comes before the imagined states.
pub const ANALYSIS_KEY: &str = "analysis";

/// An imagination (the paper's "first analyze how your desires change, then output the states"): the
/// analysis first, with room to think, then one imagined state sentence per desire dimension.
pub fn imagine(dimensions: &[&str]) -> Schema {
    let mut properties = serde_json::Map::new();
    properties.insert(ANALYSIS_KEY.into(), json!({"type": "string", "minLength": 10, "maxLength": 1200}));
    for d in dimensions {
        properties.insert(d.to_string(), json!({"type": "string", "minLength": 3, "maxLength": 200}));
    }
    let required: Vec<&str> = std::iter::once(ANALYSIS_KEY).chain(dimensions.iter().copied()).collect();
    Schema::new(
        "imagine",
        json!({"type": "object", "additionalProperties": false, "required": required, "properties": properties}),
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

/// A short reason, then the new value on the 0..=10 scale.
pub fn value_update() -> Schema {
    Schema::new(
        "value_update",
        json!({"type": "object", "additionalProperties": false, "required": ["reason", "value"],
               "properties": {"reason": {"type": "string", "maxLength": 120},
                              "value": {"type": "integer", "minimum": 0, "maximum": 10}}}),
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

/// A ReAct step: the thought, then the action (in detail, as the reference asks).
pub fn react() -> Schema {
    Schema::new(
        "react",
        json!({"type": "object", "additionalProperties": false, "required": ["thought", "action"],
               "properties": {"thought": {"type": "string", "maxLength": 600},
                              "action": {"type": "string", "minLength": 5, "maxLength": 400}}}),
    )
}

/// An LLMob act: the action for the step, from the plan and what is happening now.
pub fn act() -> Schema {
    Schema::new(
        "act",
        json!({"type": "object", "additionalProperties": false, "required": ["action"],
               "properties": {"action": {"type": "string", "minLength": 5, "maxLength": 300}}}),
    )
}

/// A list of `min..=max` BabyAGI tasks (a new list, new tasks, or a reordering).
pub fn tasks(min: usize, max: usize) -> Schema {
    Schema::new(
        "tasks",
        json!({"type": "object", "additionalProperties": false, "required": ["tasks"],
               "properties": {"tasks": {"type": "array", "minItems": min, "maxItems": max,
                                        "items": {"type": "string", "minLength": 5, "maxLength": 160}}}}),
    )
}

/// An LLMob plan for the rest of the day: 1 to `most` lines, one per hour ("[09:00 - 10:00] ...").
pub fn schedule(most: usize) -> Schema {
    Schema::new(
        "schedule",
        json!({"type": "object", "additionalProperties": false, "required": ["plan"],
               "properties": {"plan": {"type": "array", "minItems": 1, "maxItems": most,
                                       "items": {"type": "string", "minLength": 5, "maxLength": 200}}}}),
    )
}

/// (a) change the plan or (b) keep it.
pub fn replan() -> Schema {
    Schema::new("replan", check().schema)
}
