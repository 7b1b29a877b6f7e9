//! The embedded backend on the real SmolLM2-135M-Instruct model: fetched and prepared by the project's
//! own setup, then asked for prose and for schema-constrained JSON.

use llm::embedded::{EmbeddedBackend, EmbeddedOptions};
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

/// The prepared model is the shipped one with only its Q4_1 tensors widened to F16 (llama.cpp's quantizer
/// does it; a model widened again here must come out the same, tensor type for tensor type).
#[test]
fn the_prepared_model_widens_the_shipped_q4_1_tensors_and_keeps_the_rest() {
    use llm::embedded::gguf::GgufMetadata;
    use llm::embedded::setup;
    let prepared = setup::ensure_model(&model_dir()).expect("model setup");
    let shipped = prepared.with_file_name(setup::SHIPPED);
    let again = tempfile::tempdir().unwrap();
    let widened = again.path().join(setup::PREPARED);
    setup::widen(&shipped, &widened).expect("the shipped model widens");
    assert!(!again.path().join(format!("{}.partial", setup::PREPARED)).exists(), "no partial file is left");

    let shipped_types = GgufMetadata::open(&shipped).unwrap().tensor_types();
    let counts = |types: &[(String, String)], kind: &str| types.iter().filter(|(_, t)| t == kind).count();
    assert!(counts(&shipped_types, "q4_1") > 100, "the shipped model is Q4_1: {shipped_types:?}");
    let expected: Vec<(String, String)> = shipped_types
        .iter()
        .map(|(name, kind)| (name.clone(), if kind == "q4_1" { "f16".to_owned() } else { kind.clone() }))
        .collect();
    for file in [&prepared, &widened] {
        let mut types = GgufMetadata::open(file).unwrap().tensor_types();
        types.sort();
        let mut expected = expected.clone();
        expected.sort();
        assert_eq!(types, expected, "{}", file.display());
    }
    let meta = GgufMetadata::open(&widened).unwrap();
    assert_eq!(meta.strings("tokenizer.ggml.tokens").unwrap().len(), 49152, "the vocabulary is kept");
}

/// What the tokenizer reads from a GGUF file, asked of a file that is not one or for what it does not hold,
/// is an error naming the file and the key, never llama.cpp's abort.
#[test]
fn gguf_metadata_refuses_a_non_gguf_file_and_keys_of_another_type() {
    use llm::embedded::gguf::GgufMetadata;
    let dir = tempfile::tempdir().unwrap();
    let bogus = dir.path().join("not-a-model.gguf");
    std::fs::write(&bogus, b"GGUF but not really").unwrap();
    let err = GgufMetadata::open(&bogus).err().expect("not a GGUF file").to_string();
    assert!(err.contains("not-a-model.gguf") && err.contains("not a readable GGUF"), "{err}");

    let prepared = llm::embedded::setup::ensure_model(&model_dir()).expect("model setup");
    let meta = GgufMetadata::open(&prepared).unwrap();
    let err = meta.strings("general.architecture").unwrap_err().to_string(); // a string, not an array
    assert!(err.contains("general.architecture is a str, not an array of str"), "{err}");
    let err = meta.strings("tokenizer.ggml.no-such-key").unwrap_err().to_string();
    assert!(err.contains("no-such-key") && err.contains("missing"), "{err}");
    assert_eq!(meta.i32s("tokenizer.ggml.no-such-key").unwrap(), None);
    let err = meta.i32s("tokenizer.ggml.tokens").unwrap_err().to_string(); // strings, not integers
    assert!(err.contains("tokenizer.ggml.tokens is an array of str, not of i32"), "{err}");
    assert_eq!(meta.i32s("tokenizer.ggml.token_type").unwrap().map(|t| t.len()), Some(49152));
}

/// Ten ratings of one event, as a step sends them: all at once.
fn ratings() -> Vec<ChatRequest> {
    let event = "Alice's action: Alice walks to the grill and eats a burger with Bob.\n\
                 What happened: Alice eats a warm burger beside Bob, who tells her about his garden.\n";
    let schema = Schema::new(
        "rating",
        json!({"type": "object", "properties": {"value": {"type": "integer", "minimum": 0, "maximum": 10},
               "reason": {"type": "string", "maxLength": 120}}, "required": ["value", "reason"], "additionalProperties": false}),
    );
    ["hunger", "thirst", "comfort", "social connectivity", "fun", "energy", "health", "safety", "passion", "order"]
        .iter()
        .map(|d| {
            request(Some(schema.clone()), &format!("{event}Rate Alice's {d} after this event, 0 to 10, as JSON."), 60)
        })
        .collect()
}

/// Every answer is JSON, and most are the same as `expected`'s (`how` names the other way of answering).
fn assert_json_and_mostly_as(answers: &[String], expected: &[String], how: &str) {
    for text in answers {
        serde_json::from_str::<serde_json::Value>(text).unwrap_or_else(|e| panic!("{e}: {text}"));
    }
    let same = answers.iter().zip(expected).filter(|(x, y)| x == y).count();
    assert!(same * 2 > answers.len(), "only {same} of {} answers as {how}: {answers:#?}\n{expected:#?}", answers.len());
}

