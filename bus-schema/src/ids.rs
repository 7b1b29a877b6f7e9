//! Ids that end up inside key expressions. Each is a newtype that can only be built from a valid string,
//! so no participant can subscribe to or publish on a key it did not mean (`*`, `/`, `$` are refused).

use serde::{Deserialize, Deserializer, Serialize};
use std::fmt;

/// Why a string cannot be used as an id.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdError {
    /// The string was empty.
    #[error("{kind} must not be empty")]
    Empty {
        /// Which kind of id was being built.
        kind: &'static str,
    },
    /// The string was longer than [`MAX_ID_LEN`].
    #[error("{kind} {value:?} is longer than {MAX_ID_LEN} characters")]
    TooLong {
        /// Which kind of id was being built.
        kind: &'static str,
        /// The offending value.
        value: String,
    },
    /// The string held a character outside `[A-Za-z0-9_-]`.
    #[error("{kind} {value:?} may only contain ASCII letters, digits, '-' and '_' (found {bad:?})")]
    BadChar {
        /// Which kind of id was being built.
        kind: &'static str,
        /// The offending value.
        value: String,
        /// The first character that is not allowed.
        bad: char,
    },
}

/// Longest id accepted; keeps key expressions short and log lines readable.
pub const MAX_ID_LEN: usize = 64;

fn check(kind: &'static str, value: &str) -> Result<(), IdError> {
    if value.is_empty() {
        return Err(IdError::Empty { kind });
    }
    if value.len() > MAX_ID_LEN {
        return Err(IdError::TooLong { kind, value: value.to_owned() });
    }
    if let Some(bad) = value.chars().find(|c| !(c.is_ascii_alphanumeric() || *c == '-' || *c == '_')) {
        return Err(IdError::BadChar { kind, value: value.to_owned(), bad });
    }
    Ok(())
}

macro_rules! validated_id {
    ($(#[$doc:meta])* $name:ident, $kind:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
        #[serde(transparent)]
        pub struct $name(String);

        impl $name {
            /// Builds the id, refusing anything that could not stand alone as one key-expression chunk.
            pub fn new(value: impl Into<String>) -> Result<Self, IdError> {
                let value = value.into();
                check($kind, &value)?;
                Ok(Self(value))
            }

            /// The id as it appears in key expressions.
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl std::str::FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                Self::new(s)
            }
        }

        // Deserialisation validates too: an id read off the wire is as trustworthy as one typed by hand.
        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = String::deserialize(d)?;
                Self::new(s).map_err(serde::de::Error::custom)
            }
        }
    };
}

validated_id!(
    /// One simulation run; every key of the run lives under `d2a/<run>/`.
    RunId,
    "run id"
);
validated_id!(
    /// A participant (agent or NPC) as named in the scenario, e.g. `Alice`.
    ParticipantName,
    "participant name"
);
validated_id!(
    /// One incarnation of a process, so a restart shows as a new liveliness token.
    InstanceId,
    "instance id"
);

impl ParticipantName {
    /// Whether `text` names this participant as a whole word (case-insensitive): how the GM tells who an
    /// action is addressed to, and how an agent avoids naming a companion twice.
    pub fn is_named_in(&self, text: &str) -> bool {
        let name = self.0.to_lowercase();
        text.to_lowercase().split(|c: char| !c.is_alphanumeric()).any(|w| w == name)
    }
}

/// The kind of process behind a liveliness token.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Role {
    /// The Game Master.
    Gm,
    /// A participant: D2A agent or NPC.
    Agent,
}

impl Role {
    /// The chunk used in `alive/<role>/...` keys.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Gm => "gm",
            Role::Agent => "agent",
        }
    }
}

/// Names one action of one participant in one step, so a re-sent action is recognised and ignored.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ActionId {
    /// The run the action belongs to.
    pub run: RunId,
    /// Who acts.
    pub agent: ParticipantName,
    /// The step (1-based) the action answers.
    pub step: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_plain_names_and_refuses_key_syntax() {
        assert!(ParticipantName::new("Alice").is_ok());
        assert!(RunId::new("run-2026_12").is_ok());
        for bad in ["", "a/b", "a*", "$x", "a b", "é"] {
            assert!(ParticipantName::new(bad).is_err(), "{bad:?} should be refused");
        }
        assert!(matches!(RunId::new("x".repeat(65)), Err(IdError::TooLong { .. })));
    }

    #[test]
    fn deserialising_validates() {
        let err = serde_json::from_str::<ParticipantName>("\"a/b\"").unwrap_err();
        assert!(err.to_string().contains("may only contain"), "{err}");
    }
}
