//! Who perceives what. At the party everyone present sees what the others do; someone addressed by name
//! perceives it as directed at them, so they can respond on their next turn.

use bus_schema::{Outcome, ParticipantName};

/// What `me` perceives of the others' outcomes in a step that started at `start`.
pub fn perceptions(me: &ParticipantName, start: &str, outcomes: &[Outcome]) -> Vec<String> {
    outcomes
        .iter()
        .filter(|o| &o.agent != me && !o.action.is_empty())
        .map(|o| {
            if me.is_named_in(&o.action) || me.is_named_in(&o.text) {
                format!("[{start}] {} turned to you ({me}): \"{}\". {}", o.agent, o.action, o.text)
            } else {
                format!("[{start}] {}", o.text)
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(agent: &str, action: &str, text: &str) -> Outcome {
        Outcome {
            step: 1,
            agent: ParticipantName::new(agent).unwrap(),
            action: action.into(),
            text: text.into(),
            failed: false,
        }
    }

    #[test]
    fn addressed_participants_perceive_it_as_directed_at_them() {
        let charlie = ParticipantName::new("Charlie").unwrap();
        let outs = [
            outcome("Alice", "Ask Charlie about his camera", "Alice chats with Charlie."),
            outcome("Bob", "Greet guests", "Bob greets guests."),
            outcome("Charlie", "Take photos", "Charlie takes photos."),
        ];
        let p = perceptions(&charlie, "09:00 AM", &outs);
        assert_eq!(p.len(), 2);
        assert!(p[0].contains("Alice turned to you (Charlie)"), "{}", p[0]);
        assert_eq!(p[1], "[09:00 AM] Bob greets guests.");
        assert!(!charlie.is_named_in("Charlies"));
    }
}
