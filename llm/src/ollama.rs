//! Ollama's native chat API (`POST <base>/api/chat`), with `format` = the JSON schema.

use crate::backend::{Backend, BackendError, RawCompletion};
use crate::error::LlmError;
use crate::openai::{http_client, parse_url, post_json};
use crate::request::ChatRequest;
use async_trait::async_trait;
use serde_json::json;
use std::time::Duration;

/// An Ollama server.
#[derive(Debug, Clone)]
pub struct OllamaBackend {
    http: reqwest::Client,
    base_url: String,
    /// `<base_url>/api/chat`, parsed once (not for every call).
    chat_url: reqwest::Url,
    model: String,
}

impl OllamaBackend {
    /// A backend for the server at `base_url` (e.g. `http://127.0.0.1:11434`) and `model`.
    pub fn new(base_url: &str, model: &str, timeout: Duration) -> Result<Self, LlmError> {
        let base_url = base_url.trim_end_matches('/').to_owned();
        Ok(Self {
            http: http_client(timeout)?,
            chat_url: parse_url(&format!("{base_url}/api/chat"), &base_url)?,
            base_url,
            model: model.to_owned(),
        })
    }
}

#[async_trait]
impl Backend for OllamaBackend {
    fn id(&self) -> String {
        format!("ollama:{}@{}", self.model, self.base_url)
    }

    async fn chat(&self, request: &ChatRequest) -> Result<RawCompletion, BackendError> {
        let mut options = json!({ "temperature": request.temperature, "num_predict": request.max_tokens });
        if let Some(seed) = request.seed {
            options["seed"] = json!(seed);
        }
        let mut body =
            json!({ "model": self.model, "messages": request.messages, "stream": false, "options": options });
        if let Some(schema) = &request.schema {
            body["format"] = schema.schema.clone();
        }
        let url = &self.chat_url;
        let answer = post_json(&self.http, url, None, &body).await?;
        let text = answer["message"]["content"]
            .as_str()
            .ok_or_else(|| BackendError::Transient(format!("{url}: answer has no message.content")))?
            .to_owned();
        Ok(RawCompletion {
            text,
            prompt_tokens: answer["prompt_eval_count"].as_u64(),
            completion_tokens: answer["eval_count"].as_u64(),
        })
    }
}
