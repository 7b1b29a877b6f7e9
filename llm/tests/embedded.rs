//! The embedded backend on the real SmolLM2-135M-Instruct model: fetched and prepared by the project's
//! own setup, then asked for prose and for schema-constrained JSON.

use llm::embedded::EmbeddedBackend;
use llm::{Backend, ChatMessage, ChatRequest, Purpose, Schema};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

fn model_dir() -> PathBuf {
    std::env::var_os("D2A_MODEL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../models")))
}

fn request(schema: Option<Schema>, user: &str, max_tokens: u32) -> ChatRequest {
    ChatRequest {
        purpose: Purpose::Proposal,
        messages: vec![
            ChatMessage::system("You are Alice, a guest at a party in Central Park."),
            ChatMessage::user(user),
        ],
        schema,
        max_tokens,
        temperature: 0.0,
        seed: Some(1),
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn prose_and_constrained_json_from_the_real_model() {
    let backend = EmbeddedBackend::load(&model_dir()).expect("the embedded model loads");
    let started = Instant::now();
    let prose = backend.chat(&request(None, "Say hello to Bob in one short sentence.", 24)).await.unwrap();
    assert!(!prose.text.trim().is_empty());
    let schema = Schema::new(
        "proposal",
        json!({"type": "object", "properties": {"activities": {"type": "array", "minItems": 3, "maxItems": 3,
               "items": {"type": "string", "minLength": 5, "maxLength": 80}}}, "required": ["activities"], "additionalProperties": false}),
    );
    let answer = backend.chat(&request(Some(schema), "Propose 3 activities at the party as JSON.", 200)).await.unwrap();
    let value: serde_json::Value =
        serde_json::from_str(&answer.text).unwrap_or_else(|e| panic!("{e}: {}", answer.text));
    assert_eq!(value["activities"].as_array().unwrap().len(), 3, "{}", answer.text);
    eprintln!("prose: {:?}\njson: {}\n{:?} in {:?}", prose.text, answer.text, backend.stats(), started.elapsed());
    assert!(backend.stats().reused > 0, "the second call reused the system prompt's prefix");
}

/// Prompts that part ways after the system message (the ten ratings of one step share the event they rate)
/// resume from the shared prefix, and answer exactly as a fresh model asked the same prompt does.
#[tokio::test(flavor = "multi_thread")]
async fn a_prompt_resumed_from_a_shared_prefix_answers_as_a_fresh_one() {
    let event = "Alice's action: Alice walks to the grill and eats a burger with Bob.\n\
                 What happened: Alice eats a warm burger beside Bob, who tells her about his garden.\n";
    let rating = |dimension: &str| {
        request(None, &format!("{event}Rate Alice's {dimension} after this event, from 0 to 10, in a sentence."), 20)
    };
    let warm = EmbeddedBackend::load(&model_dir()).expect("the embedded model loads");
    warm.chat(&rating("hunger")).await.unwrap();
    let resumed = warm.chat(&rating("thirst")).await.unwrap();
    let second = warm.stats();
    let again = warm.chat(&rating("social connectivity")).await.unwrap();
    let third = warm.stats();

    let system_tokens = warm
        .count_tokens("<|im_start|>system\nYou are Alice, a guest at a party in Central Park.<|im_end|>\n")
        .unwrap() as u64;
    let event_tokens = warm.count_tokens(event).unwrap() as u64;
    assert!(
        third.reused - second.reused >= system_tokens + event_tokens - 2,
        "the third rating resumed after the shared event: reused {} of {} + {} tokens",
        third.reused - second.reused,
        system_tokens,
        event_tokens
    );

    let fresh = EmbeddedBackend::load(&model_dir()).expect("the embedded model loads");
    assert_eq!(fresh.chat(&rating("thirst")).await.unwrap().text, resumed.text, "resumed and fresh answers differ");
    assert!(!again.text.trim().is_empty());
}

/// Our forward pass (a cache written in place, queries grouped by key/value head) computes what
/// candle-transformers' llama computes on the same weights: the same next tokens, logits within float
/// rounding, for a prompt run in chunks and then token by token.
#[test]
fn the_forward_pass_matches_candles_llama() {
    use candle_core::quantized::gguf_file;
    use candle_core::{Device, Tensor};
    use candle_transformers::models::quantized_llama::ModelWeights;
    let path = llm::embedded::setup::ensure_model(&model_dir()).unwrap();
    let read = || {
        let mut file = std::fs::File::open(&path).unwrap();
        let content = gguf_file::Content::read(&mut file).unwrap();
        (content, file)
    };
    let (content, mut file) = read();
    let mut ours = llm::embedded::model::Llama::from_gguf(&content, &mut file, &Device::Cpu).unwrap();
    let (content, mut file) = read();
    let mut theirs = ModelWeights::from_gguf(content, &mut file, &Device::Cpu).unwrap();

    let prompt: Vec<u32> = (0..300u32).map(|i| 1 + (i * 7919) % 49000).collect();
    let mut cache = ours.new_cache().unwrap();
    let mut mine = None;
    for chunk in prompt.chunks(128) {
        mine = Some(ours.forward(chunk, &mut cache).unwrap());
    }
    let mut reference =
        theirs.forward(&Tensor::new(prompt.as_slice(), &Device::Cpu).unwrap().unsqueeze(0).unwrap(), 0).unwrap();
    let mut mine = mine.unwrap();
    for step in 0..6 {
        let a: Vec<f32> = mine.squeeze(0).unwrap().to_vec1().unwrap();
        let b: Vec<f32> = reference.squeeze(0).unwrap().to_vec1().unwrap();
        let argmax = |v: &[f32]| v.iter().enumerate().max_by(|x, y| x.1.total_cmp(y.1)).unwrap().0 as u32;
        let diff = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        let spread = b.iter().fold(0.0f32, |m, y| m.max(y.abs()));
        assert!(diff <= 1e-3 * spread.max(1.0), "step {step}: logits differ by {diff} (largest {spread})");
        assert_eq!(argmax(&a), argmax(&b), "step {step}: another next token");
        let next = argmax(&a);
        mine = ours.forward(&[next], &mut cache).unwrap();
        let input = Tensor::new(&[next], &Device::Cpu).unwrap().unsqueeze(0).unwrap();
        reference = theirs.forward(&input, prompt.len() + step).unwrap();
    }
    // Cut back and run the same tokens again: the same logits as the first time.
    cache.truncate(200);
    let again = ours.forward(&prompt[200..], &mut cache).unwrap();
    let mut fresh = ours.new_cache().unwrap();
    let first = ours.forward(&prompt, &mut fresh).unwrap();
    let diff = (again - first).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(diff < 1e-3, "a truncated cache gave other logits (by {diff})");
}
