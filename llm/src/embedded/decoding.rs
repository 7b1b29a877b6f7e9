//! One call being answered: its grammar, its sampler, and the tokens chosen so far. Choosing a token is
//! this module's concern; running it through the model is the engine's, which runs the chosen tokens of
//! every call in flight in one forward pass.

use crate::backend::{BackendError, RawCompletion};
use crate::request::ChatRequest;
use llguidance::api::TopLevelGrammar;
use llguidance::{Matcher, ParserFactory};
use rand::distr::{weighted::WeightedIndex, Distribution};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokenizers::Tokenizer;

/// `<|im_end|>`: ends a ChatML turn.
pub const IM_END: u32 = 2;
/// `<|endoftext|>`.
pub const END_OF_TEXT: u32 = 0;
/// Penalty on recently generated tokens: a 135M model decoding greedily otherwise loops on a phrase.
const REPEAT_PENALTY: f32 = 1.15;
/// How many recent tokens the penalty looks at.
const REPEAT_WINDOW: usize = 48;

/// What a call does next.
pub(super) enum Next {
    /// Run these tokens through the model (the one chosen, then any the grammar forces after it).
    Run(Vec<u32>),
    /// The answer is complete.
    Done,
}

/// A call's decoding state, from the logits after its prompt to its last token.
pub(super) struct Decoding {
    /// The context's sequence that holds this call's prompt and answer.
    pub seq: i32,
    /// How many positions that sequence holds: where the next token goes.
    pub pos: usize,
    /// Tokens chosen but not yet run through the model (empty: the logits are current).
    pub run: Vec<u32>,
    /// Scores for the next token, from the last forward pass.
    pub logits: Vec<f32>,
    /// Prompt tokens that came from the cache (the rest were prefilled).
    pub reused: usize,
    /// When the call started (its prompt began to run).
    pub started: std::time::Instant,
    prompt_tokens: usize,
    matcher: Option<Matcher>,
    rng: ChaCha8Rng,
    generated: Vec<u32>,
    max_tokens: usize,
    temperature: f32,
    vocab: usize,
}

fn fail(what: &str, e: impl std::fmt::Display) -> BackendError {
    BackendError::Permanent(format!("embedded model: {what}: {e}"))
}

impl Decoding {
    /// A call whose prompt (`prompt_tokens` long) has run in sequence `seq`, leaving `logits`.
    pub fn new(
        factory: &ParserFactory,
        request: &ChatRequest,
        prompt_tokens: usize,
        seq: i32,
        logits: Vec<f32>,
        vocab: usize,
    ) -> Result<Self, BackendError> {
        let matcher = match &request.schema {
            Some(schema) => {
                let parser = factory.create_parser(TopLevelGrammar::from_json_schema(compact(&schema.schema)));
                let m = Matcher::new(parser);
                if let Some(e) = m.get_error() {
                    return Err(fail(&format!("schema {}", schema.name), e));
                }
                Some(m)
            }
            None => None,
        };
        let rng = ChaCha8Rng::seed_from_u64(
            request.seed.unwrap_or(0) ^ (prompt_tokens as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        Ok(Self {
            seq,
            pos: prompt_tokens,
            run: Vec::new(),
            logits,
            reused: 0,
            started: std::time::Instant::now(),
            prompt_tokens,
            matcher,
            rng,
            generated: Vec::new(),
            max_tokens: request.max_tokens.max(1) as usize,
            temperature: request.temperature,
            vocab,
        })
    }

    /// Tokens generated so far.
    pub fn generated(&self) -> usize {
        self.generated.len()
    }

    /// Chooses the next token from the current logits; with a schema, only tokens the grammar allows.
    pub fn next(&mut self) -> Result<Next, BackendError> {
        if self.generated.len() >= self.max_tokens {
            return Ok(Next::Done);
        }
        let recent = &self.generated[self.generated.len().saturating_sub(REPEAT_WINDOW)..];
        let scores = &mut self.logits;
        scores.truncate(self.vocab);
        penalise_repeats(scores, recent);
        if let Some(m) = self.matcher.as_mut() {
            let mask = m.compute_mask().map_err(|e| fail("grammar mask", e))?;
            for (tok, s) in scores.iter_mut().enumerate() {
                if !mask.is_allowed(tok as u32) {
                    *s = f32::NEG_INFINITY;
                }
            }
        }
        let next =
            pick(scores, self.temperature, &mut self.rng).ok_or_else(|| fail("sampling", "no token is allowed"))?;
        if next == IM_END || next == END_OF_TEXT {
            return Ok(Next::Done);
        }
        self.generated.push(next);
        let mut run = vec![next];
        if let Some(m) = self.matcher.as_mut() {
            m.consume_token(next).map_err(|e| fail("grammar", e))?;
            if m.is_stopped() {
                return Ok(Next::Done);
            }
            // Tokens the grammar leaves no choice about (a JSON key, the quotes and colon after it) are
            // taken at once and run in one pass: a pass of several tokens costs about what one costs.
            let forced = m.consume_ff_tokens();
            self.generated.extend_from_slice(&forced);
            run.extend_from_slice(&forced);
            if m.is_stopped() {
                return Ok(Next::Done);
            }
        }
        Ok(Next::Run(run))
    }

    /// The answer, as text.
    pub fn finish(&self, tokenizer: &Tokenizer) -> Result<RawCompletion, BackendError> {
        let text = tokenizer.decode(&self.generated, true).map_err(|e| fail("decoding", e))?;
        Ok(RawCompletion {
            text,
            prompt_tokens: Some(self.prompt_tokens as u64),
            completion_tokens: Some(self.generated.len() as u64),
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
