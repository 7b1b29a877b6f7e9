//! Text generation with the embedded model on llama.cpp: ChatML prompts, a key/value cache reused across
//! calls that share a prompt prefix, and constrained decoding (llguidance) from the same JSON schemas the
//! servers get. Our tokenizer (built from the GGUF) turns prompts into ids and llguidance masks the logits;
//! llama.cpp runs the forward passes.
//!
//! Prefix reuse: the context's sequence 0 keeps what the last call left in it, and a new call whose prompt
//! starts the same way cuts it back to the shared part and goes on from there. Copies of the sequence
//! (snapshots) are kept at the points where prompts part ways: the end of the system message, and the
//! longest prefix a new prompt shares with any recent one (the ten ratings of a step share the event, a
//! rating and its check share the desire's anchor, a proposal, its imaginations and the selection share the
//! whole context). A call that starts with a snapshot's tokens resumes from it instead of prefilling them.

use crate::backend::{BackendError, RawCompletion};
use crate::request::{ChatRequest, Role};
use llama_cpp_2::context::params::LlamaContextParams;
use llama_cpp_2::context::session::{LlamaStateSeqFlags, SeqState};
use llama_cpp_2::context::LlamaContext;
use llama_cpp_2::llama_backend::LlamaBackend;
use llama_cpp_2::llama_batch::LlamaBatch;
use llama_cpp_2::model::LlamaModel;
use llama_cpp_2::token::LlamaToken;
use llguidance::api::TopLevelGrammar;
use llguidance::{Matcher, ParserFactory};
use rand::distr::{weighted::WeightedIndex, Distribution};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::num::NonZeroU32;
use tokenizers::Tokenizer;

/// `<|im_end|>`: ends a ChatML turn.
pub const IM_END: u32 = 2;
/// `<|endoftext|>`.
pub const END_OF_TEXT: u32 = 0;
/// Prefix snapshots kept (each holds its prefix's keys and values: about 23 KB a token for this model).
const SNAPSHOTS: usize = 8;
/// Recent prompts remembered (as token ids) to find where a new prompt parts from them.
const RECENT_PROMPTS: usize = 24;
/// Tokens per forward pass while prefilling (llama.cpp's batch size).
const CHUNK: usize = 512;
/// Positions the context holds: SmolLM2's training context, room for any prompt and answer of ours.
const CONTEXT: u32 = 8192;
/// Penalty on recently generated tokens: a 135M model decoding greedily otherwise loops on a phrase.
const REPEAT_PENALTY: f32 = 1.15;
/// How many recent tokens the penalty looks at.
const REPEAT_WINDOW: usize = 48;

/// Counters for the prefix-reuse benchmark.
#[derive(Debug, Default, Clone, Copy)]
pub struct EngineStats {
    /// Prompt tokens run through the model.
    pub prefilled: u64,
    /// Prompt tokens skipped thanks to a snapshot.
    pub reused: u64,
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
    snapshots: Vec<(Vec<u32>, SeqState)>,
    recent: std::collections::VecDeque<Vec<u32>>,
    /// Running counters.
    pub stats: EngineStats,
}

fn fail(what: &str, e: impl std::fmt::Display) -> BackendError {
    BackendError::Permanent(format!("embedded model: {what}: {e}"))
}

