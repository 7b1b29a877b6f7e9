//! Errors of the Game Master.

use std::path::PathBuf;

/// Why the GM stopped.
#[derive(Debug, thiserror::Error)]
pub enum GmError {
    /// The bus could not be used.
    #[error(transparent)]
    Bus(#[from] bus_schema::BusError),
    /// The language model gave no usable answer.
    #[error(transparent)]
    Llm(#[from] llm::LlmError),
    /// Writing the run's files failed (a full disk, a read-only directory): the run stops rather than lose data.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The journal could not be written or does not fit this run.
    #[error("journal: {0}")]
    Journal(String),
    /// Shutdown was requested before the run finished.
    #[error("interrupted before the run finished")]
    Interrupted,
    /// A prompt template failed to render (a bug in a template file).
    #[error("prompt template {name}: {message}")]
    Template {
        /// The template.
        name: &'static str,
        /// What minijinja said.
        message: String,
    },
}

impl From<journal::JournalError> for GmError {
    fn from(e: journal::JournalError) -> Self {
        Self::Journal(e.to_string())
    }
}

impl GmError {
    /// Wraps a zenoh failure.
    pub(crate) fn zenoh(e: impl std::fmt::Display) -> Self {
        Self::Bus(bus_schema::BusError::Zenoh(e.to_string()))
    }
}
