//! OpenAI-compatible chat completions (`POST <base>/chat/completions`), with JSON-schema structured output.

use crate::backend::{Backend, BackendError, RawCompletion};
use crate::error::LlmError;
use crate::request::ChatRequest;
use async_trait::async_trait;
use serde_json::json;
use std::time::Duration;

/// A server speaking the OpenAI chat-completions API: vLLM, llama.cpp server, LM Studio, hosted APIs.
#[derive(Debug, Clone)]
pub struct OpenAiBackend {
    http: reqwest::Client,
    base_url: String,
    model: String,
    api_key: Option<String>,
}

impl OpenAiBackend {
    /// A backend for `base_url` (ending in `/v1`) and `model`.
    pub fn new(base_url: &str, model: &str, api_key: Option<String>, timeout: Duration) -> Result<Self, LlmError> {
        reqwest::Url::parse(base_url).map_err(|e| LlmError::Setup(format!("--base-url {base_url:?}: {e}")))?;
        Ok(Self {
            http: http_client(timeout)?,
            base_url: base_url.trim_end_matches('/').to_owned(),
            model: model.to_owned(),
            api_key,
        })
    }
}

/// The HTTP client both server backends use: the whole-call timeout is the client's, this one is a backstop.
pub(crate) fn http_client(timeout: Duration) -> Result<reqwest::Client, LlmError> {
    reqwest::Client::builder()
        .timeout(timeout + Duration::from_secs(5))
        .connect_timeout(Duration::from_secs(10))
        .build()
        .map_err(|e| LlmError::Setup(format!("HTTP client: {e}")))
}

/// Sorts an HTTP failure into retryable or not.
pub(crate) fn classify(status: reqwest::StatusCode, body: &str) -> BackendError {
    let message = format!("HTTP {status}: {}", body.chars().take(300).collect::<String>());
    if status.as_u16() == 429 || status.is_server_error() {
        BackendError::Transient(message)
    } else {
        BackendError::Permanent(message)
    }
}

/// Sends a JSON body and returns the parsed JSON answer, classifying every failure.
pub(crate) async fn post_json(
    http: &reqwest::Client,
    url: &str,
    api_key: Option<&str>,
    body: &serde_json::Value,
) -> Result<serde_json::Value, BackendError> {
    let mut req = http.post(url).json(body);
    if let Some(key) = api_key {
        req = req.bearer_auth(key);
    }
    let response = req.send().await.map_err(|e| BackendError::Transient(format!("{url}: {e}")))?;
    let status = response.status();
    let text = response.text().await.map_err(|e| BackendError::Transient(format!("{url}: reading body: {e}")))?;
    if !status.is_success() {
        return Err(classify(status, &text));
    }
    // A body cut off mid-way is a transport fault, worth another attempt.
    serde_json::from_str(&text).map_err(|e| BackendError::Transient(format!("{url}: answer is not JSON ({e})")))
}

#[async_trait]
impl Backend for OpenAiBackend {
    fn id(&self) -> String {
        format!("openai:{}@{}", self.model, self.base_url)
    }

    async fn chat(&self, request: &ChatRequest) -> Result<RawCompletion, BackendError> {
        let mut body = json!({
            "model": self.model,
            "messages": request.messages,
            "max_tokens": request.max_tokens,
            "temperature": request.temperature,
        });
        if let Some(seed) = request.seed {
            body["seed"] = json!(seed);
        }
        if let Some(schema) = &request.schema {
            body["response_format"] = json!({
                "type": "json_schema",
                "json_schema": { "name": schema.name, "schema": schema.schema, "strict": true },
            });
        }
        let url = format!("{}/chat/completions", self.base_url);
        let answer = post_json(&self.http, &url, self.api_key.as_deref(), &body).await?;
        let text = answer["choices"][0]["message"]["content"]
            .as_str()
            .ok_or_else(|| BackendError::Transient(format!("{url}: answer has no choices[0].message.content")))?
            .to_owned();
        Ok(RawCompletion {
            text,
            prompt_tokens: answer["usage"]["prompt_tokens"].as_u64(),
            completion_tokens: answer["usage"]["completion_tokens"].as_u64(),
        })
    }
}
