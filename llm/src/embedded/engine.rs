//! The embedded model's llama.cpp context: ChatML prompts, a key/value cache reused across calls that
//! share a prompt prefix, and several calls decoded together. Our tokenizer (built from the GGUF) turns
//! prompts into ids; llama.cpp runs the forward passes.
//!
//! Prefix reuse: the context's sequence 0 keeps the last prompt prefilled, and a new prompt that starts
//! the same way cuts it back to the shared part and goes on from there. Copies of the sequence
//! (snapshots) are kept at the points where prompts part ways: the end of the system message, and the
//! longest prefix a new prompt shares with any recent one (the ten ratings of a step share the event, a
//! rating and its check share the desire's anchor, a proposal, its imaginations and the selection share the
//! whole context). A call that starts with a snapshot's tokens resumes from it instead of prefilling them.
//!
//! Decoding together: once its prompt is in sequence 0, a call gets a sequence of its own that shares
//! those cells (a copy of the cell's sequence set, not of its keys and values), and every call in flight
//! runs its next tokens in one forward pass. On two cores a pass of ten tokens costs about two passes of
//! one: the weights are read once for all of them.

use crate::backend::BackendError;
use crate::request::{ChatRequest, Role};
use llama_cpp_2::context::params::LlamaContextParams;
use llama_cpp_2::context::session::{LlamaStateSeqFlags, SeqState};
use llama_cpp_2::context::LlamaContext;
use llama_cpp_2::llama_backend::LlamaBackend;
use llama_cpp_2::llama_batch::LlamaBatch;
use llama_cpp_2::model::LlamaModel;
use llama_cpp_2::token::LlamaToken;
use llama_cpp_2::DecodeError;
use llguidance::ParserFactory;
use std::num::NonZeroU32;
use tokenizers::Tokenizer;

use super::decoding::{Decoding, END_OF_TEXT, IM_END};
/// Prefix snapshots kept where prompts part ways (each holds its prefix's keys and values: about 23 KB a
/// token for this model).
const SNAPSHOTS: usize = 8;
/// Snapshots of whole system messages, kept apart from the others: a step's thirty value-system calls
/// made eight new ones and pushed out the agent's own system message (about 700 tokens), which each
/// step's proposal then prefilled again.
const SYSTEM_SNAPSHOTS: usize = 4;
/// Recent prompts remembered (as token ids) to find where a new prompt parts from them.
const RECENT_PROMPTS: usize = 24;
/// Tokens per forward pass (llama.cpp's batch size): prompts are prefilled in chunks of this many, and
/// the calls decoded together run at most this many tokens in one pass.
pub(super) const CHUNK: usize = 512;
/// Key/value cells the context holds, over all its sequences: SmolLM2's training context. The calls in
/// flight share it (their common prefix once); one that finds no room waits for others to finish.
pub const CONTEXT: u32 = 8192;

/// Counters for the prefix-reuse benchmark.
#[derive(Debug, Default, Clone, Copy)]
pub struct EngineStats {
    /// Prompt tokens run through the model.
    pub prefilled: u64,
    /// Prompt tokens skipped thanks to a snapshot.
    pub reused: u64,
    /// Forward passes that ran generated tokens (one pass serves every call in flight).
    pub decode_passes: u64,
    /// The most calls one of those passes served.
    pub widest_pass: u64,
    /// Calls that found no cache room to start, and waited for calls in flight to end.
    pub deferred: u64,
    /// Calls in flight sent back to wait because the cache filled up (they start again from their prompt).
    pub preempted: u64,
}

/// Why a forward pass did not run.
pub(super) enum PassError {
    /// The key/value cache has no free cells for it: room comes back when other calls end.
    NoRoom,
    /// Anything else: the call fails with this.
    Failed(BackendError),
}

impl From<BackendError> for PassError {
    fn from(e: BackendError) -> Self {
        Self::Failed(e)
    }
}

/// A copy of sequence 0 when it held exactly `prefix`.
struct Snapshot {
    prefix: Vec<u32>,
    state: SeqState,
    /// Whether `prefix` is a whole system message (kept in its own pool).
    system: bool,
}

