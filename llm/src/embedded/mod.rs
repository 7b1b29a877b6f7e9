//! The embedded default model: SmolLM2-135M-Instruct run in this process on llama.cpp (built from source
//! by cargo through the `llama-cpp-2` crate), no server needed.
//!
//! It is real but small: right formats (constrained decoding guarantees schema-valid JSON), weak judgement.
//! Meaningful behaviour needs a capable model behind the OpenAI-compatible or Ollama backend.

mod decoding;
mod engine;
pub mod gguf;
mod serve;
pub mod setup;
mod tokenizer;

pub use engine::{EngineStats, CONTEXT};

use crate::backend::{Backend, BackendError, RawCompletion};
use crate::error::LlmError;
use crate::request::ChatRequest;
use async_trait::async_trait;
use engine::Engine;
use llama_cpp_2::llama_backend::LlamaBackend;
use llama_cpp_2::model::params::LlamaModelParams;
use llama_cpp_2::model::LlamaModel;
use serve::Job;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex, OnceLock};
use tokenizers::Tokenizer;

/// SmolLM2-135M-Instruct in-process. Calls are served by the engine's own thread (llama.cpp's context stays
/// on the thread that made it), which decodes the calls in flight together, and by one process at a time
/// per host: every participant of a run loads its own copy, and four processes computing at once on two
/// cores each ran its threads against the others'. A file lock beside the model (`.generate.lock`) gives
/// one process at a time its turn, for as long as it has calls in flight; the lock goes with its
/// process, however it dies.
pub struct EmbeddedBackend {
    jobs: mpsc::Sender<Job>,
    model: Arc<LlamaModel>,
    tokenizer: Tokenizer,
    stats: Arc<Mutex<EngineStats>>,
    path: PathBuf,
}

/// How the embedded model serves calls.
#[derive(Debug, Clone, Copy)]
pub struct EmbeddedOptions {
    /// Calls decoded together (at most this many in flight; 1 serves them one after another).
    pub sequences: usize,
    /// Key/value cells, shared by the calls in flight (the default is the model's training context).
    pub cells: u32,
}

impl Default for EmbeddedOptions {
    fn default() -> Self {
        Self { sequences: Self::MOST_SEQUENCES, cells: CONTEXT }
    }
}

impl EmbeddedOptions {
    /// The most calls decoded together: a step's ten ratings and their checks, with room to spare. More
    /// would mostly wait for cache room.
    pub const MOST_SEQUENCES: usize = 16;
}

/// llama.cpp's process-wide state: initialised once, whatever number of models a process loads.
fn llama() -> Result<&'static LlamaBackend, LlmError> {
    static LLAMA: OnceLock<Result<LlamaBackend, String>> = OnceLock::new();
    LLAMA
        .get_or_init(|| {
            // llama.cpp's own messages go to tracing (target `llama-cpp-2`), not straight to stderr.
            llama_cpp_2::send_logs_to_tracing(llama_cpp_2::LogOptions::default());
            LlamaBackend::init().map_err(|e| e.to_string())
        })
        .as_ref()
        .map_err(|e| LlmError::Setup(format!("starting llama.cpp: {e}")))
}

impl EmbeddedBackend {
    /// Loads the model from `dir`, fetching and preparing it first if it is not there.
    pub fn load(dir: &Path) -> Result<Self, LlmError> {
        Self::load_with(dir, EmbeddedOptions::default())
    }

    /// [`load`](Self::load) with options.
    pub fn load_with(dir: &Path, options: EmbeddedOptions) -> Result<Self, LlmError> {
        let path = setup::ensure_model(dir)?;
        Self::load_file_with(&path, options)
    }

    /// Loads a prepared GGUF file, and starts the thread that serves its calls.
    pub fn load_file(path: &Path) -> Result<Self, LlmError> {
        Self::load_file_with(path, EmbeddedOptions::default())
    }