impl<'m> Engine<'m> {
    /// A context on a loaded model, computing with `threads` threads.
    pub fn new(
        backend: &LlamaBackend,
        model: &'m LlamaModel,
        tokenizer: Tokenizer,
        vocab: usize,
        threads: i32,
    ) -> Result<Self, String> {
        let mut bytes =
            toktrie_hf_tokenizers::ByteTokenizer::from_tokenizer(tokenizer.clone()).map_err(|e| e.to_string())?;
        bytes.set_eos_tokens(&[IM_END, END_OF_TEXT]);
        let env = bytes.into_tok_env(Some(vocab)).map_err(|e| e.to_string())?;
        let factory = ParserFactory::new_simple(&env).map_err(|e| e.to_string())?;
        let params = LlamaContextParams::default()
            .with_n_ctx(NonZeroU32::new(CONTEXT))
            .with_n_batch(CHUNK as u32)
            .with_n_ubatch(CHUNK as u32)
            .with_n_seq_max(1)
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
            stats: EngineStats::default(),
        })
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

    /// Runs `ids` after what sequence 0 holds; the logits after the last one.
    fn forward(&mut self, ids: &[u32]) -> Result<Vec<f32>, BackendError> {
        if ids.is_empty() {
            return Err(fail("forward pass", "no tokens"));
        }
        if self.cached.len() + ids.len() > CONTEXT as usize {
            return Err(fail(
                "forward pass",
                format!("{} tokens do not fit the model's context of {CONTEXT}", self.cached.len() + ids.len()),
            ));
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
                return Err(fail("forward pass", e));
            }
            self.cached.extend_from_slice(chunk);
            last = chunk.len() - 1;
        }
        Ok(self.ctx.get_logits_ith(last as i32).to_vec())
    }

    /// Brings sequence 0 to the longest known prefix of `ids` (what it holds already, or a snapshot),
    /// always leaving at least one token to run; returns that prefix's length.
    fn resume(&mut self, ids: &[u32]) -> Result<usize, BackendError> {
        let working = common_prefix(&self.cached, ids).min(ids.len().saturating_sub(1));
        let best = self
            .snapshots
            .iter()
            .enumerate()
            .filter(|(_, (p, _))| p.len() < ids.len() && p.len() > working && ids.starts_with(p))
            .max_by_key(|(_, (p, _))| p.len())
            .map(|(i, _)| i);
        match best {
            Some(i) => {
                let snap = self.snapshots.remove(i);
                self.reset_working();
                if let Err(e) = self.ctx.state_seq_set(&snap.1, 0) {
                    self.reset_working();
                    return Err(fail("restoring a prefix", e));
                }
                self.cached = snap.0.clone();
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
        Ok(self.cached.len())
    }

    /// Prefix lengths of `ids` worth a snapshot, in order: the end of the system message, and the longest
    /// prefix shared with a recent prompt. Both leave at least one token to run (the answer needs logits).
    fn split_points(&self, ids: &[u32]) -> Vec<usize> {
        let fixed = ids.iter().position(|&t| t == IM_END).map_or(0, |i| i + 1);
        let shared = self.recent.iter().map(|r| common_prefix(r, ids)).max().unwrap_or(0).min(ids.len() - 1);
        let mut points: Vec<usize> = [fixed, shared].into_iter().filter(|&p| p > 0 && p < ids.len()).collect();
        points.sort_unstable();
        points.dedup();
        points
    }

    /// Keeps a copy of sequence 0, which holds exactly `prefix`, dropping the least recently used.
    fn keep_snapshot(&mut self, prefix: Vec<u32>) -> Result<(), BackendError> {
        if self.snapshots.iter().any(|(p, _)| *p == prefix) {
            return Ok(());
        }
        if self.snapshots.len() >= SNAPSHOTS {
            self.snapshots.remove(0);
        }
        let copy = self.ctx.state_seq_get(0, LlamaStateSeqFlags::empty()).map_err(|e| fail("keeping a prefix", e))?;
        self.snapshots.push((prefix, copy));
        Ok(())
    }

    /// Generates an answer; with a schema, only tokens the grammar allows are ever chosen. `cancel` is
    /// checked before every token: a call whose caller gave up (its timeout passed) stops generating at
    /// once instead of holding the model for the rest of its tokens.
    pub fn generate(
        &mut self,
        request: &ChatRequest,
        cancel: &std::sync::atomic::AtomicBool,
    ) -> Result<RawCompletion, BackendError> {
        let cancelled = || cancel.load(std::sync::atomic::Ordering::Relaxed);
        if cancelled() {
            return Err(BackendError::Transient("embedded model: the call was cancelled before it started".into()));
        }
        let ids = Self::encode(&self.tokenizer, &Self::chatml(request))?;
        let mut pos = self.resume(&ids)?;
        self.stats.reused += pos as u64;
        // Where to keep snapshots: after the system message, and where this prompt parts from a recent one.
        for split in self.split_points(&ids) {
            if split <= pos {
                continue;
            }
            self.forward(&ids[pos..split])?;
            self.stats.prefilled += (split - pos) as u64;
            pos = split;
            self.keep_snapshot(ids[..split].to_vec())?;
        }
        if self.recent.len() >= RECENT_PROMPTS {
            self.recent.pop_front();
        }
        self.recent.push_back(ids.clone());
        let mut logits = self.forward(&ids[pos..])?;
        self.stats.prefilled += (ids.len() - pos) as u64;

        let mut matcher = match &request.schema {
            Some(schema) => {
                let parser = self.factory.create_parser(TopLevelGrammar::from_json_schema(compact(&schema.schema)));
                let m = Matcher::new(parser);
                if let Some(e) = m.get_error() {
                    return Err(fail(&format!("schema {}", schema.name), e));
                }
                Some(m)
            }
            None => None,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(
            request.seed.unwrap_or(0) ^ (ids.len() as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let mut generated: Vec<u32> = Vec::new();
        while generated.len() < request.max_tokens.max(1) as usize {
            if cancelled() {
                return Err(BackendError::Transient(format!(
                    "embedded model: the call was cancelled after {} tokens",
                    generated.len()
                )));
            }
            let recent = &generated[generated.len().saturating_sub(REPEAT_WINDOW)..];
            let scores = &mut logits;
            scores.truncate(self.vocab);
            penalise_repeats(scores, recent);
            if let Some(m) = matcher.as_mut() {
                let mask = m.compute_mask().map_err(|e| fail("grammar mask", e))?;
                for (tok, s) in scores.iter_mut().enumerate() {
                    if !mask.is_allowed(tok as u32) {
                        *s = f32::NEG_INFINITY;
                    }
                }
            }
            let next =
                pick(scores, request.temperature, &mut rng).ok_or_else(|| fail("sampling", "no token is allowed"))?;
            if next == IM_END || next == END_OF_TEXT {
                break;
            }
            generated.push(next);
            let mut run = vec![next];
            if let Some(m) = matcher.as_mut() {
                m.consume_token(next).map_err(|e| fail("grammar", e))?;
                if m.is_stopped() {
                    break;
                }
                // Tokens the grammar leaves no choice about (a JSON key, the quotes and colon after it)
                // are taken at once and run in one pass: a pass of several tokens costs about what one
                // costs.
                let forced = m.consume_ff_tokens();
                generated.extend_from_slice(&forced);
                run.extend_from_slice(&forced);
                if m.is_stopped() {
                    break;
                }
            }
            logits = self.forward(&run)?;
        }
        let text = self.tokenizer.decode(&generated, true).map_err(|e| fail("decoding", e))?;
        Ok(RawCompletion {
            text,
            prompt_tokens: Some(ids.len() as u64),
            completion_tokens: Some(generated.len() as u64),
        })
    }
}

/// The schema with llguidance told to allow no whitespace between JSON tokens but one space after each
/// comma and colon. Flexible whitespace let the 135M model fill an answer with blank lines until its token
/// cap cut the JSON short (an imagination in the paper experiment, five restarts in a row).
fn compact(schema: &serde_json::Value) -> serde_json::Value {
    let mut schema = schema.clone();
    if let Some(object) = schema.as_object_mut() {
        object.entry("x-guidance").or_insert_with(
            || serde_json::json!({"whitespace_flexible": false, "item_separator": ", ", "key_separator": ": "}),
        );
    }
    schema
}

/// How many leading tokens two prompts share.
fn common_prefix(a: &[u32], b: &[u32]) -> usize {
    a.iter().zip(b).take_while(|(x, y)| x == y).count()
}

/// Makes each token of `recent` less likely, once however often it occurs: a positive score is divided by
/// the penalty, a negative one multiplied (CTRL's repetition penalty, as llama.cpp and candle apply it).
fn penalise_repeats(scores: &mut [f32], recent: &[u32]) {
    let mut seen = std::collections::HashSet::new();
    for &token in recent {
        if seen.insert(token) {
            if let Some(s) = scores.get_mut(token as usize) {
                *s = if *s >= 0.0 { *s / REPEAT_PENALTY } else { *s * REPEAT_PENALTY };
            }
        }
    }
}

/// Greedy at temperature 0, otherwise seeded sampling from the softmax.
fn pick(scores: &[f32], temperature: f32, rng: &mut ChaCha8Rng) -> Option<u32> {
    if temperature <= 0.0 {
        return scores
            .iter()
            .enumerate()
            .filter(|(_, s)| s.is_finite())
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i as u32);
    }
    let max = scores.iter().copied().filter(|s| s.is_finite()).fold(f32::NEG_INFINITY, f32::max);
    if !max.is_finite() {
        return None;
    }
    let weights: Vec<f64> =
        scores.iter().map(|s| if s.is_finite() { f64::from((s - max) / temperature).exp() } else { 0.0 }).collect();
    WeightedIndex::new(&weights).ok().map(|d| d.sample(rng) as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_repeated_token_is_penalised_once_in_the_direction_of_its_sign() {
        let mut scores = vec![2.3, -1.0, 0.5];
        penalise_repeats(&mut scores, &[0, 1, 0, 0]);
        assert!((scores[0] - 2.3 / REPEAT_PENALTY).abs() < 1e-6);
        assert!((scores[1] + 1.0 * REPEAT_PENALTY).abs() < 1e-6);
        assert_eq!(scores[2], 0.5);
    }
}
