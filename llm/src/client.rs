//! The client every caller uses: retries, timeouts, concurrency limit, parsing, re-ask, accounting, cache.

use crate::backend::{Backend, BackendError, RawCompletion};
use crate::cache::CompletionCache;
use crate::error::LlmError;
use crate::parse::extract_json;
use crate::request::{ChatMessage, ChatRequest, Purpose, Schema};
use crate::usage::{Accounting, Served};
use backon::{ExponentialBuilder, Retryable};
use bus_schema::PurposeUsage;
use serde::de::DeserializeOwned;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::Semaphore;

/// The temperature a greedy ask is re-asked at (see [`LlmClient::json_checked`]).
pub const REASK_TEMPERATURE: f32 = 0.7;

/// How a client behaves; built from the command line by [`crate::LlmArgs`].
#[derive(Debug, Clone)]
pub struct ClientOptions {
    /// Longest wait for one attempt.
    pub timeout: Duration,
    /// Retries after the first attempt, for transient failures only.
    pub max_retries: usize,
    /// Retries this process may make over all its calls together: once spent, a failing call fails at
    /// once with [`LlmError::RetryBudget`] (a dead server should not cost every call its full backoff).
    pub retry_budget: usize,
    /// Calls in flight at once to this backend.
    pub concurrency: usize,
    /// Sampling temperature; 0 is greedy.
    pub temperature: f32,
    /// Sampling seed passed to the backend.
    pub seed: Option<u64>,
    /// Where completions are cached, if anywhere.
    pub cache: Option<CompletionCache>,
    /// Whether the answers of a call still unusable after its re-ask are cached too: right for callers that
    /// fall back on [`LlmError::Malformed`] (every participant and the GM: a rerun or `--replay` then takes
    /// the same fallback), wrong for one that stops on it (the evaluator: a rerun must ask again, or it
    /// fails the same way for ever).
    pub cache_unusable: bool,
    /// Use only the cache; a miss is an error.
    pub replay: bool,
    /// Smallest backoff between retries (tests shorten it).
    pub min_backoff: Duration,
    /// The backend is a small model (the embedded default): callers that have prompts and schemas shaped
    /// for one (shorter, with a worked example, grammar-constrained) use them; capable servers keep theirs.
    pub small_model: bool,
}

impl Default for ClientOptions {
    fn default() -> Self {
        Self {
            timeout: Duration::from_secs(180),
            max_retries: 4,
            retry_budget: 100,
            concurrency: 4,
            temperature: 0.0,
            seed: None,
            cache: None,
            cache_unusable: true,
            replay: false,
            min_backoff: Duration::from_millis(250),
            small_model: false,
        }
    }
}

/// A language model with the robustness every caller needs. Cheap to clone; clones share limits and totals.
#[derive(Clone)]
pub struct LlmClient {
    backend: Arc<dyn Backend>,
    options: Arc<ClientOptions>,
    limit: Arc<Semaphore>,
    accounting: Arc<Accounting>,
    /// Retries left of the process's budget, shared by every clone.
    retries_left: Arc<AtomicUsize>,
}

impl LlmClient {
    /// Wraps a backend.
    pub fn new(backend: Arc<dyn Backend>, options: ClientOptions) -> Self {
        let limit = Arc::new(Semaphore::new(options.concurrency.max(1)));
        let retries_left = Arc::new(AtomicUsize::new(options.retry_budget));
        Self { backend, options: Arc::new(options), limit, accounting: Arc::default(), retries_left }
    }

    /// The backend's id (for logs and run metadata).
    pub fn backend_id(&self) -> String {
        self.backend.id()
    }

    /// Whether callers should use their prompts for small models (see [`ClientOptions::small_model`]).
    pub fn small_model(&self) -> bool {
        self.options.small_model
    }

    /// Usage totals since the client was made.
    pub fn usage(&self) -> Vec<PurposeUsage> {
        self.accounting.snapshot()
    }

    /// A clone whose [`usage`](Self::usage) counts only its own calls, from now on (they still count in
    /// this client's totals): for one task among several in flight at once, e.g. one resolution of a step.
    pub fn scoped(&self) -> Self {
        Self { accounting: Arc::new(Accounting::child_of(self.accounting.clone())), ..self.clone() }
    }

