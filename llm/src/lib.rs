//! The language-model layer shared by the Game Master and the agents.
//!
//! [`LlmClient`] is what callers use: it adds to any [`Backend`] a per-call purpose label, a timeout,
//! bounded retries with backoff and jitter, a concurrency limit, strict-then-lenient parsing of structured
//! answers with one re-ask, per-purpose accounting, and a persistent content-keyed cache.

mod backend;
mod cache;
pub mod client;
mod config;
pub mod embedded;
mod error;
mod ollama;
mod openai;
mod parse;
mod request;
pub mod small;
mod usage;

pub use backend::{Backend, BackendError, RawCompletion};
pub use cache::CompletionCache;
pub use client::LlmClient;
pub use config::{build_backend, BackendKind, LlmArgs};
pub use error::LlmError;
pub use ollama::OllamaBackend;
pub use openai::{OpenAiBackend, StructuredFormat, MAX_BODY_BYTES};
pub use parse::{
    content_problem, copied_from, extract_json, is_placeholder, placeholder_fragment, regex_literal, slotless_pattern,
    tells_of,
};
pub use request::{ChatMessage, ChatRequest, Purpose, Role, Schema};
pub use usage::{usage_delta, Accounting, Served};
