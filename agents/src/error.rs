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
    /// A live GM was on the bus but no usable reply of it to the join request came for the whole wait (a GM
    /// of another schema version, or one that is stuck).
    #[error(
        "a live GM is on the bus but no usable reply of it to the join request came in {waited_secs} s (a GM of \
         another d2a version, or a stuck one? any warning above says what was wrong with a reply)"
    )]
    JoinUnanswered {
        /// How long it waited.
        waited_secs: u64,
    },
    /// No router at `--connect` accepted the session within the participant's wait (`--gm-wait-secs`): a
    /// wrong endpoint, a router that never came up, or one refusing this participant's credential.
    #[error(
        "no router at {endpoints} accepted this participant's session within {waited_secs} s (none is listening \
         there, or it refused this participant's credential); leaving (check --connect and --credentials; \
         --gm-wait-secs sets the wait, 0 waits for ever)"
    )]
    NoRouter {
        /// The endpoints tried, as given.
        endpoints: String,
        /// How long it waited.
        waited_secs: u64,
    },
    /// The configuration does not fit the scenario.
    #[error("{0}")]
    Config(String),
}