/// A llama.cpp context on the model, our tokenizer and grammar machinery, and the prefix snapshots.
/// Not `Send` (llama.cpp's context is not): it lives on the thread that made it.
pub struct Engine<'m> {
    ctx: LlamaContext<'m>,
    /// The tokens sequence 0 of the context holds, in order from position 0.
    cached: Vec<u32>,
    tokenizer: Tokenizer,
    factory: ParserFactory,
    vocab: usize,
    /// Most recently used last.
    snapshots: Vec<Snapshot>,
    recent: std::collections::VecDeque<Vec<u32>>,
    /// Sequence ids no call holds (sequence 0 is the prefill sequence, never handed out).
    free: Vec<i32>,
    /// Running counters.
    pub stats: EngineStats,
}

fn fail(what: &str, e: impl std::fmt::Display) -> BackendError {
    BackendError::Permanent(format!("embedded model: {what}: {e}"))
}

impl<'m> Engine<'m> {
    /// A context on a loaded model of `cells` key/value cells, decoding up to `sequences` calls together,
    /// computing with `threads` threads.
    pub fn new(
        backend: &LlamaBackend,
        model: &'m LlamaModel,
        tokenizer: Tokenizer,
        vocab: usize,
        threads: i32,
        sequences: usize,
        cells: u32,
    ) -> Result<Self, String> {
        let mut bytes =
            toktrie_hf_tokenizers::ByteTokenizer::from_tokenizer(tokenizer.clone()).map_err(|e| e.to_string())?;
        bytes.set_eos_tokens(&[IM_END, END_OF_TEXT]);
        let env = bytes.into_tok_env(Some(vocab)).map_err(|e| e.to_string())?;
        let factory = ParserFactory::new_simple(&env).map_err(|e| e.to_string())?;
        let params = LlamaContextParams::default()
            .with_n_ctx(NonZeroU32::new(cells))
            .with_n_batch(CHUNK as u32)
            .with_n_ubatch(CHUNK as u32)
            // One stream of cells for every sequence: a call's sequence then shares its prompt's cells
            // with sequence 0 (separate streams would copy them, and split the cells evenly).
            .with_kv_unified(true)
            .with_n_seq_max(sequences as u32 + 1)
            .with_n_threads(threads)
            .with_n_threads_batch(threads);
        let ctx = model.new_context(backend, params).map_err(|e| e.to_string())?;
        Ok(Self {
            ctx,
            cached: Vec::new(),
            tokenizer,
            factory,
            vocab,
            snapshots: Vec::new(),
            recent: std::collections::VecDeque::new(),
            free: (1..=sequences as i32).rev().collect(),
            stats: EngineStats::default(),
        })
    }

    /// Whether another call can start now (a sequence is free for it).
    pub fn has_free_sequence(&self) -> bool {
        !self.free.is_empty()
    }

    /// The tokenizer, to turn answers back into text.
    pub fn tokenizer(&self) -> &Tokenizer {
        &self.tokenizer
    }

    /// The ChatML rendering of a conversation, ending with the assistant's header.
    pub fn chatml(request: &ChatRequest) -> String {
        let mut prompt = String::new();
        for m in &request.messages {
            let role = match m.role {
                Role::System => "system",
                Role::User => "user",
                Role::Assistant => "assistant",
            };
            prompt.push_str(&format!("<|im_start|>{role}\n{}<|im_end|>\n", m.content));
        }
        prompt.push_str("<|im_start|>assistant\n");
        prompt
    }

    /// Token ids of a text (special tokens recognised).
    pub fn encode(tokenizer: &Tokenizer, text: &str) -> Result<Vec<u32>, BackendError> {
        Ok(tokenizer.encode(text, false).map_err(|e| fail("tokenizing", e))?.get_ids().to_vec())
    }

    /// Forgets everything sequence 0 holds (after a failed pass its contents are unknown).
    fn reset_working(&mut self) {
        let _ = self.ctx.clear_kv_cache_seq(Some(0), None, None);
        self.cached.clear();
    }

