//! The tokenizer, built from the GGUF's own metadata (no tokenizer.json exists offline): byte-level BPE
//! from `tokenizer.ggml.tokens` and `.merges`, with control and user-defined tokens (types 3 and 4) as
//! special tokens so `<|im_start|>` is a single id.

use super::gguf::GgufMetadata;
use crate::error::LlmError;
use tokenizers::decoders::byte_level::ByteLevel as ByteLevelDecoder;
use tokenizers::models::bpe::BPE;
use tokenizers::pre_tokenizers::byte_level::ByteLevel;
use tokenizers::{AddedToken, Tokenizer};

/// Builds the tokenizer described by the GGUF metadata.
pub fn from_gguf(meta: &GgufMetadata) -> Result<Tokenizer, LlmError> {
    let tokens = meta.strings("tokenizer.ggml.tokens")?;
    let merges: Vec<(String, String)> = meta
        .strings("tokenizer.ggml.merges")?
        .into_iter()
        .filter_map(|m| m.split_once(' ').map(|(a, b)| (a.to_owned(), b.to_owned())))
        .collect();
    let types: Vec<i32> = meta.i32s("tokenizer.ggml.token_type")?.unwrap_or_else(|| vec![1; tokens.len()]);
    let vocab: tokenizers::models::bpe::Vocab = tokens.iter().enumerate().map(|(i, t)| (t.clone(), i as u32)).collect();
    if vocab.len() != tokens.len() {
        // Two ids with one text (a token that is not UTF-8, or holds a NUL, read lossily): ids would shift.
        return Err(LlmError::Setup(format!(
            "tokenizer.ggml.tokens: {} tokens but {} distinct texts",
            tokens.len(),
            vocab.len()
        )));
    }
    let bpe = BPE::builder()
        .vocab_and_merges(vocab, merges)
        .build()
        .map_err(|e| LlmError::Setup(format!("building the tokenizer: {e}")))?;
    let mut tokenizer = Tokenizer::new(bpe);
    tokenizer.with_pre_tokenizer(Some(ByteLevel::default().add_prefix_space(false)));
    tokenizer.with_decoder(Some(ByteLevelDecoder::default()));
    let special: Vec<AddedToken> = tokens
        .iter()
        .zip(types.iter().chain(std::iter::repeat(&1)))
        .filter(|(_, t)| **t == 3 || **t == 4)
        .map(|(tok, _)| AddedToken::from(tok.clone(), true))
        .collect();
    tokenizer.add_special_tokens(&special);
    Ok(tokenizer)
}
