//! Errors of the language-model layer.

/// Why a call through [`crate::LlmClient`] gave no usable answer.
#[derive(Debug, thiserror::Error)]
pub enum LlmError {
    /// The backend kept failing after every retry.
    #[error("{purpose} call to {backend} failed after {attempts} attempt(s): {message}")]
    Backend {
        /// The purpose label of the call.
        purpose: &'static str,
        /// The backend id.
        backend: String,
        /// Attempts made.
        attempts: u32,
        /// The last error.
        message: String,
    },
    /// The answer did not match the requested format, even after a re-ask.
    #[error("{purpose} answer is not in the requested format ({reason}); answer was: {answer:.300}")]
    Malformed {
        /// The purpose label of the call.
        purpose: &'static str,
        /// What was wrong.
        reason: String,
        /// The last answer received.
        answer: String,
    },
    /// `--replay` is on and the cache has no answer for this call.
    #[error("replay: no cached answer for this {purpose} call (key {key}); run once without --replay to record it")]
    ReplayMiss {
        /// The purpose label of the call.
        purpose: &'static str,
        /// The cache key.
        key: String,
    },
    /// The process spent its whole retry budget (see `ClientOptions::retry_budget`): the backend has been
    /// failing for a while, so calls fail at once instead of piling up more waits.
    #[error(
        "{purpose} call to {backend} failed and this process's retry budget of {budget} retries is spent: {message}"
    )]
    RetryBudget {
        /// The purpose label of the call.
        purpose: &'static str,
        /// The backend id.
        backend: String,
        /// The budget that was spent.
        budget: usize,
        /// The last error.
        message: String,
    },
    /// The backend could not be set up (bad URL, missing model file).
    #[error("cannot set up the language model: {0}")]
    Setup(String),
}
