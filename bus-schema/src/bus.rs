//! Zenoh sessions and typed publishing, so every process opens the bus and sends messages the same way.
//!
//! Topology (see DESIGN.md): one router per run; every participant is a client of it. Clients wait for the
//! router forever and retry fast, so start order never matters and a restarted router is rejoined.

use crate::codec::{decode, encode, DecodeError, WireMessage};
use crate::credentials::{Credential, CredentialError};
use std::path::{Path, PathBuf};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Session;

/// Why the bus could not be used.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The endpoint string is not a zenoh locator (e.g. `tcp/127.0.0.1:7447`).
    #[error("endpoint {endpoint:?} is not usable: {message}")]
    Endpoint {
        /// The offending endpoint.
        endpoint: String,
        /// zenoh's complaint.
        message: String,
    },
    /// zenoh refused an operation.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A credential or secret file of a `--secure` run is missing, unreadable or too widely readable.
    #[error(transparent)]
    Credential(#[from] CredentialError),
}

fn zerr(e: impl std::fmt::Display) -> BusError {
    BusError::Zenoh(e.to_string())
}

fn base_config(mode: &str) -> Result<zenoh::Config, BusError> {
    let mut config = zenoh::Config::default();
    set(&mut config, "mode", &format!("{mode:?}"))?;
    // Hermetic: only explicit endpoints, never whatever else is on the LAN.
    set(&mut config, "scouting/multicast/enabled", "false")?;
    set(&mut config, "scouting/gossip/enabled", "false")?;
    Ok(config)
}

fn endpoints_json(endpoints: &[String]) -> Result<String, BusError> {
    for e in endpoints {
        if !e.contains('/') {
            return Err(BusError::Endpoint { endpoint: e.clone(), message: "expected PROTOCOL/ADDRESS".into() });
        }
    }
    Ok(serde_json::to_string(endpoints).expect("strings serialise"))
}

/// How a client proves who it is to a `--secure` router.
///
/// Only a path: the secret stays in its 0600 file and is read here, by the process it belongs to. Clients
/// reach the router of their own host (over `tcp/127.0.0.1`); TLS is for the links between routers.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ClientSecurity {
    /// This process's credential file (`user:password`); None: no authentication (a plain run).
    pub credentials: Option<PathBuf>,
}

/// How a `--secure` router checks who connects and what each may do, and how its TLS links are set up.
#[derive(Debug, Clone, PartialEq)]
pub struct RouterSecurity {
    /// The user dictionary (`user:password` lines, 0600): whoever is not in it cannot open a session.
    pub users: PathBuf,
    /// zenoh's `access_control` section (see [`crate::acl::access_control`]).
    pub access_control: serde_json::Value,
    /// This router's own credential, presented when it links to another router.
    pub credentials: Option<PathBuf>,
    /// TLS files, for `tls/...` listeners and links to other routers.
    pub tls: Option<RouterTls>,
}

/// A router's TLS files. With them, other routers must present a certificate signed by `ca` (mutual TLS).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RouterTls {
    /// The certificate authority both ends trust.
    pub ca: PathBuf,
    /// This router's certificate (signed by `ca`), shown to whoever connects and to routers it connects to.
    pub cert: PathBuf,
    /// Its private key.
    pub key: PathBuf,
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), BusError> {
    config.insert_json5(key, value).map_err(|e| BusError::Zenoh(format!("config {key}: {e}")))
}

fn json_str(value: &str) -> String {
    serde_json::Value::String(value.to_owned()).to_string()
}

fn path_str(path: &Path) -> String {
    json_str(&path.display().to_string())
}

/// Puts this process's user and password into `config`, read from its credential file.
fn authenticate(config: &mut zenoh::Config, credentials: &Path) -> Result<(), BusError> {
    let credential = Credential::read(credentials)?;
    set(config, "transport/auth/usrpwd/user", &json_str(&credential.user))?;
    set(config, "transport/auth/usrpwd/password", &json_str(&credential.password))
}

