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
    label: String,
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
        Ok(Self { backend, options, label: args.label() })
    }

    /// A client on a backend given directly (tests, or callers with a backend of their own).
    pub fn from_backend(backend: Arc<dyn Backend>, options: ClientOptions) -> Self {
        Self { backend, options, label: "custom".into() }
    }

    /// Which model this is, as judge.json and the report name it (`openai gpt-4o`, `embedded`).
    pub fn label(&self) -> &str {
        &self.label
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

impl EvaluatorArgs {
    /// The backend and model, for the results to say who judged or rewrote.
    pub fn label(&self) -> String {
        let kind = match self.backend {
            BackendKind::Embedded => "embedded",
            BackendKind::Openai => "openai",
            BackendKind::Ollama => "ollama",
        };
        match &self.model {
            Some(m) => format!("{kind} {m}"),
            None => kind.to_owned(),
        }
    }

    /// These options with another model: the cache, time-outs, concurrency and model directory stay.
    pub fn with_model(&self, model: &ModelChoice) -> Self {
        Self {
            backend: model.backend,
            base_url: model.base_url.clone(),
            model: model.model.clone(),
            temperature: model.temperature,
            ..self.clone()
        }
    }
}

/// The style rewrite's model (`d2a judge`): by default the agents' own, as the runs' meta.json recorded
/// it, which is what the paper did (its agents' backbone rewrote, another model judged).
#[derive(Debug, Clone, clap::Args)]
pub struct RewriteArgs {
    /// Judge the sequences as the agents wrote them, without the style rewrite.
    #[arg(long, conflicts_with_all = ["rewrite", "rewrite_llm"])]
    pub no_rewrite: bool,
    /// Rewrite first (the default; kept for older command lines).
    #[arg(long, hide = true)]
    pub rewrite: bool,
    /// The rewrite's backend (default: the agents' model from the runs' meta.json).
    #[arg(long, value_enum)]
    pub rewrite_llm: Option<BackendKind>,
    /// The rewrite's server URL.
    #[arg(long, requires = "rewrite_llm")]
    pub rewrite_base_url: Option<String>,
    /// The rewrite's model name.
    #[arg(long, requires = "rewrite_llm")]
    pub rewrite_model: Option<String>,
    /// The rewrite's sampling temperature (default: the backend's).
    #[arg(long, requires = "rewrite_llm")]
    pub rewrite_temperature: Option<f32>,
}

impl RewriteArgs {
    /// The rewrite model named on the command line, if any.
    pub fn named(&self) -> Option<ModelChoice> {
        self.rewrite_llm.map(|backend| ModelChoice {
            name: None,
            backend,
            base_url: self.rewrite_base_url.clone(),
            model: self.rewrite_model.clone(),
            temperature: self.rewrite_temperature,
        })
    }
}

/// A backend, server and model, as one `--judge` option names a further judge or a run's meta.json names
/// the agents' model.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelChoice {
    /// What the results call it (default: backend and model).
    pub name: Option<String>,
    /// The backend.
    pub backend: BackendKind,
    /// The server URL.
    pub base_url: Option<String>,
    /// The model name.
    pub model: Option<String>,
    /// The sampling temperature (default: the backend's).
    pub temperature: Option<f32>,
}

impl std::str::FromStr for ModelChoice {
    type Err = String;

