//! Rules a parsed scenario must meet; each failure names its key, and every failure is reported.

use crate::model::{AgentKind, Participant, Scenario};
use std::collections::HashSet;

/// Rules broken so far, as (dotted key, message).
#[derive(Debug, Default)]
pub(crate) struct Broken(pub(crate) Vec<(String, String)>);

impl Broken {
    fn add(&mut self, key: impl Into<String>, message: impl Into<String>) {
        self.0.push((key.into(), message.into()));
    }
}

pub(crate) fn scenario(s: &Scenario) -> Broken {
    let mut broken = Broken::default();
    rules(s, &mut broken);
    broken
}

fn rules(s: &Scenario, broken: &mut Broken) {
    if s.name.trim().is_empty() {
        broken.add("name", "must not be empty");
    }
    if s.facilities.is_empty() && s.rooms.is_empty() {
        broken.add("facilities", "list at least one facility (or rooms to furnish)");
    }
    for (i, r) in s.rooms.iter().enumerate() {
        if r.name.trim().is_empty() || r.basic.iter().chain(&r.optional).any(|x| x.trim().is_empty()) {
            broken.add(format!("rooms[{i}]"), "names and items must not be empty");
        }
        if r.pick[0] > r.pick[1] || r.pick[1] > r.optional.len() {
            broken.add(
                format!("rooms[{i}].pick"),
                format!("must be [least, most] with least <= most <= {} (the optional items)", r.optional.len()),
            );
        }
    }
    for (i, _) in s.facilities.iter().enumerate().filter(|(_, f)| f.trim().is_empty()) {
        broken.add(format!("facilities[{i}]"), "must not be empty");
    }
    let placeholders = s.plain_goal.matches('{').count();
    if s.plain_goal.trim().is_empty() {
        broken.add("plain_goal", "must not be empty");
    } else if placeholders != s.plain_goal.matches("{name}").count()
        || s.plain_goal.matches('}').count() != placeholders
    {
        broken.add("plain_goal", "the only placeholder it may hold is {name}");
    }
    if !(1..=24 * 60).contains(&s.step_minutes) {
        broken.add("step_minutes", "must be between 1 and 1440");
    }
    if !(1..=10).contains(&s.d2a.width) {
        broken.add("d2a.width", "must be between 1 and 10");
    }
    if s.d2a.value_update_retries > 5 {
        broken.add("d2a.value_update_retries", "must be at most 5");
    }
    if !(400..=200_000).contains(&s.d2a.memory_chars) {
        broken.add("d2a.memory_chars", "must be between 400 and 200000");
    }
    if s.dimensions.is_empty() {
        broken.add("dimensions", "list at least one desire dimension");
    }
    let mut dims = HashSet::new();
    for (i, d) in s.dimensions.iter().enumerate() {
        if d.name.trim().is_empty() {
            broken.add(format!("dimensions[{i}].name"), "must not be empty");
        }
        if !dims.insert(d.name.as_str()) {
            broken.add(format!("dimensions[{i}].name"), format!("{:?} is listed twice", d.name));
        }
        if d.name == "analysis" {
            broken
                .add(format!("dimensions[{i}].name"), "\"analysis\" is taken: an imagination's analysis has that key");
        }
        if d.description.trim().is_empty() {
            broken.add(format!("dimensions[{i}].description"), "must not be empty");
        }
    }
    if s.participants.is_empty() {
        broken.add("participants", "list at least one participant");
    }
    let mut names = HashSet::new();
    for (i, p) in s.participants.iter().enumerate() {
        let key = format!("participants[{i}]");
        if !names.insert(p.name.as_str()) {
            broken.add(format!("{key}.name"), format!("{:?} is listed twice", p.name.as_str()));
        }
        match p.kind {
            AgentKind::Npc => npc(p, &key, broken),
            _ => {
                for dim in p.traits.keys() {
                    if !dims.contains(dim.as_str()) {
                        unknown_dimension(broken, format!("{key}.traits.{dim}"), dim, &dims);
                    }
                }
                for (dim, v) in &p.initial {
                    if !dims.contains(dim.as_str()) {
                        unknown_dimension(broken, format!("{key}.initial.{dim}"), dim, &dims);
                    }
                    if !(0..=10).contains(v) {
                        broken.add(format!("{key}.initial.{dim}"), "must be between 0 and 10");
                    }
                }
            }
        }
    }
}

fn unknown_dimension(broken: &mut Broken, key: String, dim: &str, dims: &HashSet<&str>) {
    let mut known: Vec<_> = dims.iter().copied().collect();
    known.sort_unstable();
    broken.add(key, format!("{dim:?} is not a dimension of this scenario (known: {})", known.join(", ")));
}

/// The rules of an NPC, in a scenario (`key` is its place there) or in its own file (`key` empty).
pub(crate) fn npc(p: &Participant, key: &str, broken: &mut Broken) {
    let at = |field: &str| {
        if key.is_empty() {
            field.to_owned()
        } else {
            format!("{key}.{field}")
        }
    };
    if p.kind != AgentKind::Npc {
        broken.add(at("kind"), "an NPC file must say kind = \"npc\"");
    }
    if p.profile.trim().is_empty() {
        broken.add(at("profile"), "an NPC needs a profile");
    }
    if !p.traits.is_empty() || !p.initial.is_empty() {
        broken.add(at("traits"), "NPCs have no desire values; remove traits and initial");
    }
}
