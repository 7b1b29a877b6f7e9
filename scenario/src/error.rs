//! What can be wrong with a scenario file.

use std::fmt;
use std::path::Path;

/// One thing wrong in a scenario or NPC file: the key, and the line when the file shows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// 1-based line in the file, when known.
    pub line: Option<usize>,
    /// Dotted path of the offending key, e.g. `participants[0].traits.hungr` (empty for a syntax error).
    pub key: String,
    /// What is wrong, in TOML's terms ("a whole number", "a list"), not Rust's.
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(line) = self.line {
            write!(f, "line {line}: ")?;
        }
        if !self.key.is_empty() {
            write!(f, "key `{}`: ", self.key)?;
        }
        f.write_str(&self.message)
    }
}

/// A scenario or NPC file that cannot be used, with every problem found in it.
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
    /// The file is not a usable scenario: every problem found (not only the first), so one edit fixes all.
    #[error("{}", render(path, problems))]
    Invalid {
        /// The file (empty for in-memory text).
        path: String,
        /// Everything wrong, in the order of the file.
        problems: Vec<Problem>,
    },
}

fn render(path: &str, problems: &[Problem]) -> String {
    let prefix = if path.is_empty() { String::new() } else { format!("{path}: ") };
    match problems {
        [one] => format!("{prefix}{one}"),
        many => {
            let mut text = format!("{prefix}{} problems:", many.len());
            for p in many {
                text.push_str(&format!("\n  {p}"));
            }
            text
        }
    }
}

impl ScenarioError {
    /// Every problem, for callers that list them.
    pub fn problems(&self) -> &[Problem] {
        match self {
            Self::Invalid { problems, .. } => problems,
            Self::Read { .. } => &[],
        }
    }

    pub(crate) fn in_file(self, file: &Path) -> Self {
        match self {
            Self::Invalid { problems, .. } => Self::Invalid { path: file.display().to_string(), problems },
            other => other,
        }
    }
}