    /// Runs `ids` after what sequence 0 holds; the logits after the last one. After a failed pass
    /// sequence 0 is emptied (the cells of calls in flight are theirs and stay).
    fn forward(&mut self, ids: &[u32]) -> Result<Vec<f32>, PassError> {
        if ids.is_empty() {
            return Err(fail("forward pass", "no tokens").into());
        }
        let cells = self.ctx.n_ctx() as usize;
        if self.cached.len() + ids.len() > cells {
            return Err(fail(
                "forward pass",
                format!("{} tokens do not fit the model's context of {cells}", self.cached.len() + ids.len()),
            )
            .into());
        }
        let chunks = ids.len().div_ceil(CHUNK);
        let mut last = 0;
        for (n, chunk) in ids.chunks(CHUNK).enumerate() {
            let mut batch = LlamaBatch::new(chunk.len(), 1);
            let base = self.cached.len();
            for (i, &token) in chunk.iter().enumerate() {
                let wanted = n + 1 == chunks && i + 1 == chunk.len();
                batch
                    .add(LlamaToken(token as i32), (base + i) as i32, &[0], wanted)
                    .map_err(|e| fail("forward pass", e))?;
            }
            if let Err(e) = self.ctx.decode(&mut batch) {
                self.reset_working();
                return Err(pass_error(e));
            }
            self.cached.extend_from_slice(chunk);
            last = chunk.len() - 1;
        }
        Ok(self.ctx.get_logits_ith(last as i32).to_vec())
    }

    /// Brings sequence 0 to the longest known prefix of `ids` (what it holds already, or a snapshot),
    /// always leaving at least one token to run; returns that prefix's length.
    fn resume(&mut self, ids: &[u32]) -> usize {
        let working = common_prefix(&self.cached, ids).min(ids.len().saturating_sub(1));
        let best = self
            .snapshots
            .iter()
            .enumerate()
            .filter(|(_, s)| s.prefix.len() < ids.len() && s.prefix.len() > working && ids.starts_with(&s.prefix))
            .max_by_key(|(_, s)| s.prefix.len())
            .map(|(i, _)| i);
        match best {
            Some(i) => {
                let snap = self.snapshots.remove(i);
                self.reset_working();
                match self.ctx.state_seq_set(&snap.state, 0) {
                    Ok(_) => self.cached = snap.prefix.clone(),
                    // No room for the copy beside the calls in flight: prefill instead.
                    Err(e) => {
                        tracing::debug!(error = %e, "restoring a prefix failed; prefilling it");
                        self.reset_working();
                    }
                }
                self.snapshots.push(snap); // most recently used last
            }
            None => {
                let cut = self.ctx.clear_kv_cache_seq(Some(0), Some(working as u32), None).unwrap_or(false);
                if cut {
                    self.cached.truncate(working);
                } else {
                    self.reset_working();
                }
            }
        }
        self.cached.len()
    }

    /// Prefix lengths of `ids` worth a snapshot, in order, each with whether it is the whole system
    /// message: the end of the system message, and the longest prefix shared with a recent prompt. Both
    /// leave at least one token to run (the answer needs logits).
    fn split_points(&self, ids: &[u32]) -> Vec<(usize, bool)> {
        let fixed = ids.iter().position(|&t| t == IM_END).map_or(0, |i| i + 1);
        let shared = self.recent.iter().map(|r| common_prefix(r, ids)).max().unwrap_or(0).min(ids.len() - 1);
        let mut points: Vec<(usize, bool)> =
            [(fixed, true), (shared, shared == fixed)].into_iter().filter(|&(p, _)| p > 0 && p < ids.len()).collect();
        points.sort_unstable();
        points.dedup_by_key(|(p, _)| *p);
        points
    }

    /// Keeps a copy of sequence 0, which holds exactly `prefix`, dropping the least recently used of its
    /// pool (system messages, or the other prefixes).
    fn keep_snapshot(&mut self, prefix: Vec<u32>, system: bool) -> Result<(), BackendError> {
        if self.snapshots.iter().any(|s| s.prefix == prefix) {
            return Ok(());
        }
        let limit = if system { SYSTEM_SNAPSHOTS } else { SNAPSHOTS };
        if self.snapshots.iter().filter(|s| s.system == system).count() >= limit {
            if let Some(oldest) = self.snapshots.iter().position(|s| s.system == system) {
                self.snapshots.remove(oldest);
            }
        }
        let state = self.ctx.state_seq_get(0, LlamaStateSeqFlags::empty()).map_err(|e| fail("keeping a prefix", e))?;
        self.snapshots.push(Snapshot { prefix, state, system });
        Ok(())
    }

