//! Command-line options for the model, shared by every process that calls one.

use crate::cache::CompletionCache;
use crate::client::{ClientOptions, LlmClient};
use crate::embedded::{EmbeddedBackend, EmbeddedOptions};
use crate::error::LlmError;
use crate::ollama::OllamaBackend;
use crate::openai::OpenAiBackend;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// Which backend answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendKind {
    /// SmolLM2-135M-Instruct in this process; no server needed.
    Embedded,
    /// Any OpenAI-compatible chat-completions server (vLLM, llama.cpp server, LM Studio, hosted APIs).
    Openai,
    /// Ollama's native API.
    Ollama,
}

/// The model options of `d2a-gm` and `d2a-agent` (and, passed through, of `d2a run`).
#[derive(Debug, Clone, clap::Args)]
pub struct LlmArgs {
    /// Which backend answers.
    #[arg(long = "llm", value_enum, default_value = "embedded")]
    pub backend: BackendKind,
    /// Server URL: for openai the base ending in /v1, for ollama the server root.
    #[arg(long)]
    pub base_url: Option<String>,
    /// Model name as the server knows it.
    #[arg(long)]
    pub model: Option<String>,
    /// Environment variable holding the API key sent as a bearer token (if set).
    #[arg(long, default_value = "OPENAI_API_KEY")]
    pub api_key_env: String,
    /// Seconds to wait for one model answer.
    #[arg(long, default_value_t = 300)]
    pub llm_timeout_secs: u64,
    /// Retries of a failed call (429, 5xx, timeouts, connection errors).
    #[arg(long, default_value_t = 4)]
    pub llm_retries: usize,
    /// Retries this process may make over all its calls together; once spent, a failing call fails at once.
    #[arg(long, default_value_t = 100)]
    pub llm_retry_budget: usize,
    /// Model calls in flight at once from this process. 16 lets a step's independent calls (ten ratings,
    /// then ten checks; three imaginations) all go out together, so the step waits for its chain of
    /// dependent calls, not for queues: at 4 the ratings went in three waves. A server that serves fewer at
    /// once queues the rest itself; the embedded model decodes this many together (at most 16; 1 serves
    /// its calls one after another).
    #[arg(long, default_value_t = 16)]
    pub llm_concurrency: usize,
    /// Sampling temperature; 0 is greedy. Default: 0.5 for servers (the reference's), 0 for the embedded
    /// model (greedy decoding is what keeps the 135M model's answers usable).
    #[arg(long)]
    pub temperature: Option<f32>,
    /// Directory of the persistent completion cache.
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
    /// Answer only from the cache; a miss is an error.
    #[arg(long)]
    pub replay: bool,
    /// Where the embedded model lives (default: $D2A_MODEL_DIR, else ./models).
    #[arg(long, env = "D2A_MODEL_DIR")]
    pub model_dir: Option<PathBuf>,
}

impl BackendKind {
    /// The sampling temperature used unless `--temperature` says otherwise.
    pub fn default_temperature(self) -> f32 {
        match self {
            Self::Embedded => 0.0,
            Self::Openai | Self::Ollama => SERVER_TEMPERATURE,
        }
    }

    /// Calls in flight at once for a wanted number: the embedded model decodes at most
    /// [`EmbeddedOptions::MOST_SEQUENCES`] together, and a call queued behind those would be timed while it
    /// waits, so the client queues it instead (its semaphore's waiting is not timed).
    pub fn concurrency(self, wanted: usize) -> usize {
        match self {
            Self::Embedded => wanted.clamp(1, EmbeddedOptions::MOST_SEQUENCES),
            Self::Openai | Self::Ollama => wanted.max(1),
        }
    }
}

/// The reference implementation's sampling temperature, the default for model servers.
pub const SERVER_TEMPERATURE: f32 = 0.5;

/// The backend a kind and its options describe, with each kind's default URL, model and model directory:
/// one place for the agents' client and the evaluator's, which take their options from different flags.
pub fn build_backend(
    kind: BackendKind,
    base_url: Option<&str>,
    model: Option<&str>,
    api_key_env: &str,
    timeout: Duration,
    model_dir: Option<&Path>,
    concurrency: usize,
) -> Result<Arc<dyn crate::Backend>, LlmError> {
    let api_key = std::env::var(api_key_env).ok().filter(|k| !k.is_empty());
    Ok(match kind {
        BackendKind::Openai => Arc::new(OpenAiBackend::new(
            base_url.unwrap_or("http://127.0.0.1:8080/v1"),
            model.unwrap_or("default"),
            api_key,
            timeout,
        )?),
        BackendKind::Ollama => Arc::new(OllamaBackend::new(
            base_url.unwrap_or("http://127.0.0.1:11434"),
            model.unwrap_or("smollm2:135m"),
            timeout,
        )?),
        BackendKind::Embedded => Arc::new(EmbeddedBackend::load_with(
            model_dir.unwrap_or(Path::new("models")),
            EmbeddedOptions { sequences: kind.concurrency(concurrency), ..EmbeddedOptions::default() },
        )?),
    })
}

impl LlmArgs {
    /// Builds the client these options describe; `seed` makes sampling reproducible.
    pub fn build(&self, seed: u64) -> Result<LlmClient, LlmError> {
        let timeout = Duration::from_secs(self.llm_timeout_secs);
        let backend = build_backend(
            self.backend,
            self.base_url.as_deref(),
            self.model.as_deref(),
            &self.api_key_env,
            timeout,
            self.model_dir.as_deref(),
            self.llm_concurrency,
        )?;
        let options = ClientOptions {
            timeout,
            max_retries: self.llm_retries,
            retry_budget: self.llm_retry_budget,
            concurrency: self.backend.concurrency(self.llm_concurrency),
            temperature: self.temperature.unwrap_or(self.backend.default_temperature()),
            seed: Some(seed),
            cache: self.cache_dir.clone().map(CompletionCache::new),
            replay: self.replay,
            small_model: self.backend == BackendKind::Embedded,
            ..ClientOptions::default()
        };
        Ok(LlmClient::new(backend, options))
    }
}