    /// Counts an answer of `purpose` that the caller could not use although the client passed it (a rule
    /// only the caller can check): a fallback like one after a failed re-ask.
    pub fn count_fallback(&self, purpose: Purpose) {
        self.accounting.served(purpose.as_str(), Served::FellBack);
    }

    /// A prose answer.
    pub async fn text(
        &self,
        purpose: Purpose,
        messages: Vec<ChatMessage>,
        max_tokens: u32,
    ) -> Result<String, LlmError> {
        let request = self.request(purpose, messages, None, max_tokens);
        self.accounting.served(purpose.as_str(), Served::Asked);
        let (answer, fresh) = self.complete(&request).await?;
        self.remember(fresh.as_deref(), &answer);
        Ok(answer.text.trim().to_owned())
    }

    /// A structured answer following `schema`, parsed into `T`.
    pub async fn json<T: DeserializeOwned>(
        &self,
        purpose: Purpose,
        messages: Vec<ChatMessage>,
        schema: &Schema,
        max_tokens: u32,
    ) -> Result<T, LlmError> {
        self.json_checked(purpose, messages, schema, max_tokens, |_: &T| Ok(())).await
    }

    /// A structured answer that must also pass `check` (rules a schema cannot say, e.g. "not empty").
    ///
    /// Parsing is strict first (the whole answer is the JSON), then lenient (the first JSON object in the
    /// text, for servers that ignore the schema). A failing answer is re-asked once with the reason; a greedy
    /// ask (temperature 0) is re-asked at [`REASK_TEMPERATURE`].
    pub async fn json_checked<T: DeserializeOwned>(
        &self,
        purpose: Purpose,
        messages: Vec<ChatMessage>,
        schema: &Schema,
        max_tokens: u32,
        check: impl Fn(&T) -> Result<(), String>,
    ) -> Result<T, LlmError> {
        let mut request = self.request(purpose, messages, Some(schema.clone()), max_tokens);
        self.accounting.served(purpose.as_str(), Served::Asked);
        let mut last = (String::new(), String::new());
        // Cached once the call is over: a re-asked call caches both answers, and one still unusable after the
        // re-ask caches its two bad answers too (unless `cache_unusable` is off), so a rerun and `--replay`
        // take the same path to the same fallback. Not cached: a call the backend failed.
        let mut answered: Vec<(Option<String>, RawCompletion)> = Vec::new();
        for attempt in 0..2 {
            let (answer, fresh) = self.complete(&request).await?;
            match parse_answer(&answer.text, &check) {
                Ok(value) => {
                    for (key, earlier) in &answered {
                        self.remember(key.as_deref(), earlier);
                    }
                    self.remember(fresh.as_deref(), &answer);
                    return Ok(value);
                }
                Err(reason) => {
                    tracing::warn!(purpose = purpose.as_str(), attempt, %reason, "answer not in the requested format");
                    answered.push((fresh, answer.clone()));
                    if attempt == 0 {
                        self.accounting.served(purpose.as_str(), Served::Reasked);
                        // Greedy decoding answers the same prompt the same way: a greedy ask is re-asked sampling,
                        // so that the second answer can differ from the first (measured on the 135M model: greedy
                        // re-asks gave the refused answer again, word for word, every time). A sampled ask (the
                        // servers' default) keeps its temperature.
                        if request.temperature <= 0.0 {
                            request.temperature = REASK_TEMPERATURE;
                        }
                        request.messages.push(ChatMessage::assistant(answer.text.clone()));
                        request.messages.push(ChatMessage::user(format!(
                            "That answer could not be used: {reason}. Reply again with only a JSON object that \
                             follows the schema {}.",
                            schema.schema
                        )));
                    }
                    last = (reason, answer.text);
                }
            }
        }
        if self.options.cache_unusable {
            for (key, earlier) in &answered {
                self.remember(key.as_deref(), earlier);
            }
        }
        self.accounting.served(purpose.as_str(), Served::FellBack);
        Err(LlmError::Malformed { purpose: purpose.as_str(), reason: last.0, answer: last.1 })
    }

    fn request(
        &self,
        purpose: Purpose,
        messages: Vec<ChatMessage>,
        schema: Option<Schema>,
        max_tokens: u32,
    ) -> ChatRequest {
        ChatRequest {
            purpose,
            messages,
            schema,
            max_tokens,
            temperature: self.options.temperature,
            seed: self.options.seed,
        }
    }

