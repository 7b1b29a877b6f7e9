//! The `d2a` command's library: running a party as separate processes, tapping the bus, validating
//! scenario files and opening a router. It links neither the GM nor the agents: it starts their binaries.

pub mod children;
pub mod evaluate;
pub mod experiment;
pub mod join;
pub mod locate;
pub mod play;
pub mod preflight;
pub mod progress;
pub mod resume;
pub mod run;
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
        "{}: ok ({} participants, {} desire dimensions, {} facilities, {}-minute steps from {})",
        path.display(),
        s.participants.len(),
        s.dimensions.len(),
        s.facilities.len(),
        s.step_minutes,
        s.start
    ))
}

/// Runs a router until `shutdown`, for parties whose participants are started by hand or on other hosts.
pub async fn router(
    listen: Vec<String>,
    connect: Vec<String>,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let session = bus_schema::open_router(&listen, &connect).await?;
    eprintln!("router listening at {}", listen.join(", "));
    shutdown.await;
    let _ = session.close().await;
    Ok(())
}
