//! The JSON schemas of every structured answer the agents ask for. Servers get them as `response_format` /
//! `format`; the embedded model decodes under them; tests check the embedded model against the same ones.

use llm::Schema;
use serde_json::json;

/// The key of an imagination's analysis, which comes before the imagined states.
pub const ANALYSIS_KEY: &str = "analysis";

/// The longest string any schema asks for. llama.cpp's grammar parser refuses a string of more than about
/// 1000 characters (its limit on repetitions), and llama-cpp-python's server then drops the connection
/// for good (measured: 900 is served, 1200 closes the server); a longer analysis gains little.
pub const LONGEST_STRING: usize = 900;

/// An imagination (the paper's "first analyze how your desires change, then output the states"): the
/// analysis first, with room to think, then one imagined state sentence per desire dimension.
pub fn imagine(dimensions: &[&str]) -> Schema {
    let mut properties = serde_json::Map::new();
    properties.insert(ANALYSIS_KEY.into(), json!({"type": "string", "minLength": 10, "maxLength": LONGEST_STRING}));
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Every `maxLength` in `value`, however deep.
    fn max_lengths(value: &serde_json::Value, out: &mut Vec<u64>) {
        match value {
            serde_json::Value::Object(map) => {
                out.extend(map.get("maxLength").and_then(|v| v.as_u64()));
                map.values().for_each(|v| max_lengths(v, out));
            }
            serde_json::Value::Array(items) => items.iter().for_each(|v| max_lengths(v, out)),
            _ => {}
        }
    }

    #[test]
    fn no_schema_asks_for_a_string_llama_cpp_cannot_parse() {
        let all = [
            imagine(&["hunger", "thirst"]),
            select(3),
            value_update(),
            check(),
            npc_act(),
            react(),
            act(),
            tasks(1, 4),
            schedule(12),
            replan(),
        ];
        for schema in all {
            let mut lengths = Vec::new();
            max_lengths(&schema.schema, &mut lengths);
            assert!(lengths.iter().all(|n| *n <= LONGEST_STRING as u64), "{}: {lengths:?}", schema.name);
        }
        let mut lengths = Vec::new();
        max_lengths(&imagine(&["hunger"]).schema, &mut lengths);
        assert!(lengths.contains(&(LONGEST_STRING as u64)), "the analysis has the most room");
    }
}
