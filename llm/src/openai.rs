//! OpenAI-compatible chat completions (`POST <base>/chat/completions`), with JSON-schema structured output.

use crate::backend::{Backend, BackendError, RawCompletion};
use crate::error::LlmError;
use crate::request::ChatRequest;
use async_trait::async_trait;
use serde_json::json;
use std::time::Duration;

/// A server speaking the OpenAI chat-completions API: vLLM, llama.cpp server, LM Studio, hosted APIs.
#[derive(Debug)]
pub struct OpenAiBackend {
    http: reqwest::Client,
    base_url: String,
    /// `<base_url>/chat/completions`, parsed once: parsing it for every call was a measurable part of a
    /// call's cost to its caller.
    chat_url: reqwest::Url,
    model: String,
    api_key: Option<String>,
    /// How this server takes a schema, learnt from its refusals (see [`StructuredFormat`]).
    format: std::sync::atomic::AtomicU8,
}

/// How a structured answer is requested. Servers differ: OpenAI and vLLM take `json_schema`;
/// llama-cpp-python's server only takes `json_object` with a `schema`; some take neither.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StructuredFormat {
    /// `response_format: {type: "json_schema", json_schema: {name, schema, strict}}`.
    JsonSchema = 0,
    /// `response_format: {type: "json_object", schema}`.
    JsonObject = 1,
    /// No `response_format`: the schema is only in the prompt, the answer parsed leniently.
    None = 2,
}

impl StructuredFormat {
    fn from_u8(v: u8) -> Self {
        match v {
            0 => Self::JsonSchema,
            1 => Self::JsonObject,
            _ => Self::None,
        }
    }
}

impl OpenAiBackend {
    /// A backend for `base_url` (ending in `/v1`) and `model`.
    pub fn new(base_url: &str, model: &str, api_key: Option<String>, timeout: Duration) -> Result<Self, LlmError> {
        let base_url = base_url.trim_end_matches('/').to_owned();
        Ok(Self {
            http: http_client(timeout)?,
            chat_url: parse_url(&format!("{base_url}/chat/completions"), &base_url)?,
            base_url,
            model: model.to_owned(),
            api_key,
            format: std::sync::atomic::AtomicU8::new(StructuredFormat::JsonSchema as u8),
        })
    }

    /// How structured answers are currently requested from this server.
    pub fn structured_format(&self) -> StructuredFormat {
        StructuredFormat::from_u8(self.format.load(std::sync::atomic::Ordering::Relaxed))
    }
}

/// A server's URL, or an error naming the `--base-url` it came from.
pub(crate) fn parse_url(url: &str, base_url: &str) -> Result<reqwest::Url, LlmError> {
    reqwest::Url::parse(url).map_err(|e| LlmError::Setup(format!("--base-url {base_url:?}: {e}")))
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

/// Largest response body read from a server: a chat answer is a few KiB; a server (or something posing as
/// one) that sends more is refused instead of filling the memory.
pub const MAX_BODY_BYTES: usize = 8 << 20;

/// Reads a response body of at most [`MAX_BODY_BYTES`], chunk by chunk (never trusting Content-Length).
async fn read_body(mut response: reqwest::Response, url: &reqwest::Url) -> Result<String, BackendError> {
    let too_big = || BackendError::Permanent(format!("{url}: the answer is larger than {MAX_BODY_BYTES} bytes"));
    if response.content_length().is_some_and(|n| n > MAX_BODY_BYTES as u64) {
        return Err(too_big());
    }
    let mut body = Vec::new();
    while let Some(chunk) =
        response.chunk().await.map_err(|e| BackendError::Transient(format!("{url}: reading body: {e}")))?
    {
        if body.len() + chunk.len() > MAX_BODY_BYTES {
            return Err(too_big());
        }
        body.extend_from_slice(&chunk);
    }
    String::from_utf8(body).map_err(|e| BackendError::Transient(format!("{url}: the answer is not UTF-8 ({e})")))
}

/// Sends a JSON body and returns the parsed JSON answer, classifying every failure.
pub(crate) async fn post_json(
    http: &reqwest::Client,
    url: &reqwest::Url,
    api_key: Option<&str>,
    body: &serde_json::Value,
) -> Result<serde_json::Value, BackendError> {
    let mut req = http.post(url.clone()).json(body);
    if let Some(key) = api_key {
        req = req.bearer_auth(key);
    }
    let response = req.send().await.map_err(|e| BackendError::Transient(format!("{url}: {e}")))?;
    let status = response.status();
    let text = read_body(response, url).await?;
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
        let url = &self.chat_url;
        let answer = loop {
            let format = self.structured_format();
            if let Some(schema) = &request.schema {
                match format {
                    StructuredFormat::JsonSchema => {
                        body["response_format"] = json!({
                            "type": "json_schema",
                            "json_schema": { "name": schema.name, "schema": schema.schema, "strict": true },
                        })
                    }
                    StructuredFormat::JsonObject => {
                        body["response_format"] = json!({"type": "json_object", "schema": schema.schema})
                    }
                    StructuredFormat::None => {
                        body.as_object_mut().map(|b| b.remove("response_format"));
                    }
                }
            }
            match post_json(&self.http, url, self.api_key.as_deref(), &body).await {
                // A refusal that names response_format is about the form, not the load: step down once.
                Err(e)
                    if request.schema.is_some()
                        && format != StructuredFormat::None
                        && e.to_string().contains("response_format") =>
                {
                    let next = StructuredFormat::from_u8(format as u8 + 1);
                    tracing::warn!(server = %self.base_url, from = ?format, to = ?next, error = %e,
                                   "the server refused this form of structured output; trying the next");
                    let _ = self.format.compare_exchange(
                        format as u8,
                        next as u8,
                        std::sync::atomic::Ordering::Relaxed,
                        std::sync::atomic::Ordering::Relaxed,
                    );
                }
                other => break other?,
            }
        };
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
