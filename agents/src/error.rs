//! Errors of a participant process.

/// Why a participant stopped.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// The bus could not be used.
    #[error(transparent)]
    Bus(#[from] bus_schema::BusError),
    /// The language model gave no usable answer.
    #[error(transparent)]
    Llm(#[from] llm::LlmError),
    /// A prompt template failed to render (a bug in a template file).
    #[error("prompt template {name}: {message}")]
    Template {
        /// The template.
        name: &'static str,
        /// What minijinja said.
        message: String,
    },
    /// The participant's journal could not be written (a full disk, a read-only directory).
    #[error(transparent)]
    Journal(#[from] journal::JournalError),
    /// The GM refused to let this participant join.
    #[error("the GM refused the join: {0}")]
    JoinRefused(String),
    /// No live GM was on the bus for the participant's whole wait (`--gm-wait-secs`): the GM is gone and was
    /// not restarted, or this process lost its router.
    #[error(
        "no live GM on the bus for {waited_secs} s (it never came or is gone, or this process lost its router); leaving \
         (--gm-wait-secs sets the wait, 0 waits for ever)"
    )]
    NoGm {
        /// How long it waited.
        waited_secs: u64,
    },
    /// The configuration does not fit the scenario.
    #[error("{0}")]
    Config(String),
}