/// Calls sent together are decoded together (one forward pass runs a token of each), and answer as they
/// do one after another. Not always token for token: a pass over several sequences sums in another order,
/// and where the model's two best tokens nearly tie the other can win (one prompt in ten already answers
/// differently resumed from a prefix than fresh). A fault in the sequences' positions or cells would
/// change nearly every answer, so most must be the same.
#[tokio::test(flavor = "multi_thread")]
async fn calls_sent_together_decode_together_and_answer_as_one_at_a_time() {
    let requests = ratings();
    let alone = EmbeddedBackend::load_with(&model_dir(), EmbeddedOptions { sequences: 1, ..Default::default() })
        .expect("the embedded model loads");
    let mut one_at_a_time = Vec::new();
    for r in &requests {
        one_at_a_time.push(alone.chat(r).await.unwrap().text);
    }
    assert_eq!(alone.stats().widest_pass, 1);

    let together = EmbeddedBackend::load(&model_dir()).expect("the embedded model loads");
    let started = Instant::now();
    let answers = futures::future::try_join_all(requests.iter().map(|r| together.chat(r))).await.unwrap();
    let stats = together.stats();
    eprintln!("together: {stats:?} in {:?}", started.elapsed());
    let tokens: u64 = answers.iter().filter_map(|a| a.completion_tokens).sum();
    assert!(stats.widest_pass >= 2, "no pass ran two calls: {stats:?}");
    assert!(
        stats.decode_passes < tokens,
        "{} passes for {tokens} tokens: nothing was decoded together",
        stats.decode_passes
    );
    let texts: Vec<String> = answers.into_iter().map(|a| a.text).collect();
    assert_json_and_mostly_as(&texts, &one_at_a_time, "one at a time");
}

/// A cache too small for every call in flight makes some wait (or start again later): all are still
/// answered, and as they are with room to spare.
#[tokio::test(flavor = "multi_thread")]
async fn calls_that_find_no_cache_room_wait_and_are_answered() {
    let requests: Vec<ChatRequest> = ratings()
        .into_iter()
        .enumerate()
        .map(|(i, mut r)| {
            // Prompts that share nothing, so each needs cells of its own: six of them need about 1,300.
            r.messages[0].content = format!("Guest {i}. {}{}", "Note the time. ".repeat(25 + i), r.messages[0].content);
            r
        })
        .take(6)
        .collect();
    let all_at_once = |backend: EmbeddedBackend| {
        let requests = requests.clone();
        async move {
            let answers = futures::future::try_join_all(requests.iter().map(|r| backend.chat(r))).await.unwrap();
            (answers.into_iter().map(|a| a.text).collect::<Vec<String>>(), backend.stats())
        }
    };
    let (expected, _) = all_at_once(EmbeddedBackend::load(&model_dir()).expect("the embedded model loads")).await;
    let cramped = EmbeddedBackend::load_with(&model_dir(), EmbeddedOptions { sequences: 6, cells: 512 })
        .expect("the embedded model loads");
    let (answers, stats) = all_at_once(cramped).await;
    eprintln!("cramped: {stats:?}");
    assert!(stats.deferred + stats.preempted > 0, "every call found room: {stats:?}");
    assert_json_and_mostly_as(&answers, &expected, "with room");
}

/// Calls that start with room but whose answers then fill the cache: the newest is sent back to wait and
/// starts again from its prompt once another ends; every call is still answered, in full.
#[tokio::test(flavor = "multi_thread")]
async fn calls_whose_answers_outgrow_the_cache_start_again_and_are_answered() {
    let requests: Vec<ChatRequest> = (0..3)
        .map(|i| {
            let mut r = request(None, "Tell the long story of Alice's day at the party, hour by hour.", 200);
            r.messages[0].content = format!("Guest {i}. {}{}", "Note the time. ".repeat(10 + i), r.messages[0].content);
            r
        })
        .collect();
    let cramped = EmbeddedBackend::load_with(&model_dir(), EmbeddedOptions { sequences: 3, cells: 512 })
        .expect("the embedded model loads");
    let answers = futures::future::try_join_all(requests.iter().map(|r| cramped.chat(r))).await.unwrap();
    let stats = cramped.stats();
    eprintln!("outgrown: {stats:?} {:?}", answers.iter().map(|a| a.completion_tokens).collect::<Vec<_>>());
    assert!(stats.preempted > 0, "no call had to start again: {stats:?}");
    for a in &answers {
        assert!(!a.text.trim().is_empty());
    }
}

/// A system message's prefix outlives a burst of other prompts: an agent's thirty value-system calls of
/// a step once pushed its main system message out, and every step's proposal prefilled it again.
#[tokio::test(flavor = "multi_thread")]
async fn a_system_message_prefix_survives_a_burst_of_other_prompts() {
    let backend = EmbeddedBackend::load(&model_dir()).expect("the embedded model loads");
    let main = format!(
        "You are Alice, a guest at a party in Central Park. {}",
        "The park has a lake and a grill. ".repeat(20)
    );
    let ask = |system: &str, user: String| ChatRequest {
        messages: vec![ChatMessage::system(system), ChatMessage::user(user)],
        ..request(None, "", 2)
    };
    backend.chat(&ask(&main, "Propose an activity.".into())).await.unwrap();
    // Thirty prompts under another system message, each parting from the others at its own place.
    for i in 0..30 {
        let user = format!("{} Rate desire number {i}.", "Event. ".repeat(i % 7 + 1));
        backend.chat(&ask("You are simulating Alice's desires.", user)).await.unwrap();
    }
    let before = backend.stats().reused;
    backend.chat(&ask(&main, "Propose another activity.".into())).await.unwrap();
    let system = backend.count_tokens(&format!("<|im_start|>system\n{main}<|im_end|>")).unwrap() as u64;
    let reused = backend.stats().reused - before;
    assert!(reused >= system, "the main system message ({system} tokens) was prefilled again: {reused} reused");
}
