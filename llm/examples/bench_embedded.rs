//! BENCHMARK (not a test): the embedded backend against llama.cpp's server on the same model file and the
//! same prompts, in one run, reported as ratios; and the gain from prefix reuse on repeated-context calls.
//!
//! `cargo run --example bench_embedded` (needs `python3 -m llama_cpp.server`; see .ci/run for the install).
//! Prompt speed is measured with 1-token answers, generation speed from the extra time of 48-token answers.
//! A nonce at the start of the system prompt defeats every prefix cache where a measurement needs that.

use llm::embedded::EmbeddedBackend;
use llm::{Backend, ChatMessage, ChatRequest, OpenAiBackend, Purpose};
use std::time::{Duration, Instant};
use test_support::llama_server::{model_dir, LlamaServer};

const ROUNDS: usize = 4;

fn request(nonce: usize, user: &str, max_tokens: u32) -> ChatRequest {
    let system = format!(
        "[{nonce}] You are simulating Alice, a guest at the Enjoy Your Life party in Central Park. Everything she can \
         use: food trucks, buffet stations, snack bars, beverage stands, hydration stations, juice bars, chill-out \
         zones with bean bags, quiet tents, coffee stalls, restrooms, seating areas, shaded tents, a fitness zone, \
         networking lounges, interactive games, photo booths, a live music stage, a dance floor, comedy shows, an \
         art corner, workshops, discussion panels, meditation zones and nature walks. People present: Alice, Bob, \
         Charlie. Bob is a staff member in the networking lounge; Charlie loves taking photos."
    );
    ChatRequest {
        purpose: Purpose::Proposal,
        messages: vec![ChatMessage::system(system), ChatMessage::user(user)],
        schema: None,
        max_tokens,
        temperature: 0.0,
        seed: Some(1),
    }
}

const USERS: [&str; ROUNDS] = [
    "It is 09:00 AM. Alice feels completely isolated and thirsty. What does she do for the next 20 minutes?",
    "It is 09:20 AM. Alice just danced and feels joyful but hungry. What does she do next?",
    "It is 09:40 AM. Alice wants recognition from the other guests. What does she do next?",
    "It is 10:00 AM. Alice is getting sleepy after the dancing. What does she do next?",
];

/// (prompt tokens, seconds) for 1-token answers and (generated tokens, extra seconds) for 48-token answers.
async fn measure(backend: &dyn Backend, nonce_base: usize) -> (f64, f64, f64, f64) {
    let (mut p_tok, mut p_secs, mut g_tok, mut g_secs) = (0.0, 0.0, 0.0, 0.0);
    for (i, user) in USERS.iter().enumerate() {
        let t = Instant::now();
        let one = backend.chat(&request(nonce_base + 2 * i, user, 1)).await.expect("1-token answer");
        let t_one = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let many = backend.chat(&request(nonce_base + 2 * i + 1, user, 48)).await.expect("48-token answer");
        let t_many = t.elapsed().as_secs_f64();
        p_tok += one.prompt_tokens.unwrap_or(0) as f64;
        p_secs += t_one;
        g_tok += many.completion_tokens.unwrap_or(0).saturating_sub(1) as f64;
        g_secs += (t_many - t_one).max(1e-6);
    }
    (p_tok, p_secs, g_tok, g_secs)
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let prepared = llm::embedded::setup::ensure_model(&model_dir()).expect("model setup");
    let embedded = EmbeddedBackend::load_file(&prepared).expect("embedded model");
    let log = std::env::temp_dir().join("bench-llama-server.log");
    let server = LlamaServer::start(&prepared, &log);
    let remote = OpenAiBackend::new(&server.url, "smollm2", None, Duration::from_secs(300)).unwrap();
    // Warm both (first-call allocations), outside the measurements.
    embedded.chat(&request(999_999, "Hello.", 2)).await.unwrap();
    remote.chat(&request(999_998, "Hello.", 2)).await.unwrap();

    let (ep, eps, eg, egs) = measure(&embedded, 1000).await;
    let (sp, sps, sg, sgs) = measure(&remote, 2000).await;
    let (e_prompt, e_gen) = (ep / eps, eg / egs);
    let (s_prompt, s_gen) = (sp / sps, sg / sgs);
    println!("model file: {}", prepared.display());
    println!("embedded:          prompt {e_prompt:7.1} tok/s   generation {e_gen:6.1} tok/s");
    println!("llama.cpp server:  prompt {s_prompt:7.1} tok/s   generation {s_gen:6.1} tok/s");
    println!("ratio embedded/server: prompt {:.2}   generation {:.2}", e_prompt / s_prompt, e_gen / s_gen);

    // Prefix reuse: the same calls with one shared system prompt (reused) against a fresh one each time.
    let timed = |shared: bool| {
        let embedded = &embedded;
        async move {
            let t = Instant::now();
            for (i, user) in USERS.iter().enumerate() {
                let nonce = if shared { 77 } else { 5000 + i };
                embedded.chat(&request(nonce, user, 1)).await.unwrap();
            }
            t.elapsed().as_secs_f64()
        }
    };
    embedded.chat(&request(77, "prime the shared prefix", 1)).await.unwrap();
    let before = embedded.stats();
    let reused = timed(true).await;
    let after = embedded.stats();
    let fresh = timed(false).await;
    println!(
        "prefix reuse over {ROUNDS} calls: {reused:.2} s with reuse, {fresh:.2} s without: {:.2}x faster ({} prompt tokens reused)",
        fresh / reused,
        after.reused - before.reused
    );
    drop(server);
}
