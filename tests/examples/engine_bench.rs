//! BENCHMARK HARNESS (by hand): prefill and decode speed of the embedded engine on one prompt.
//!   cargo run -p d2a-tests --example engine_bench -- MODEL.gguf [WORDS]
use llm::embedded::EmbeddedBackend;
use llm::{Backend, ChatMessage, ChatRequest, Purpose};
use std::time::Instant;

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let mut args = std::env::args().skip(1);
    let path = args.next().expect("a model file");
    if path == "--f16" {
        let from = args.next().expect("from");
        let to = args.next().expect("to");
        llm::embedded::setup::widen(from.as_ref(), to.as_ref()).expect("convert");
        return;
    }
    let words: usize = args.next().map(|w| w.parse().expect("a number")).unwrap_or(400);
    let t = Instant::now();
    let backend = EmbeddedBackend::load_file(std::path::Path::new(&path)).expect("model");
    println!("load {:.2} s", t.elapsed().as_secs_f64());
    let body: String = (0..words).map(|i| format!("word{} ", i % 97)).collect();
    for (max_tokens, tag) in [(1u32, "prefill"), (64, "prefill+decode64")] {
        let req = ChatRequest {
            purpose: Purpose::NpcAct,
            messages: vec![
                ChatMessage::system("You are Bob."),
                ChatMessage::user(format!("{tag} {body} Now tell a long story about a party.")),
            ],
            schema: None,
            max_tokens,
            temperature: 0.0,
            seed: None,
        };
        let t = Instant::now();
        let out = backend.chat(&req).await.expect("answer");
        let s = t.elapsed().as_secs_f64();
        println!(
            "{tag}: {} prompt tokens, {} generated, {:.2} s",
            out.prompt_tokens.unwrap_or(0),
            out.completion_tokens.unwrap_or(0),
            s
        );
    }
}