    /// [`load_file`](Self::load_file) with options.
    pub fn load_file_with(path: &Path, options: EmbeddedOptions) -> Result<Self, LlmError> {
        let err = |e: &dyn std::fmt::Display| LlmError::Setup(format!("loading {}: {e}", path.display()));
        let tokenizer = tokenizer::from_gguf(&gguf::GgufMetadata::open(path)?)?;
        let llama = llama()?;
        let model =
            Arc::new(LlamaModel::load_from_file(llama, path, &LlamaModelParams::default()).map_err(|e| err(&e))?);
        let engine_model = model.clone();
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get()) as i32;
        let host_lock = path.parent().unwrap_or(Path::new(".")).join(".generate.lock");
        let stats = Arc::new(Mutex::new(EngineStats::default()));
        let (jobs, queue) = mpsc::channel::<Job>();
        let (ready, started) = mpsc::sync_channel::<Result<(), String>>(1);
        let vocab = tokenizer.get_vocab_size(true);
        let engine_tokenizer = tokenizer.clone();
        let engine_stats = stats.clone();
        let sequences = options.sequences.clamp(1, EmbeddedOptions::MOST_SEQUENCES);
        let cells = options.cells.clamp(256, CONTEXT);
        std::thread::Builder::new()
            .name("embedded-model".into())
            .spawn(move || {
                let engine = Engine::new(llama, &engine_model, engine_tokenizer, vocab, threads, sequences, cells);
                let mut engine = match engine {
                    Ok(engine) => {
                        let _ = ready.send(Ok(()));
                        engine
                    }
                    Err(e) => {
                        let _ = ready.send(Err(e));
                        return;
                    }
                };
                serve::serve(&mut engine, queue, &host_lock, &engine_stats);
            })
            .map_err(|e| err(&e))?;
        started.recv().map_err(|e| err(&e))?.map_err(|e| err(&e))?;
        Ok(Self { jobs, model, tokenizer, stats, path: path.to_owned() })
    }

    /// Prompt tokens prefilled and reused so far (for the prefix-reuse benchmark).
    pub fn stats(&self) -> EngineStats {
        *self.stats.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Token count of a text, as this model sees it.
    pub fn count_tokens(&self, text: &str) -> Result<usize, BackendError> {
        Ok(self.tokens(text)?.len())
    }

    /// Token ids of a text, as this model's tokenizer gives them (special tokens recognised).
    pub fn tokens(&self, text: &str) -> Result<Vec<u32>, BackendError> {
        Engine::encode(&self.tokenizer, text)
    }

    /// llama.cpp's own token ids for a text (special tokens recognised): what ours must equal, since the
    /// engine hands our ids to llama.cpp.
    pub fn llama_tokens(&self, text: &str) -> Vec<u32> {
        self.model.vocab().tokenize(text.as_bytes(), false, true).into_iter().map(|t| t.0 as u32).collect()
    }
}

#[async_trait]
impl Backend for EmbeddedBackend {
    fn id(&self) -> String {
        // The engine and its JSON grammar are part of the id (and so of the completion cache's keys): an
        // answer cached from candle or from the whitespace-flexible grammar is not this engine's answer.
        let file = self.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        format!("embedded:{file}:llama.cpp:compact-json")
    }

    async fn chat(&self, request: &ChatRequest) -> Result<RawCompletion, BackendError> {
        // Set when this future is dropped (the client's timeout gave up on it): the engine stops.
        let guard = CancelOnDrop(Arc::new(AtomicBool::new(false)));
        let (reply, answer) = tokio::sync::oneshot::channel();
        let job = Job { request: request.clone(), cancel: guard.0.clone(), reply };
        self.jobs.send(job).map_err(|_| BackendError::Permanent("embedded model: its thread has stopped".into()))?;
        answer.await.map_err(|_| BackendError::Permanent("embedded model: its thread stopped mid-call".into()))?
    }
}

/// Raises its flag when dropped: how an abandoned call tells the generating thread to stop.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}
