//! The embedded default model: SmolLM2-135M-Instruct run in this process with candle, no server needed.
//!
//! It is real but small: right formats (constrained decoding guarantees schema-valid JSON), weak judgement.
//! Meaningful behaviour needs a capable model behind the OpenAI-compatible or Ollama backend.

mod engine;
pub mod model;
pub mod setup;
mod tokenizer;

pub use engine::EngineStats;

use crate::backend::{Backend, BackendError, RawCompletion};
use crate::error::LlmError;
use crate::request::ChatRequest;
use async_trait::async_trait;
use candle_core::quantized::gguf_file;
use candle_core::Device;
use engine::Engine;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// SmolLM2-135M-Instruct in-process. Calls are served one at a time (the CPU is the limit), and one at a
/// time per host: every participant of a run loads its own copy, and four processes decoding at once on
/// two cores each ran its threads against the others' (an NPC's one 1,100-token call took 150 s beside
/// Alice's). A file lock beside the model (`.generate.lock`) lets one generation run at a time; the lock
/// goes with its process, however it dies.
pub struct EmbeddedBackend {
    engine: Arc<Mutex<Engine>>,
    path: PathBuf,
    host_lock: PathBuf,
}

/// Fixes candle's thread count once, in the environment variable it reads. Unset, candle works it out
/// again on every matrix product, and on a machine like ours (no preferred-CPU list) that means reading
/// `/proc/cpuinfo` each time: about 650 reads a second while generating, a tenth of the time of a prompt
/// (measured with `engine_bench`: 1,760-token prefill 17.0 s unset, 15.1 s set). Set before the first
/// product; a value the user gave is kept.
fn settle_thread_count() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        // Rust's own environment access is locked, and nothing here reads the environment from C.
        std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
    }
}

impl EmbeddedBackend {
    /// Loads the model from `dir`, fetching and preparing it first if it is not there.
    pub fn load(dir: &Path) -> Result<Self, LlmError> {
        let path = setup::ensure_model(dir)?;
        Self::load_file(&path)
    }

    /// Loads a prepared GGUF file.
    pub fn load_file(path: &Path) -> Result<Self, LlmError> {
        settle_thread_count();
        let err = |e: &dyn std::fmt::Display| LlmError::Setup(format!("loading {}: {e}", path.display()));
        let mut file = std::fs::File::open(path).map_err(|e| err(&e))?;
        let content = gguf_file::Content::read(&mut file).map_err(|e| err(&e))?;
        let tokenizer = tokenizer::from_gguf(&content)?;
        let vocab = tokenizer.get_vocab_size(true);
        let model = model::Llama::from_gguf(&content, &mut file, &Device::Cpu).map_err(|e| err(&e))?;
        let engine = Engine::new(model, tokenizer, vocab).map_err(|e| err(&e))?;
        let host_lock = path.parent().unwrap_or(Path::new(".")).join(".generate.lock");
        Ok(Self { engine: Arc::new(Mutex::new(engine)), path: path.to_owned(), host_lock })
    }

    /// Prompt tokens prefilled and reused so far (for the prefix-reuse benchmark).
    pub fn stats(&self) -> EngineStats {
        self.engine.lock().unwrap_or_else(|e| e.into_inner()).stats
    }

    /// Token count of a text, as this model sees it.
    pub fn count_tokens(&self, text: &str) -> Result<usize, BackendError> {
        Ok(self.engine.lock().unwrap_or_else(|e| e.into_inner()).encode(text)?.len())
    }
}

#[async_trait]
impl Backend for EmbeddedBackend {
    fn id(&self) -> String {
        format!("embedded:{}", self.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default())
    }

    async fn chat(&self, request: &ChatRequest) -> Result<RawCompletion, BackendError> {
        let engine = self.engine.clone();
        let request = request.clone();
        // Set when this future is dropped (the client's timeout gave up on it): the blocking task stops.
        let guard = CancelOnDrop(Arc::new(AtomicBool::new(false)));
        let cancel = guard.0.clone();
        let host_lock = self.host_lock.clone();
        tokio::task::spawn_blocking(move || {
            let mut engine = engine.lock().unwrap_or_else(|e| e.into_inner());
            let _host = HostTurn::take(&host_lock)?;
            engine.generate(&request, &cancel)
        })
        .await
        .map_err(|e| BackendError::Permanent(format!("embedded model task: {e}")))?
    }
}

/// This host's turn at the model: an exclusive lock on a file beside it, released on drop (or by the
/// kernel when the process dies). A lock that cannot be taken (a read-only model directory) is logged and
/// skipped: generation still works, only without the host-wide turn-taking.
struct HostTurn(Option<std::fs::File>);

impl HostTurn {
    fn take(path: &Path) -> Result<Self, BackendError> {
        let file = match std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(path) {
            Ok(file) => file,
            Err(e) => {
                tracing::warn!(lock = %path.display(), error = %e, "cannot open the host's model lock; generating without it");
                return Ok(Self(None));
            }
        };
        file.lock().map_err(|e| BackendError::Transient(format!("locking {}: {e}", path.display())))?;
        Ok(Self(Some(file)))
    }
}

impl Drop for HostTurn {
    fn drop(&mut self) {
        if let Some(file) = &self.0 {
            let _ = file.unlock();
        }
    }
}

/// Raises its flag when dropped: how an abandoned call tells the generating thread to stop.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}
