//! What can be wrong with a scenario file.

use std::path::Path;

/// A scenario or NPC file that cannot be used, with the key that is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file is not valid TOML for a scenario (the message carries line, column and key).
    #[error("{path}: {message}")]
    Parse {
        /// The file (empty for in-memory text).
        path: String,
        /// toml's description, which names the key and shows the line.
        message: String,
    },
    /// The file parses but a value breaks a rule.
    #[error("{path}{sep}key `{key}`: {message}", sep = if path.is_empty() { "" } else { ": " })]
    Invalid {
        /// The file (empty for in-memory text).
        path: String,
        /// Dotted path of the offending key, e.g. `participants[0].traits.hungr`.
        key: String,
        /// What is wrong with it.
        message: String,
    },
}

impl ScenarioError {
    pub(crate) fn invalid(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid { path: String::new(), key: key.into(), message: message.into() }
    }

    pub(crate) fn in_file(self, file: &Path) -> Self {
        let file = file.display().to_string();
        match self {
            Self::Parse { message, .. } => Self::Parse { path: file, message },
            Self::Invalid { key, message, .. } => Self::Invalid { path: file, key, message },
            other => other,
        }
    }
}
