//! The evaluator's model, set apart from the agents' (`--judge-llm`, `--judge-model`, `--judge-base-url`):
//! it assigns action categories, rewrites sequences and judges them. Its answers go through the llm crate's
//! client and completion cache like every other completion.

use crate::error::EvalError;
use llm::client::ClientOptions;
use llm::{Backend, BackendKind, CompletionCache, LlmClient};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// Command-line options of the evaluator's model (the `--llm`/`--model`/`--base-url` trio of the agents,
/// prefixed `judge-` so one command line can name both).
#[derive(Debug, Clone, clap::Args)]
pub struct EvaluatorArgs {
    /// The evaluator's backend: embedded (no server), openai (any OpenAI-compatible server), ollama.
    #[arg(long = "judge-llm", value_enum, default_value = "embedded")]
    pub backend: BackendKind,
    /// The evaluator's server URL (openai: ending in /v1; ollama: the server root).
    #[arg(long = "judge-base-url")]
    pub base_url: Option<String>,
    /// The evaluator's model name as its server knows it.
    #[arg(long = "judge-model")]
    pub model: Option<String>,
    /// The evaluator's sampling temperature (default: 0.5 for servers, 0 for the embedded model).
    #[arg(long = "judge-temperature")]
    pub temperature: Option<f32>,
    /// Environment variable holding the evaluator server's API key (if set).
    #[arg(long = "judge-api-key-env", default_value = "OPENAI_API_KEY")]
    pub api_key_env: String,
    /// Seconds to wait for one of the evaluator's answers.
    #[arg(long = "judge-timeout-secs", default_value_t = 300)]
    pub timeout_secs: u64,
    /// The evaluator's calls in flight at once (the embedded model decodes them together).
    #[arg(long = "judge-concurrency", default_value_t = 4)]
    pub concurrency: usize,
    /// Completion cache directory (default: DIR/cache of the first directory).
    #[arg(long)]
    pub cache_dir: Option<PathBuf>,
    /// Answer only from the completion cache; a miss is an error.
    #[arg(long)]
    pub replay: bool,
    /// Where the embedded model lives (default: $D2A_MODEL_DIR, else ./models).
    #[arg(long, env = "D2A_MODEL_DIR")]
    pub model_dir: Option<PathBuf>,
}

/// The evaluator's backend, loaded once, handing out clients with their own sampling seeds (so the K
/// comparisons of a pair are K samples, each cached under its own key).
#[derive(Clone)]
pub struct Evaluator {
    backend: Arc<dyn Backend>,
    options: ClientOptions,
}

impl Evaluator {
    /// Builds the backend the options describe; the cache defaults to `default_cache`.
    pub fn new(args: &EvaluatorArgs, default_cache: &Path) -> Result<Self, EvalError> {
        let timeout = Duration::from_secs(args.timeout_secs);
        let backend = llm::build_backend(
            args.backend,
            args.base_url.as_deref(),
            args.model.as_deref(),
            &args.api_key_env,
            timeout,
            args.model_dir.as_deref(),
            args.concurrency,
        )?;
        let options = ClientOptions {
            timeout,
            concurrency: args.backend.concurrency(args.concurrency),
            temperature: args.temperature.unwrap_or(args.backend.default_temperature()),
            cache: Some(CompletionCache::new(args.cache_dir.clone().unwrap_or_else(|| default_cache.to_owned()))),
            replay: args.replay,
            // A categorisation or verdict still unusable after its re-ask is left out of the results: a rerun
            // must ask the model again rather than replay the same failure.
            cache_unusable: false,
            ..ClientOptions::default()
        };
        Ok(Self { backend, options })
    }

    /// A client on a backend given directly (tests, or callers with a backend of their own).
    pub fn from_backend(backend: Arc<dyn Backend>, options: ClientOptions) -> Self {
        Self { backend, options }
    }

    /// A client sampling with `seed`.
    pub fn client(&self, seed: u64) -> LlmClient {
        LlmClient::new(self.backend.clone(), ClientOptions { seed: Some(seed), ..self.options.clone() })
    }

    /// Calls in flight at once.
    pub fn concurrency(&self) -> usize {
        self.options.concurrency.max(1)
    }
}

/// A seed derived from labels, stable across runs and platforms (FNV-1a), so the evaluator's samples are
/// reproducible and cached.
pub fn seed_of(parts: &[&str]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for p in parts {
        for b in p.bytes().chain(std::iter::once(0)) {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}
