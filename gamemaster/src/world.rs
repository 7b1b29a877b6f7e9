//! The GM's record of the world across steps: where each participant is, what they have with them or use,
//! lasting changes to the place (a facility occupied, used up, closed), and the public log of what happened.
//!
//! Derived only from journaled resolutions (and the scenario's starting places), so a restarted GM shows
//! every resolution exactly the world the dead one would have. Each resolution is shown what matters to it:
//! the people its action involves (the actor and anyone it names) first, and the events that mention them.

use bus_schema::{Outcome, ParticipantName, PurposeUsage};
use scenario::Scenario;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Most lasting changes shown to one resolution (the newest).
const CHANGES_SHOWN: usize = 8;
/// Most characters of earlier events shown to one resolution (the newest that fit).
const EVENTS_CHARS: usize = 1500;
/// Most people listed by place in one resolution (those involved always are).
const PEOPLE_SHOWN: usize = 12;

/// What one resolution adds to the world record, beside its outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldNote {
    /// Whose action it was.
    pub agent: ParticipantName,
    /// Where the actor is at the end of the step (empty: unchanged).
    pub place: String,
    /// What the actor has with them or is using at the end of the step: None leaves the record as it was,
    /// an empty text says nothing.
    pub holding: Option<String>,
    /// A lasting change to the place the action caused (empty: none).
    pub change: String,
    /// How the model served this resolution (calls, re-asks, fallbacks). Not part of the world: it goes
    /// to the actor's trace record, so every run shows how well the GM's model served it.
    pub usage: Vec<PurposeUsage>,
}

impl WorldNote {
    /// A note that changes nothing (an empty action, a resolution that says nothing of the world).
    pub fn unchanged(agent: ParticipantName) -> Self {
        Self { agent, place: String::new(), holding: None, change: String::new(), usage: Vec::new() }
    }
}

/// The world as the GM knows it.
#[derive(Debug, Clone, Default)]
pub struct World {
    places: BTreeMap<ParticipantName, String>,
    holding: BTreeMap<ParticipantName, String>,
    changes: Vec<String>,
    log: Vec<String>,
}

/// What a resolution is shown of the world.
#[derive(Debug, Clone, Default, Serialize)]
pub struct WorldView {
    /// "Bob: at the beverage stands, holding a lemonade", the people involved first.
    pub people: Vec<String>,
    /// Lasting changes, time-stamped, oldest first.
    pub changes: Vec<String>,
    /// Earlier events that mention the people involved, time-stamped, oldest first.
    pub events: Vec<String>,
}

impl World {
    /// The world at the start: the scenario's starting places.
    pub fn new(scenario: &Scenario) -> Self {
        let places = scenario
            .participants
            .iter()
            .filter(|p| !p.location.trim().is_empty())
            .map(|p| (p.name.clone(), p.location.trim().to_owned()))
            .collect();
        Self { places, ..Self::default() }
    }

    /// Records one step's resolutions, made at `at` (the step's start label).
    pub fn apply(&mut self, at: &str, outcomes: &[Outcome], notes: &[WorldNote]) {
        for o in outcomes.iter().filter(|o| !o.action.is_empty()) {
            self.log.push(format!("[{at}] {}", o.text));
        }
        for n in notes {
            if !n.place.trim().is_empty() {
                self.places.insert(n.agent.clone(), n.place.trim().to_owned());
            }
            match n.holding.as_deref().map(str::trim) {
                None => {}
                Some("") => {
                    self.holding.remove(&n.agent);
                }
                Some(h) => {
                    self.holding.insert(n.agent.clone(), h.to_owned());
                }
            }
            if !n.change.trim().is_empty() {
                self.changes.push(format!("[{at}] {}", n.change.trim()));
            }
        }
    }

    /// What matters to resolving `agent`'s `action` among `roster`.
    pub fn view(&self, agent: &ParticipantName, action: &str, roster: &[ParticipantName]) -> WorldView {
        let involved: Vec<&ParticipantName> = roster.iter().filter(|n| *n == agent || n.is_named_in(action)).collect();
        let others = roster.iter().filter(|n| !involved.contains(n));
        let people =
            involved.iter().copied().chain(others).take(PEOPLE_SHOWN.max(involved.len())).map(|n| self.describe(n));
        let mut events: Vec<String> = Vec::new();
        let mut used = 0;
        for line in self.log.iter().rev() {
            if !involved.iter().any(|n| n.is_named_in(line)) {
                continue;
            }
            used += line.chars().count();
            if used > EVENTS_CHARS {
                break;
            }
            events.push(line.clone());
        }
        events.reverse();
        let skip = self.changes.len().saturating_sub(CHANGES_SHOWN);
        WorldView { people: people.collect(), changes: self.changes[skip..].to_vec(), events }
    }

    fn describe(&self, name: &ParticipantName) -> String {
        let place = self.places.get(name).map_or("whereabouts not known yet".to_owned(), |p| format!("at {p}"));
        match self.holding.get(name) {
            Some(h) => format!("{name}: {place}, with {h}"),
            None => format!("{name}: {place}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn name(n: &str) -> ParticipantName {
        ParticipantName::new(n).unwrap()
    }

    fn outcome(agent: &str, text: &str) -> Outcome {
        Outcome { step: 1, agent: name(agent), action: "something".into(), text: text.into(), failed: false }
    }

    #[test]
    fn places_and_holdings_carry_over_and_the_involved_come_first() {
        let mut w = World::default();
        w.apply(
            "09:00 AM",
            &[outcome("Bob", "Bob walks to the beverage stands."), outcome("Charlie", "Charlie takes photos.")],
            &[
                WorldNote {
                    place: "the beverage stands".into(),
                    holding: Some("a lemonade".into()),
                    ..WorldNote::unchanged(name("Bob"))
                },
                WorldNote {
                    place: "the photo booths".into(),
                    change: "the photo booth is busy".into(),
                    ..WorldNote::unchanged(name("Charlie"))
                },
            ],
        );
        let roster = [name("Alice"), name("Bob"), name("Charlie")];
        let v = w.view(&name("Alice"), "Dance with Bob on the dance floor", &roster);
        assert_eq!(v.people[0], "Alice: whereabouts not known yet");
        assert_eq!(v.people[1], "Bob: at the beverage stands, with a lemonade");
        assert_eq!(v.events, ["[09:00 AM] Bob walks to the beverage stands."], "only events of those involved");
        assert_eq!(v.changes, ["[09:00 AM] the photo booth is busy"]);
        // A note that changes nothing keeps the place and what is held; an empty holding says "nothing".
        w.apply("09:20 AM", &[], &[WorldNote::unchanged(name("Bob"))]);
        assert_eq!(w.view(&name("Bob"), "rest", &roster).people[0], "Bob: at the beverage stands, with a lemonade");
        w.apply("09:40 AM", &[], &[WorldNote { holding: Some(String::new()), ..WorldNote::unchanged(name("Bob")) }]);
        assert_eq!(w.view(&name("Bob"), "rest", &roster).people[0], "Bob: at the beverage stands");
    }
}
