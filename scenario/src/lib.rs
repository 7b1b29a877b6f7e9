//! Scenario and NPC files: their types, loading, and validation whose errors name the offending key.
//!
//! The scenario is the single source of the world: facilities, desire dimensions, participants and the
//! clock. The launcher, the GM and every agent load the same file, so they agree without talking.

pub mod clock;
pub mod draw;
mod error;
mod model;
mod validate;

pub use clock::ClockTime;
pub use error::ScenarioError;
pub use model::*;

use std::path::Path;

/// Reads, parses and validates a scenario file.
pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
    load_with_text(path).map(|(scenario, _)| scenario)
}

/// [`load`], also returning the file's text (the GM hands it to newcomers), so the file is read once.
pub fn load_with_text(path: &Path) -> Result<(Scenario, String), ScenarioError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ScenarioError::Read { path: path.display().to_string(), source })?;
    let scenario = parse(&text).map_err(|e| e.in_file(path))?;
    Ok((scenario, text))
}

/// The SHA-256 of a scenario file's text, in hex: what a run's journal records, so that resuming the run
/// with another scenario is refused.
pub fn text_sha256(text: &str) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(text.as_bytes()).iter().map(|b| format!("{b:02x}")).collect()
}

/// Parses and validates scenario text (the file name is attached by [`load`]).
pub fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    let scenario: Scenario =
        toml::from_str(text).map_err(|e| ScenarioError::Parse { path: String::new(), message: e.to_string() })?;
    validate::scenario(&scenario)?;
    Ok(scenario)
}

/// Reads and validates a stand-alone NPC file (for NPCs that join a running party).
pub fn load_npc(path: &Path) -> Result<Participant, ScenarioError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ScenarioError::Read { path: path.display().to_string(), source })?;
    let npc: Participant = toml::from_str(&text)
        .map_err(|e| ScenarioError::Parse { path: path.display().to_string(), message: e.to_string() })?;
    validate::npc(&npc, "").map_err(|e| e.in_file(path))?;
    Ok(npc)
}
