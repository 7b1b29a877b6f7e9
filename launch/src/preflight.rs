//! Checks made before a run starts any participant, for what no restart can fix: a model server that does
//! not answer would make every participant fail and be restarted until the run gives up, minutes later,
//! with "error sending request". Asked once up front, it fails in seconds and says what is wrong.

use std::error::Error as _;
use std::time::Duration;

/// Default server URLs, the same as the participants' own (`llm::LlmArgs`), so the check asks where they will.
pub const DEFAULT_OPENAI_URL: &str = "http://127.0.0.1:8080/v1";
/// The Ollama default, as in `llm::LlmArgs`.
pub const DEFAULT_OLLAMA_URL: &str = "http://127.0.0.1:11434";

/// Which API a model server speaks, which decides the cheap request that shows it answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServerApi {
    /// OpenAI-compatible: `GET {base}/models`.
    OpenAi,
    /// Ollama: `GET {base}/api/tags`.
    Ollama,
}

/// A model server every participant of a run will call.
#[derive(Debug, Clone)]
pub struct ModelServer {
    /// Its API.
    pub api: ServerApi,
    /// Its base URL as given with `--base-url` (or the default).
    pub base_url: String,
}

/// Why the model server is not usable.
#[derive(Debug, thiserror::Error)]
pub enum PreflightError {
    /// Nothing listens there.
    #[error("connection refused at {url}: is the model server running? (--llm, --base-url)")]
    Refused {
        /// The URL asked.
        url: String,
    },
    /// The server took too long to answer a trivial request.
    #[error("no answer from {url} within {secs} s (--base-url)")]
    Timeout {
        /// The URL asked.
        url: String,
        /// The time-out, in seconds.
        secs: u64,
    },
    /// The host could not be reached for another reason (name resolution, TLS, network).
    #[error("cannot reach {url}: {reason} (--base-url)")]
    Unreachable {
        /// The URL asked.
        url: String,
        /// The innermost cause.
        reason: String,
    },
    /// The server answers but refuses us.
    #[error("the model server at {url} refused the request (HTTP {status}): check the API key (OPENAI_API_KEY)")]
    Refusing {
        /// The URL asked.
        url: String,
        /// The HTTP status.
        status: u16,
    },
    /// The URL is not one.
    #[error("--base-url {url:?} is not a usable URL: {reason}")]
    BadUrl {
        /// The URL given.
        url: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl ModelServer {
    /// The URL whose answer shows the server is up.
    pub fn probe_url(&self) -> String {
        let base = self.base_url.trim_end_matches('/');
        match self.api {
            ServerApi::OpenAi => format!("{base}/models"),
            ServerApi::Ollama => format!("{base}/api/tags"),
        }
    }

    /// Asks the server once. Any HTTP answer but 401/403 counts as up: some OpenAI-compatible servers have
    /// no `/models`, and a server that answers at all can be retried by the participants.
    pub async fn check(&self, timeout: Duration) -> Result<(), PreflightError> {
        let url = self.probe_url();
        let client = reqwest::Client::builder()
            .timeout(timeout)
            .build()
            .map_err(|e| PreflightError::Unreachable { url: url.clone(), reason: innermost(&e) })?;
        let mut request = client.get(&url);
        if self.api == ServerApi::OpenAi {
            if let Some(key) = std::env::var("OPENAI_API_KEY").ok().filter(|k| !k.is_empty()) {
                request = request.bearer_auth(key);
            }
        }
        match request.send().await {
            Ok(response) if matches!(response.status().as_u16(), 401 | 403) => {
                Err(PreflightError::Refusing { url, status: response.status().as_u16() })
            }
            Ok(_) => Ok(()),
            Err(e) => Err(classify(&e, url, timeout)),
        }
    }
}

fn classify(e: &reqwest::Error, url: String, timeout: Duration) -> PreflightError {
    if e.is_builder() {
        return PreflightError::BadUrl { url, reason: innermost(e) };
    }
    if e.is_timeout() {
        return PreflightError::Timeout { url, secs: timeout.as_secs() };
    }
    let mut source = e.source();
    while let Some(cause) = source {
        if let Some(io) = cause.downcast_ref::<std::io::Error>() {
            if io.kind() == std::io::ErrorKind::ConnectionRefused {
                return PreflightError::Refused { url };
            }
        }
        source = cause.source();
    }
    PreflightError::Unreachable { url, reason: innermost(e) }
}

/// The deepest cause's message: reqwest's own ("error sending request") says nothing.
fn innermost(e: &(dyn std::error::Error + 'static)) -> String {
    let mut last = e;
    while let Some(next) = last.source() {
        last = next;
    }
    last.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_closed_port_is_connection_refused() {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let server = ModelServer { api: ServerApi::OpenAi, base_url: format!("http://127.0.0.1:{port}/v1") };
        let err = server.check(Duration::from_secs(3)).await.unwrap_err();
        assert!(matches!(err, PreflightError::Refused { .. }), "{err:?}");
        assert!(err.to_string().contains(&format!("connection refused at http://127.0.0.1:{port}/v1/models")), "{err}");
    }

    #[test]
    fn probe_urls_follow_the_api() {
        let openai = ModelServer { api: ServerApi::OpenAi, base_url: "http://h:8000/v1/".into() };
        assert_eq!(openai.probe_url(), "http://h:8000/v1/models");
        let ollama = ModelServer { api: ServerApi::Ollama, base_url: "http://h:11434".into() };
        assert_eq!(ollama.probe_url(), "http://h:11434/api/tags");
    }
}
