//! BENCHMARK HARNESS (by hand): our llama forward pass against candle-transformers' on the same weights,
//! alternating in one run: prefill of N tokens, then 64 single-token steps.
//!   cargo run -p d2a-tests --example forward_bench -- MODEL.gguf [TOKENS]
use candle_core::quantized::gguf_file;
use candle_core::{Device, Tensor};
use candle_transformers::models::quantized_llama::ModelWeights;
use std::time::Instant;

/// CPU seconds this process has used (user and system): steadier than wall time on a busy machine.
fn cpu() -> f64 {
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 / 1e6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn main() {
    let mut args = std::env::args().skip(1);
    let path = args.next().expect("a model file");
    let n: usize = args.next().map(|w| w.parse().expect("a number")).unwrap_or(900);
    let read = || {
        let mut file = std::fs::File::open(&path).unwrap();
        let content = gguf_file::Content::read(&mut file).unwrap();
        (content, file)
    };
    let (content, mut file) = read();
    let mut ours = llm::embedded::model::Llama::from_gguf(&content, &mut file, &Device::Cpu).unwrap();
    let (content, mut file) = read();
    let theirs = ModelWeights::from_gguf(content, &mut file, &Device::Cpu).unwrap();
    let prompt: Vec<u32> = (0..n as u32).map(|i| 1 + (i * 7919) % 49000).collect();
    for round in 0..2 {
        let (t, c) = (Instant::now(), cpu());
        let mut cache = ours.new_cache().unwrap();
        for chunk in prompt.chunks(256) {
            ours.forward(chunk, &mut cache).unwrap();
        }
        let (prefill, prefill_cpu) = (t.elapsed().as_secs_f64(), cpu() - c);
        let (t, c) = (Instant::now(), cpu());
        for i in 0..64u32 {
            ours.forward(&[100 + i], &mut cache).unwrap();
        }
        println!(
            "round {round} ours:   prefill {n} in {prefill:.2} s ({prefill_cpu:.2} s CPU), 64 decode steps in {:.2} s ({:.2} s CPU)",
            t.elapsed().as_secs_f64(),
            cpu() - c
        );
        let mut model = theirs.clone();
        let (t, c) = (Instant::now(), cpu());
        for (i, chunk) in prompt.chunks(256).enumerate() {
            model.forward(&Tensor::new(chunk, &Device::Cpu).unwrap().unsqueeze(0).unwrap(), i * 256).unwrap();
        }
        let (prefill, prefill_cpu) = (t.elapsed().as_secs_f64(), cpu() - c);
        let (t, c) = (Instant::now(), cpu());
        for i in 0..64usize {
            model.forward(&Tensor::new(&[100 + i as u32], &Device::Cpu).unwrap().unsqueeze(0).unwrap(), n + i).unwrap();
        }
        println!(
            "round {round} candle: prefill {n} in {prefill:.2} s ({prefill_cpu:.2} s CPU), 64 decode steps in {:.2} s ({:.2} s CPU)",
            t.elapsed().as_secs_f64(),
            cpu() - c
        );
    }
}