/// The configuration of a client session to the router(s) at `endpoints`: it waits for them as long as it
/// takes. Public so that tests can derive a session that gives up instead.
pub fn client_config(endpoints: &[String], security: &ClientSecurity) -> Result<zenoh::Config, BusError> {
    let mut config = base_config("client")?;
    let list = endpoints_json(endpoints)?;
    config
        .insert_json5("connect/endpoints", &list)
        .map_err(|e| BusError::Endpoint { endpoint: list.clone(), message: e.to_string() })?;
    for (key, value) in [
        ("connect/timeout_ms", "-1"),
        ("connect/exit_on_failure", "false"),
        ("connect/retry", r#"{ period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2 }"#),
    ] {
        set(&mut config, key, value)?;
    }
    if let Some(path) = &security.credentials {
        authenticate(&mut config, path)?;
    }
    Ok(config)
}

/// Opens a client session to the router(s) at `endpoints`, waiting for them as long as it takes.
pub async fn open_client(endpoints: &[String]) -> Result<Session, BusError> {
    open_client_secure(endpoints, &ClientSecurity::default()).await
}

/// As [`open_client`], authenticating with the credential `security` names.
pub async fn open_client_secure(endpoints: &[String], security: &ClientSecurity) -> Result<Session, BusError> {
    zenoh::open(client_config(endpoints, security)?).await.map_err(zerr)
}

/// As [`open_client_secure`], but failing once `wait` has passed with no router at `endpoints` accepting the
/// session, where zenoh would keep trying for ever (and, its open being synchronous, no timeout around it
/// could stop it). A router lost after the session is open is still sought without end.
pub async fn open_client_within(
    endpoints: &[String],
    security: &ClientSecurity,
    wait: std::time::Duration,
) -> Result<Session, BusError> {
    let mut config = client_config(endpoints, security)?;
    set(&mut config, "connect/timeout_ms", &wait.as_millis().clamp(1, i64::MAX as u128).to_string())?;
    zenoh::open(config).await.map_err(zerr)
}

/// Opens a router listening at `listen`, optionally linked to other routers at `connect`.
pub async fn open_router(listen: &[String], connect: &[String]) -> Result<Session, BusError> {
    open_router_secure(listen, connect, None).await
}

/// As [`open_router`]; with `security`, only known users may open a session and each may do only what
/// the access-control list allows.
pub async fn open_router_secure(
    listen: &[String],
    connect: &[String],
    security: Option<&RouterSecurity>,
) -> Result<Session, BusError> {
    let mut config = base_config("router")?;
    let list = endpoints_json(listen)?;
    config
        .insert_json5("listen/endpoints", &list)
        .map_err(|e| BusError::Endpoint { endpoint: list.clone(), message: e.to_string() })?;
    if !connect.is_empty() {
        let list = endpoints_json(connect)?;
        config
            .insert_json5("connect/endpoints", &list)
            .map_err(|e| BusError::Endpoint { endpoint: list.clone(), message: e.to_string() })?;
        for (key, value) in [("connect/timeout_ms", "-1"), ("connect/exit_on_failure", "false")] {
            set(&mut config, key, value)?;
        }
    }
    if let Some(security) = security {
        // zenoh reads the dictionary itself; refuse one others can read before handing it over.
        check_private(&security.users)?;
        set(&mut config, "transport/auth/usrpwd/dictionary_file", &path_str(&security.users))?;
        if let Some(path) = &security.credentials {
            authenticate(&mut config, path)?;
        }
        set(&mut config, "access_control", &security.access_control.to_string())?;
        if let Some(tls) = &security.tls {
            for (key, path) in [
                ("root_ca_certificate", &tls.ca),
                ("listen_certificate", &tls.cert),
                ("listen_private_key", &tls.key),
                ("connect_certificate", &tls.cert),
                ("connect_private_key", &tls.key),
            ] {
                set(&mut config, &format!("transport/link/tls/{key}"), &path_str(path))?;
            }
            set(&mut config, "transport/link/tls/enable_mtls", "true")?;
        }
    }
    zenoh::open(config).await.map_err(|e| BusError::Endpoint { endpoint: listen.join(","), message: e.to_string() })
}

/// Refuses a secret file that group or others may access.
fn check_private(path: &Path) -> Result<(), BusError> {
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(path)
        .map_err(|source| CredentialError::Io { path: path.to_owned(), source })?
        .permissions()
        .mode()
        & 0o777;
    if mode & 0o077 != 0 {
        return Err(CredentialError::WrongMode { path: path.to_owned(), mode }.into());
    }
    Ok(())
}

/// Publishes a message reliably (congestion control Block) with its typed encoding.
///
/// `Ok` means zenoh queued it, not that anyone received it: the turn protocol re-sends what matters.
pub async fn publish<T: WireMessage>(session: &Session, key: &str, message: &T) -> Result<(), BusError> {
    session
        .put(key, encode(message))
        .encoding(T::encoding())
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(zerr)
}

/// Decodes a sample as `T`, refusing a sample whose encoding names another type or version.
pub fn decode_sample<T: WireMessage>(sample: &Sample) -> Result<T, DecodeError> {
    let encoding = sample.encoding().to_string();
    if encoding != T::encoding() {
        let ours = format!("application/x-bincode;d2a.{}.v", T::NAME);
        if let Some(found) = encoding.strip_prefix(&ours).and_then(|v| v.parse::<u16>().ok()) {
            return Err(DecodeError::WrongVersion { found, expected: crate::codec::SCHEMA_VERSION });
        }
        return Err(DecodeError::UnknownEncoding(encoding));
    }
    decode(&sample.payload().to_bytes())
}

/// The incarnations of the run's GM whose liveliness tokens are live now (normally exactly one).
pub async fn live_gm_instances(
    session: &Session,
    keys: &crate::keys::RunKeys,
) -> Result<std::collections::BTreeSet<crate::ids::InstanceId>, BusError> {
    let replies = session
        .liveliness()
        .get(keys.alive_role(crate::ids::Role::Gm))
        .timeout(std::time::Duration::from_secs(3))
        .await
        .map_err(zerr)?;
    let mut live = std::collections::BTreeSet::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            if let Some((_, crate::ids::Role::Gm, _, instance)) =
                crate::keys::RunKeys::parse_alive(sample.key_expr().as_str())
            {
                live.insert(instance);
            }
        }
    }
    Ok(live)
}

