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
    assert!(!answer.text.contains('\n'), "compact JSON, no blank lines between tokens: {}", answer.text);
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

/// The engine tokenizes with our tokenizer (built from the GGUF, needed by the grammar machinery) and
/// hands the ids to llama.cpp: both must cut every prompt the same way, special tokens included.
#[test]
fn our_tokenizer_cuts_prompts_as_llama_cpp_does() {
    let backend = EmbeddedBackend::load(&model_dir()).expect("the embedded model loads");
    let texts = [
        "<|im_start|>system\nYou are Alice, a guest at a party in Central Park.<|im_end|>\n<|im_start|>assistant\n",
        "Rate Alice's social connectivity from 0 to 10: {\"value\": 7, \"reason\": \"she chats with Bob\"}",
        "[09:00 AM - 09:20 AM]: Alice grills burgers;  then   naps\t\u{e9}t\u{e9} \u{1f600} 1234567",
        "  leading spaces, trailing newline\n\n",
    ];
    for text in texts {
        let ours = backend.tokens(text).unwrap();
        assert!(!ours.is_empty());
        assert_eq!(ours, backend.llama_tokens(text), "the tokenizers disagree on {text:?}");
    }
}
