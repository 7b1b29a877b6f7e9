//! Rules a parsed scenario must meet; each failure names its key.

use crate::error::ScenarioError;
use crate::model::{AgentKind, Participant, Scenario};
use std::collections::HashSet;

pub(crate) fn scenario(s: &Scenario) -> Result<(), ScenarioError> {
    if s.name.trim().is_empty() {
        return Err(ScenarioError::invalid("name", "must not be empty"));
    }
    if s.facilities.is_empty() && s.rooms.is_empty() {
        return Err(ScenarioError::invalid("facilities", "list at least one facility (or rooms to furnish)"));
    }
    for (i, r) in s.rooms.iter().enumerate() {
        if r.name.trim().is_empty() || r.basic.iter().chain(&r.optional).any(|x| x.trim().is_empty()) {
            return Err(ScenarioError::invalid(format!("rooms[{i}]"), "names and items must not be empty"));
        }
        if r.pick[0] > r.pick[1] || r.pick[1] > r.optional.len() {
            return Err(ScenarioError::invalid(
                format!("rooms[{i}].pick"),
                format!("must be [least, most] with least <= most <= {} (the optional items)", r.optional.len()),
            ));
        }
    }
    if let Some(i) = s.facilities.iter().position(|f| f.trim().is_empty()) {
        return Err(ScenarioError::invalid(format!("facilities[{i}]"), "must not be empty"));
    }
    if !(1..=24 * 60).contains(&s.step_minutes) {
        return Err(ScenarioError::invalid("step_minutes", "must be between 1 and 1440"));
    }
    if !(1..=10).contains(&s.d2a.width) {
        return Err(ScenarioError::invalid("d2a.width", "must be between 1 and 10"));
    }
    if s.d2a.value_update_retries > 5 {
        return Err(ScenarioError::invalid("d2a.value_update_retries", "must be at most 5"));
    }
    if !(400..=200_000).contains(&s.d2a.memory_chars) {
        return Err(ScenarioError::invalid("d2a.memory_chars", "must be between 400 and 200000"));
    }
    if s.dimensions.is_empty() {
        return Err(ScenarioError::invalid("dimensions", "list at least one desire dimension"));
    }
    let mut dims = HashSet::new();
    for (i, d) in s.dimensions.iter().enumerate() {
        if d.name.trim().is_empty() {
            return Err(ScenarioError::invalid(format!("dimensions[{i}].name"), "must not be empty"));
        }
        if !dims.insert(d.name.as_str()) {
            return Err(ScenarioError::invalid(
                format!("dimensions[{i}].name"),
                format!("{:?} is listed twice", d.name),
            ));
        }
        if d.description.trim().is_empty() {
            return Err(ScenarioError::invalid(format!("dimensions[{i}].description"), "must not be empty"));
        }
    }
    if s.participants.is_empty() {
        return Err(ScenarioError::invalid("participants", "list at least one participant"));
    }
    let mut names = HashSet::new();
    for (i, p) in s.participants.iter().enumerate() {
        let key = format!("participants[{i}]");
        if !names.insert(p.name.as_str()) {
            return Err(ScenarioError::invalid(
                format!("{key}.name"),
                format!("{:?} is listed twice", p.name.as_str()),
            ));
        }
        match p.kind {
            AgentKind::Npc => npc(p, &key)?,
            _ => {
                for dim in p.traits.keys() {
                    if !dims.contains(dim.as_str()) {
                        return Err(unknown_dimension(&format!("{key}.traits.{dim}"), dim, &dims));
                    }
                }
                for (dim, v) in &p.initial {
                    if !dims.contains(dim.as_str()) {
                        return Err(unknown_dimension(&format!("{key}.initial.{dim}"), dim, &dims));
                    }
                    if !(0..=10).contains(v) {
                        return Err(ScenarioError::invalid(format!("{key}.initial.{dim}"), "must be between 0 and 10"));
                    }
                }
            }
        }
    }
    Ok(())
}

fn unknown_dimension(key: &str, dim: &str, dims: &HashSet<&str>) -> ScenarioError {
    let mut known: Vec<_> = dims.iter().copied().collect();
    known.sort_unstable();
    ScenarioError::invalid(key, format!("{dim:?} is not a dimension of this scenario (known: {})", known.join(", ")))
}

pub(crate) fn npc(p: &Participant, key: &str) -> Result<(), ScenarioError> {
    let at = |field: &str| {
        if key.is_empty() {
            field.to_owned()
        } else {
            format!("{key}.{field}")
        }
    };
    if p.kind != AgentKind::Npc {
        return Err(ScenarioError::invalid(at("kind"), "an NPC file must say kind = \"npc\""));
    }
    if p.profile.trim().is_empty() {
        return Err(ScenarioError::invalid(at("profile"), "an NPC needs a profile"));
    }
    if !p.traits.is_empty() || !p.initial.is_empty() {
        return Err(ScenarioError::invalid(at("traits"), "NPCs have no desire values; remove traits and initial"));
    }
    Ok(())
}
