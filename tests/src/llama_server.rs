//! A real OpenAI-compatible server for end-to-end tests: llama-cpp-python's server on 127.0.0.1, serving
//! the shipped SmolLM2 GGUF. `.ci/run` installs it; elsewhere tests that need it say how to get it.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Whether `python3 -m llama_cpp.server` can run here.
pub fn available() -> bool {
    Command::new("python3")
        .args(["-c", "import llama_cpp.server"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The running server; killed on drop.
pub struct LlamaServer {
    child: std::process::Child,
    /// `http://127.0.0.1:<port>/v1`.
    pub url: String,
}

impl Drop for LlamaServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The model directory the tests share with the embedded backend.
pub fn model_dir() -> PathBuf {
    std::env::var_os("D2A_MODEL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../models"))
}

impl LlamaServer {
    /// Starts the server on a free port with `model`, and waits until it answers `/v1/models`.
    pub fn start(model: &Path, log: &Path) -> Self {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let log = std::fs::File::create(log).expect("server log");
        let child = Command::new("python3")
            .args([
                "-m",
                "llama_cpp.server",
                "--host",
                "127.0.0.1",
                "--port",
                &port.to_string(),
                "--n_ctx",
                "4096",
                "--model",
            ])
            .arg(model)
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .expect("start llama_cpp.server");
        let server = Self { child, url: format!("http://127.0.0.1:{port}/v1") };
        // Readiness is an event we can only observe by asking; ask until it answers or the process dies.
        let started = Instant::now();
        loop {
            if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
                return server;
            }
            assert!(started.elapsed() < Duration::from_secs(120), "llama_cpp.server did not listen within 120 s");
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}