/// A reply of the GM's queryables: it says which GM incarnation answered.
pub trait FromGm: WireMessage {
    /// The answering GM incarnation.
    fn gm(&self) -> &crate::ids::InstanceId;
}

impl FromGm for crate::messages::StatusReply {
    fn gm(&self) -> &crate::ids::InstanceId {
        &self.gm
    }
}
impl FromGm for crate::messages::TurnReply {
    fn gm(&self) -> &crate::ids::InstanceId {
        &self.gm
    }
}
impl FromGm for crate::messages::HistoryReply {
    fn gm(&self) -> &crate::ids::InstanceId {
        &self.gm
    }
}
impl FromGm for crate::messages::JoinReply {
    fn gm(&self) -> &crate::ids::InstanceId {
        &self.gm
    }
}

/// Queries `key` (with `payload`, if any) and returns the first reply that decodes as `T` and comes from
/// the GM's live incarnation; replies of anyone else (a stale process, a buggy participant answering the
/// GM's queryables) are skipped with a warning. None when no live GM answered.
pub async fn query_gm<T: FromGm>(
    session: &Session,
    keys: &crate::keys::RunKeys,
    key: &str,
    payload: Option<Vec<u8>>,
) -> Option<T> {
    // Every queryable gets the query and every reply comes back: with zenoh's defaults (one best-matching
    // queryable, replies consolidated per key) a stray queryable could take the query or hide the GM's reply.
    let mut get = session
        .get(key)
        .target(zenoh::query::QueryTarget::All)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(std::time::Duration::from_secs(3));
    if let Some(p) = payload {
        get = get.payload(p);
    }
    // Who the live GM is and what the GM's queryables say are asked at the same time: each is a round trip
    // through the router, and every turn an agent takes waits on both.
    let (live, replies) = tokio::join!(live_gm_instances(session, keys), async { get.await });
    let live = match live {
        Ok(live) if !live.is_empty() => live,
        Ok(_) => return None,
        Err(e) => {
            tracing::warn!(error = %e, "cannot see the GM's liveliness");
            return None;
        }
    };
    let replies = match replies {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!(%key, error = %e, "cannot query the GM");
            return None;
        }
    };
    let mut found = None;
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => match decode::<T>(&sample.payload().to_bytes()) {
                Ok(r) if live.contains(r.gm()) => {
                    if found.is_none() {
                        found = Some(r);
                    }
                }
                Ok(r) => {
                    tracing::warn!(%key, from = %r.gm(), "ignoring a reply from a process that is not the live GM")
                }
                Err(e) => tracing::warn!(%key, error = %e, "ignoring an unreadable reply"),
            },
            Err(e) => tracing::warn!(%key, error = ?e, "query failed"),
        }
    }
    found
}