    /// `llm=openai,model=gpt-4o,base-url=https://HOST/v1[,name=gpt4o][,temperature=0]`, or just a backend
    /// (`embedded`): commas and `=` because model names hold `:` and URLs `/`.
    fn from_str(text: &str) -> Result<Self, String> {
        let mut choice =
            ModelChoice { name: None, backend: BackendKind::Embedded, base_url: None, model: None, temperature: None };
        let mut backend_named = false;
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (key, value) = match part.split_once('=') {
                Some((k, v)) => (k.trim(), v.trim()),
                None if !backend_named => ("llm", part),
                None => {
                    return Err(format!("`{part}` is not KEY=VALUE (keys: llm, model, base-url, name, temperature)"))
                }
            };
            match key {
                "llm" => {
                    choice.backend = <BackendKind as clap::ValueEnum>::from_str(value, true)
                        .map_err(|_| format!("llm={value}: not a backend (embedded, openai, ollama)"))?;
                    backend_named = true;
                }
                "model" => choice.model = Some(value.to_owned()),
                "base-url" | "base_url" | "url" => choice.base_url = Some(value.to_owned()),
                "name" => choice.name = Some(value.to_owned()),
                "temperature" => {
                    choice.temperature = Some(value.parse().map_err(|_| format!("temperature={value}: not a number"))?)
                }
                other => return Err(format!("unknown key `{other}` (keys: llm, model, base-url, name, temperature)")),
            }
        }
        if !backend_named {
            return Err(format!("`{text}` names no backend (llm=embedded, llm=openai or llm=ollama)"));
        }
        Ok(choice)
    }
}

/// The agents' model as the runs below `dirs` recorded it in their meta.json (`llm_args`): the paper
/// rewrites the sequences with the agents' own backbone. None when no run says; an error when the runs
/// used different models, since one rewrite model must serve them all alike.
pub fn agents_model(dirs: &[PathBuf]) -> Result<Option<ModelChoice>, EvalError> {
    let mut metas = Vec::new();
    for dir in dirs {
        find_metas(dir, &mut metas, 0);
    }
    let mut found: Vec<(ModelChoice, PathBuf)> = Vec::new();
    for path in metas {
        let bytes = std::fs::read(&path).map_err(EvalError::io(&path))?;
        let meta: serde_json::Value = serde_json::from_slice(&bytes)
            .map_err(|e| EvalError::Malformed { path: path.clone(), message: format!("not run metadata: {e}") })?;
        let Some(args) = meta["llm_args"].as_array() else { continue };
        let args: Vec<&str> = args.iter().filter_map(|a| a.as_str()).collect();
        let value = |flag: &str| args.windows(2).find(|w| w[0] == flag).map(|w| w[1].to_owned());
        let backend = match value("--llm").as_deref() {
            None | Some("embedded") => BackendKind::Embedded,
            Some("openai") => BackendKind::Openai,
            Some("ollama") => BackendKind::Ollama,
            Some(other) => {
                return Err(EvalError::Malformed {
                    path: path.clone(),
                    message: format!("llm_args names an unknown backend `{other}`"),
                })
            }
        };
        let temperature = value("--temperature").and_then(|t| t.parse().ok());
        let choice =
            ModelChoice { name: None, backend, base_url: value("--base-url"), model: value("--model"), temperature };
        if let Some((first, first_path)) = found.first() {
            if (&first.backend, &first.base_url, &first.model) != (&choice.backend, &choice.base_url, &choice.model) {
                return Err(EvalError::Malformed {
                    path,
                    message: format!(
                        "its agents used another model than those of {} ({:?} {:?} against {:?} {:?}); name the rewrite \
                         model with --rewrite-llm, --rewrite-base-url and --rewrite-model",
                        first_path.display(),
                        choice.backend,
                        choice.model,
                        first.backend,
                        first.model
                    ),
                });
            }
        } else {
            found.push((choice, path));
        }
    }
    Ok(found.into_iter().next().map(|(c, _)| c))
}

/// Every meta.json at or below `dir` (not into completion caches), depth-bounded against link loops.
fn find_metas(dir: &Path, out: &mut Vec<PathBuf>, depth: usize) {
    let meta = dir.join("meta.json");
    if meta.is_file() {
        out.push(meta);
    }
    if depth > 6 {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    let mut subdirs: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir() && p.file_name().is_some_and(|n| n != "cache" && n != "logs" && n != "agents"))
        .collect();
    subdirs.sort();
    for sub in subdirs {
        find_metas(&sub, out, depth + 1);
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
