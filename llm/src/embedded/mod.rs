//! The embedded default model: SmolLM2-135M-Instruct run in this process, no server needed.

use crate::backend::{Backend, BackendError, RawCompletion};
use crate::error::LlmError;
use crate::request::ChatRequest;
use async_trait::async_trait;
use std::path::Path;

/// SmolLM2-135M-Instruct in-process.
pub struct EmbeddedBackend {}

impl EmbeddedBackend {
    /// Loads the model from `dir`.
    pub fn load(dir: &Path) -> Result<Self, LlmError> {
        Err(LlmError::Setup(format!(
            "the embedded model is not available yet (looked in {}); use --llm openai or --llm ollama",
            dir.display()
        )))
    }
}

#[async_trait]
impl Backend for EmbeddedBackend {
    fn id(&self) -> String {
        "embedded:SmolLM2-135M-Instruct".into()
    }

    async fn chat(&self, _request: &ChatRequest) -> Result<RawCompletion, BackendError> {
        Err(BackendError::Permanent("embedded model not loaded".into()))
    }
}