    /// Keeps an answer in the cache under `key`, the key [`Self::complete`] gave a fresh answer (None: no
    /// cache, or the answer came from it). Callers keep the answers of a call once it is over (see
    /// [`ClientOptions::cache_unusable`]), never of one the backend failed.
    fn remember(&self, key: Option<&str>, answer: &RawCompletion) {
        if let (Some(cache), Some(key)) = (&self.options.cache, key) {
            cache.put(key, answer);
        }
    }

    /// Takes one retry from the process's budget; false when it is spent.
    fn take_retry(&self) -> bool {
        self.retries_left.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1)).is_ok()
    }

    /// One completion: from the cache if there, else from the backend with retries, with the cache key to
    /// keep a fresh answer under (None for a cached answer, or without a cache). Not cached here: the
    /// caller caches it once its checks are done ([`Self::remember`]).
    async fn complete(&self, request: &ChatRequest) -> Result<(RawCompletion, Option<String>), LlmError> {
        let purpose = request.purpose.as_str();
        let key = self.options.cache.as_ref().map(|_| CompletionCache::key(&self.backend.id(), request));
        if let (Some(cache), Some(key)) = (&self.options.cache, &key) {
            if let Some(hit) = cache.get(key) {
                return Ok((hit, None));
            }
            if self.options.replay {
                return Err(LlmError::ReplayMiss { purpose, key: key.clone() });
            }
        } else if self.options.replay {
            return Err(LlmError::Setup("--replay needs a completion cache directory".into()));
        }

        let attempts = AtomicU32::new(0);
        let attempt = || async {
            attempts.fetch_add(1, Ordering::Relaxed);
            let _permit = self.limit.acquire().await.expect("the semaphore is never closed");
            let started = Instant::now();
            tracing::debug!(purpose, "calling the model");
            let result = match tokio::time::timeout(self.options.timeout, self.backend.chat(request)).await {
                Ok(result) => result,
                Err(_) => Err(BackendError::Transient(format!("no answer within {:?}", self.options.timeout))),
            };
            let elapsed = started.elapsed();
            tracing::debug!(purpose, micros = elapsed.as_micros() as u64, ok = result.is_ok(), "the model call ended");
            let millis = elapsed.as_millis() as u64;
            let prompt_chars: usize = request.messages.iter().map(|m| m.content.len()).sum();
            match &result {
                Ok(c) => self.accounting.record(
                    purpose,
                    c.prompt_tokens.unwrap_or(prompt_chars as u64),
                    c.completion_tokens.unwrap_or(c.text.len() as u64),
                    millis,
                ),
                Err(_) => self.accounting.record(purpose, 0, 0, millis),
            }
            result
        };
        let backoff = ExponentialBuilder::default()
            .with_min_delay(self.options.min_backoff)
            .with_max_delay(Duration::from_secs(10))
            .with_max_times(self.options.max_retries)
            .with_jitter();
        let budget_spent = AtomicBool::new(false);
        let completion = attempt
            .retry(backoff)
            .when(|e| {
                if !e.is_transient() {
                    return false;
                }
                let granted = self.take_retry();
                budget_spent.store(!granted, Ordering::Relaxed);
                granted
            })
            .notify(|e, wait| tracing::warn!(purpose, error = %e, ?wait, "model call failed; retrying"))
            .await
            .map_err(|e| {
                if budget_spent.load(Ordering::Relaxed) {
                    LlmError::RetryBudget {
                        purpose,
                        backend: self.backend.id(),
                        budget: self.options.retry_budget,
                        message: e.to_string(),
                    }
                } else {
                    LlmError::Backend {
                        purpose,
                        backend: self.backend.id(),
                        attempts: attempts.load(Ordering::Relaxed),
                        message: e.to_string(),
                    }
                }
            })?;
        Ok((completion, key))
    }
}

fn parse_answer<T: DeserializeOwned>(text: &str, check: &impl Fn(&T) -> Result<(), String>) -> Result<T, String> {
    let strict = serde_json::from_str::<T>(text.trim()).map_err(|e| e.to_string());
    let value = match strict {
        Ok(v) => v,
        Err(strict_err) => {
            let json = extract_json(text).ok_or_else(|| format!("no JSON object found ({strict_err})"))?;
            serde_json::from_value::<T>(json).map_err(|e| e.to_string())?
        }
    };
    check(&value)?;
    Ok(value)
}