    /// Runs a call's prompt (resuming from the longest known prefix, keeping snapshots where prompts part
    /// ways) and gives the call a sequence of its own holding it, ready to decode.
    pub fn start(&mut self, request: &ChatRequest) -> Result<Decoding, PassError> {
        let Some(&seq) = self.free.last() else {
            return Err(PassError::NoRoom);
        };
        let started = std::time::Instant::now();
        let ids = Self::encode(&self.tokenizer, &Self::chatml(request))?;
        let mut pos = self.resume(&ids);
        let reused = pos;
        self.stats.reused += pos as u64;
        for (split, system) in self.split_points(&ids) {
            if split <= pos {
                continue;
            }
            self.forward(&ids[pos..split])?;
            self.stats.prefilled += (split - pos) as u64;
            pos = split;
            self.keep_snapshot(ids[..split].to_vec(), system)?;
        }
        let logits = self.forward(&ids[pos..])?;
        self.stats.prefilled += (ids.len() - pos) as u64;
        if self.recent.len() >= RECENT_PROMPTS {
            self.recent.pop_front();
        }
        self.recent.push_back(ids.clone());
        let mut decoding = Decoding::new(&self.factory, request, ids.len(), seq, logits, self.vocab)?;
        (decoding.reused, decoding.started) = (reused, started);
        self.ctx.copy_kv_cache_seq(0, seq, None, None).map_err(|e| fail("giving a call its sequence", e))?;
        self.free.pop();
        Ok(decoding)
    }

    /// Runs the chosen tokens of `calls` in one forward pass (they must total at most [`CHUNK`]), leaving
    /// each call's next logits. On failure no call has moved.
    pub fn decode(&mut self, calls: &mut [&mut Decoding]) -> Result<(), PassError> {
        let total: usize = calls.iter().map(|c| c.run.len()).sum();
        if total == 0 {
            return Ok(());
        }
        let cells = self.ctx.n_ctx() as usize;
        if let Some(c) = calls.iter().find(|c| c.pos + c.run.len() > cells) {
            return Err(
                fail("decoding", format!("the answer runs past the model's context of {cells} at {}", c.pos)).into()
            );
        }
        let mut batch = LlamaBatch::new(total, 1);
        let mut last = Vec::with_capacity(calls.len());
        let mut index = 0;
        for call in calls.iter() {
            for (i, &token) in call.run.iter().enumerate() {
                let wanted = i + 1 == call.run.len();
                batch
                    .add(LlamaToken(token as i32), (call.pos + i) as i32, &[call.seq], wanted)
                    .map_err(|e| fail("decoding", e))?;
                index += 1;
            }
            last.push(index - 1);
        }
        self.ctx.decode(&mut batch).map_err(pass_error)?;
        for (call, &i) in calls.iter_mut().zip(&last) {
            call.logits = self.ctx.get_logits_ith(i).to_vec();
            call.pos += call.run.len();
            call.run.clear();
        }
        self.stats.decode_passes += 1;
        self.stats.widest_pass = self.stats.widest_pass.max(calls.len() as u64);
        Ok(())
    }

    /// Frees a call's sequence (it finished, failed, or waits to start again).
    pub fn release(&mut self, call: &Decoding) {
        let _ = self.ctx.clear_kv_cache_seq(Some(call.seq as u32), None, None);
        self.free.push(call.seq);
    }

    /// Frees the cells only sequence 0 holds (the last prompt, kept for reuse): room for calls in flight.
    /// Returns whether it held any.
    pub fn drop_working(&mut self) -> bool {
        let held = !self.cached.is_empty();
        self.reset_working();
        held
    }
}

fn pass_error(e: DecodeError) -> PassError {
    match e {
        DecodeError::NoKvCacheSlot => PassError::NoRoom,
        e => PassError::Failed(fail("forward pass", e)),
    }
}

/// How many leading tokens two prompts share.
fn common_prefix(a: &[u32], b: &[u32]) -> usize {
    a.iter().zip(b).take_while(|(x, y)| x == y).count()
}
