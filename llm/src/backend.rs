//! The one trait every model backend implements.

use crate::request::ChatRequest;
use async_trait::async_trait;

/// A completion as the backend returned it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RawCompletion {
    /// The generated text.
    pub text: String,
    /// Prompt tokens, when the backend reports them.
    pub prompt_tokens: Option<u64>,
    /// Completion tokens, when the backend reports them.
    pub completion_tokens: Option<u64>,
}

/// Why a backend call failed, split by whether trying again can help.
#[derive(Debug, Clone, thiserror::Error)]
pub enum BackendError {
    /// 429, 5xx, a timeout, a refused or reset connection, a truncated body: worth retrying.
    #[error("{0}")]
    Transient(String),
    /// The request itself is wrong (4xx other than 429, bad model name): retrying cannot help.
    #[error("{0}")]
    Permanent(String),
}

impl BackendError {
    /// True when a retry may succeed.
    pub fn is_transient(&self) -> bool {
        matches!(self, Self::Transient(_))
    }
}

/// A language model reachable somehow: over HTTP or in this process.
#[async_trait]
pub trait Backend: Send + Sync {
    /// Names backend and model, e.g. `openai:gpt-4o@http://host/v1`; part of every cache key.
    fn id(&self) -> String;

    /// One chat completion, no retries: the client adds those.
    async fn chat(&self, request: &ChatRequest) -> Result<RawCompletion, BackendError>;
}
