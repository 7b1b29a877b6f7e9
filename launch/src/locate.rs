//! Finding a run: its router (from `--connect` or the run directory's `meta.json`), whether the router
//! answers, and whether a GM serves the run. Every wait here is bounded and says what it waits for, so no
//! command hangs without a word.

use bus_schema::{decode, RunId, RunKeys, StatusReply};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::time::Instant;
use zenoh::Session;

/// How long a wait may stay silent before it says what it is waiting for.
const SILENT: Duration = Duration::from_secs(1);

/// Why a run could not be reached.
#[derive(Debug, thiserror::Error)]
pub enum LocateError {
    /// Nothing answered at the router endpoint.
    #[error(
        "no router at {endpoint} within {secs} s: is `d2a run` (or `d2a router`) running there? \
         (pass --connect ENDPOINT, --run-dir DIR, or a longer --wait-secs)"
    )]
    NoRouter {
        /// The endpoint tried.
        endpoint: String,
        /// The time-out, in seconds.
        secs: u64,
    },
    /// Something listens at the endpoint (a router, as far as can be told) but it admitted no session: a
    /// `--secure` run's router refusing the credential given, or a session without one.
    #[error("{said}")]
    Refused {
        /// The endpoint tried.
        endpoint: String,
        /// What was refused and how to pass a credential (see [`refused`]).
        said: String,
    },
    /// The router answers but no GM serves the run.
    #[error(
        "no GM of run {run} answered at {endpoint} within {secs} s: is the run id right (`d2a run` prints it), \
         and is the run still going? (a finished run has no GM)"
    )]
    NoGm {
        /// The run asked for.
        run: RunId,
        /// The router endpoint.
        endpoint: String,
        /// The time-out, in seconds.
        secs: u64,
    },
    /// The run directory has no readable metadata.
    #[error("{path}: {message} (is this a run directory, as `d2a run` printed it?)")]
    Meta {
        /// The `meta.json` tried.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// zenoh refused to open a session.
    #[error(transparent)]
    Bus(#[from] bus_schema::BusError),
}

/// Why a router that is up admitted no session, and how to pass the credential it wants.
fn refused(endpoint: &str, credential: Option<&Path>, secs: u64) -> String {
    match credential {
        Some(file) => format!(
            "no router at {endpoint} accepted the credential in {} within {secs} s: a router is up there and \
             refused it, so it is not one of this run's (a --secure router admits only its own run's credentials, \
             read when it opened); pass the run's with --run-dir DIR, or another with --credentials FILE",
            file.display()
        ),
        None => format!(
            "no router at {endpoint} admitted a session without a credential within {secs} s: a router is up \
             there and refused it, so the run is --secure; pass its credential: --run-dir DIR (the run's \
             secrets/ hold it), or --secure --credentials FILE"
        ),
    }
}

/// Whether something accepts TCP connections at a `tcp/HOST:PORT` endpoint (false for other transports).
fn listening(endpoint: &str) -> bool {
    let Some(address) = endpoint.strip_prefix("tcp/").and_then(|a| std::net::ToSocketAddrs::to_socket_addrs(a).ok())
    else {
        return false;
    };
    address.into_iter().any(|a| std::net::TcpStream::connect_timeout(&a, Duration::from_millis(500)).is_ok())
}

/// What `d2a run` recorded about a run in `meta.json`.
#[derive(Debug, Clone)]
pub struct RunMeta {
    /// The run id.
    pub run: RunId,
    /// The router endpoint the run's processes use.
    pub endpoint: String,
    /// `running`, `finished`, `interrupted` or `failed`.
    pub status: String,
    /// Whether the run is `--secure`: its processes need credentials (from its `secrets/`).
    pub secure: bool,
    /// The model options the run's processes were given (`--llm openai --model ...`), when recorded.
    pub llm_args: Option<Vec<String>>,
}

impl RunMeta {
    /// Reads `DIR/meta.json`.
    pub fn read(run_dir: &Path) -> Result<Self, LocateError> {
        let path = run_dir.join("meta.json");
        let fail = |message: String| LocateError::Meta { path: path.clone(), message };
        let text = std::fs::read_to_string(&path).map_err(|e| fail(e.to_string()))?;
        let meta: serde_json::Value = serde_json::from_str(&text).map_err(|e| fail(e.to_string()))?;
        let field = |name: &str| {
            meta[name].as_str().map(str::to_owned).ok_or_else(|| fail(format!("no string field `{name}`")))
        };
        let run = RunId::new(field("run")?).map_err(|e| fail(e.to_string()))?;
        let secure = meta["secure"].as_bool().unwrap_or(false);
        let llm_args =
            meta["llm_args"].as_array().map(|args| args.iter().filter_map(|a| a.as_str().map(str::to_owned)).collect());
        Ok(Self { run, endpoint: field("endpoint")?, status: field("status")?, secure, llm_args })
    }

    /// Whether the run ended normally (its trace is complete).
    pub fn finished(&self) -> bool {
        self.status == "finished"
    }
}

/// Which run a command is about and where its router is, from `--run-dir`, `--run` and `--connect`.
#[derive(Debug, Clone)]
pub struct Target {
    /// The run, if one was named.
    pub run: Option<RunId>,
    /// The router endpoint.
    pub endpoint: String,
    /// The run's metadata, when a run directory was given.
    pub meta: Option<RunMeta>,
    /// How to authenticate to the run's router (none unless the run is `--secure`; see
    /// [`crate::credentials::client_security`]).
    pub security: bus_schema::ClientSecurity,
}

impl Target {
    /// Resolves the target: an explicit `--connect` wins over the run directory's endpoint, which wins over
    /// the default; a `--run` that contradicts the run directory is an error.
    pub fn resolve(run_dir: Option<&Path>, run: Option<RunId>, connect: Option<String>) -> Result<Self, LocateError> {
        let meta = run_dir.map(RunMeta::read).transpose()?;
        if let (Some(meta), Some(run), Some(dir)) = (&meta, &run, run_dir) {
            if &meta.run != run {
                return Err(LocateError::Meta {
                    path: dir.join("meta.json"),
                    message: format!("it is run {}, not --run {run}", meta.run),
                });
            }
        }
        let endpoint = connect
            .or_else(|| meta.as_ref().map(|m| m.endpoint.clone()))
            .unwrap_or_else(|| crate::DEFAULT_ENDPOINT.to_owned());
        Ok(Self {
            run: run.or_else(|| meta.as_ref().map(|m| m.run.clone())),
            endpoint,
            meta,
            security: bus_schema::ClientSecurity::default(),
        })
    }
}

/// Opens a client session at `endpoint` and waits (at most `wait`) until it reaches a router.
///
/// `who` prefixes the message printed when the router does not answer at once.
pub async fn connect(
    endpoint: &str,
    security: &bus_schema::ClientSecurity,
    wait: Duration,
    who: &str,
) -> Result<Session, LocateError> {
    let deadline = Instant::now() + wait;
    // Nothing there, or a router that turned the session away (a --secure one, over its credential).
    let no_router = || {
        if listening(endpoint) {
            LocateError::Refused {
                endpoint: endpoint.to_owned(),
                said: refused(endpoint, security.credentials.as_deref(), wait.as_secs()),
            }
        } else {
            LocateError::NoRouter { endpoint: endpoint.to_owned(), secs: wait.as_secs() }
        }
    };
    // zenoh's `open` may hold its thread while it tries the endpoint, so a time-out on it alone would never
    // fire: it runs as its own task, and the wait says what it waits for while that task tries.
    let started = Instant::now();
    let endpoints = vec![endpoint.to_owned()];
    // A missing or unreadable credential is said at once, not waited on.
    let config = bus_schema::client_config(&endpoints, security)?;
    let mut opening = tokio::spawn(async move { zenoh::open(config).await });
    let mut said = false;
    let session = loop {
        match tokio::time::timeout(SILENT, &mut opening).await {
            Ok(Ok(Ok(session))) => break session,
            Ok(Ok(Err(e))) => return Err(bus_schema::BusError::Zenoh(e.to_string()).into()),
            Ok(Err(e)) => return Err(bus_schema::BusError::Zenoh(e.to_string()).into()),
            Err(_) if Instant::now() >= deadline => {
                opening.abort();
                return Err(no_router());
            }
            Err(_) => {
                if !said {
                    crate::say!("{who}: waiting for a router at {endpoint} (giving up after {} s)", wait.as_secs());
                    said = true;
                }
            }
        }
    };
    while session.info().routers_zid().await.next().is_none() {
        if Instant::now() >= deadline {
            let _ = session.close().await;
            return Err(no_router());
        }
        if !said && started.elapsed() >= SILENT {
            crate::say!("{who}: waiting for a router at {endpoint} (giving up after {} s)", wait.as_secs());
            said = true;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    Ok(session)
}

/// Asks the run's GM where the run stands (`gm/status`), waiting (at most `wait`) for a GM to answer.
pub async fn gm_status(
    session: &Session,
    run: &RunId,
    endpoint: &str,
    wait: Duration,
    who: &str,
) -> Result<StatusReply, LocateError> {
    let deadline = Instant::now() + wait;
    let key = RunKeys::new(run.clone()).gm_status();
    let started = Instant::now();
    let mut said = false;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if let Some(status) = ask_status(session, &key, left.min(Duration::from_secs(1))).await {
            return Ok(status);
        }
        if Instant::now() >= deadline {
            return Err(LocateError::NoGm { run: run.clone(), endpoint: endpoint.to_owned(), secs: wait.as_secs() });
        }
        if !said && started.elapsed() >= SILENT {
            crate::say!("{who}: waiting for the GM of run {run} at {endpoint} (giving up after {} s)", wait.as_secs());
            said = true;
        }
        // A query that found no queryable returns at once; do not spin on it.
        tokio::time::sleep(Duration::from_millis(100).min(left)).await;
    }
}

async fn ask_status(session: &Session, key: &str, timeout: Duration) -> Option<StatusReply> {
    let replies = session.get(key).timeout(timeout.max(Duration::from_millis(100))).await.ok()?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            if let Ok(status) = decode::<StatusReply>(&sample.payload().to_bytes()) {
                return Some(status);
            }
        }
    }
    None
}
