//! The `d2a` command's library: running a party as separate processes, tapping the bus, validating
//! scenario files and opening a router. It links neither the GM nor the agents: it starts their binaries.

pub mod children;
pub mod console;
pub mod credentials;
pub mod evaluate;
pub mod experiment;
pub mod join;
pub mod locate;
pub mod play;
pub mod preflight;
pub mod progress;
pub mod reproduce;
pub mod resume;
pub mod run;
pub mod served;
pub mod summary;
pub mod supervise;
pub mod tap;

/// The ordinary router endpoint.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Validates a scenario file (or an NPC file for `d2a join`) and summarises it, or says which key is wrong.
pub fn validate(path: &std::path::Path) -> Result<String, scenario::ScenarioError> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    if !text.contains("[[participants]]") && text.lines().any(|l| l.starts_with("kind")) {
        let npc = scenario::load_npc(path)?;
        return Ok(format!("{}: ok (NPC {}, {} backstory entries)", path.display(), npc.name, npc.backstory.len()));
    }
    let s = scenario::load(path)?;
    Ok(format!(
        "{}: ok ({} participants, {} desire dimensions, {} facilities, {}-minute steps from {}{})",
        path.display(),
        s.participants.len(),
        s.dimensions.len(),
        s.facilities.len(),
        s.step_minutes,
        s.start,
        if s.secure { "; requires --secure" } else { "" }
    ))
}

/// Runs a router until `shutdown`, for parties whose participants are started by hand or on other hosts.
///
/// With `security` (`d2a router --secure --run-dir DIR`), it admits only the run's credentials and enforces
/// the run's access-control list, like the router `d2a run --secure` opens.
pub async fn router(
    listen: Vec<String>,
    connect: Vec<String>,
    security: Option<bus_schema::RouterSecurity>,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    if security.is_some() {
        if let Some(plain) = connect.iter().find(|e| !e.starts_with("tls/")) {
            anyhow::bail!(
                "--connect {plain}: a --secure router links to other routers over tls/ only (the link's \
                 certificate is how the other router is known; see the README's certificate steps)"
            );
        }
    }
    let session = bus_schema::open_router_secure(&listen, &connect, security.as_ref()).await?;
    crate::say!(
        "router listening at {}{}",
        listen.join(", "),
        if security.is_some() { " (secure: authentication and access control on)" } else { "" }
    );
    shutdown.await;
    let _ = session.close().await;
    Ok(())
}
