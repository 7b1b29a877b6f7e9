//! `d2a play`: a person plays one participant of a running party from this terminal. Everything the player's
//! process needs (router, run id, scenario, seed, the agents' options such as initial values) comes from the
//! run's directory (`--run-dir`), or from the flags.

use crate::locate::Target;
use anyhow::Context;
use bus_schema::RunId;
use std::path::{Path, PathBuf};

/// What `d2a play` was given.
#[derive(Debug, Clone)]
pub struct PlayOptions {
    /// The participant to play.
    pub name: String,
    /// The run's directory, if given.
    pub run_dir: Option<PathBuf>,
    /// The run id, if given (else the run directory's).
    pub run: Option<RunId>,
    /// The router, if given (else the run directory's).
    pub connect: Option<String>,
    /// The scenario file, if given (else the run directory's).
    pub scenario: Option<PathBuf>,
    /// The run seed, if given (else the run directory's).
    pub seed: Option<u64>,
    /// Seconds to answer a turn.
    pub timeout_secs: Option<u64>,
    /// The player's journal directory (default: the run directory's `agents/`).
    pub state_dir: Option<PathBuf>,
    /// Credentials for a `--secure` run.
    pub secure: crate::credentials::SecureArgs,
}

/// The `d2a-agent` arguments of the player's process (model options not included).
pub fn agent_args(options: &PlayOptions) -> anyhow::Result<Vec<String>> {
    let target = Target::resolve(options.run_dir.as_deref(), options.run.clone(), options.connect.clone())?;
    let run = target.run.clone().context("name the run: --run ID or --run-dir DIR")?;
    let meta = options.run_dir.as_deref().map(read_meta).transpose()?;
    let scenario = match (&options.scenario, &meta) {
        (Some(s), _) => s.display().to_string(),
        (None, Some(m)) => m["scenario_file"].as_str().context("meta.json names no scenario_file")?.to_owned(),
        (None, None) => anyhow::bail!("name the scenario: --scenario FILE or --run-dir DIR"),
    };
    let seed = match (options.seed, &meta) {
        (Some(s), _) => s,
        (None, Some(m)) => m["seed"].as_u64().context("meta.json holds no seed")?,
        (None, None) => anyhow::bail!("name the run's seed: --seed S or --run-dir DIR"),
    };
    let name = &options.name;
    let participant =
        bus_schema::ParticipantName::new(name.as_str()).with_context(|| format!("participant {name:?}"))?;
    let security = crate::credentials::client_security(
        &options.secure,
        options.run_dir.as_deref(),
        &target,
        &crate::credentials::Holder::Participant(participant),
    )?;
    let mut args = vec!["--name".to_owned(), name.clone(), "--agent".into(), format!("{name}=human")];
    args.extend(["--run".to_owned(), run.to_string(), "--connect".into(), target.endpoint.clone()]);
    args.extend(["--scenario".to_owned(), scenario, "--seed".into(), seed.to_string()]);
    // A person at the keyboard decides when to stop waiting for a GM (one loading a model, say).
    args.extend(["--gm-wait-secs".to_owned(), "0".into()]);
    // The run's agent options (initial values, traits, ablations) apply to the player's desires too.
    if let Some(m) = &meta {
        args.extend(m["agent_args"].as_array().into_iter().flatten().filter_map(|a| a.as_str().map(String::from)));
    }
    args.extend(crate::join::security_args(&security));
    if let Some(t) = options.timeout_secs {
        args.extend(["--human-timeout-secs".to_owned(), t.to_string()]);
    }
    let state_dir = options.state_dir.clone().or_else(|| options.run_dir.as_ref().map(|d| d.join("agents")));
    if let Some(dir) = state_dir {
        args.extend(["--state-dir".to_owned(), dir.display().to_string()]);
    }
    Ok(args)
}

fn read_meta(run_dir: &Path) -> anyhow::Result<serde_json::Value> {
    let path = run_dir.join("meta.json");
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("{} is not JSON", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_directory_gives_the_router_run_scenario_seed_and_the_agents_options() {
        let dir = tempfile::tempdir().unwrap();
        let meta = serde_json::json!({"run": "r7", "endpoint": "tcp/127.0.0.1:4100", "status": "running",
            "scenario_file": "/s/party.toml", "seed": 42, "agent_args": ["--initial", "fixed:5"]});
        std::fs::write(dir.path().join("meta.json"), meta.to_string()).unwrap();
        let options = PlayOptions {
            name: "Alice".into(),
            run_dir: Some(dir.path().to_owned()),
            run: None,
            connect: None,
            scenario: None,
            seed: None,
            timeout_secs: Some(60),
            state_dir: None,
            secure: Default::default(),
        };
        let args = agent_args(&options).unwrap().join(" ");
        for part in [
            "--agent Alice=human",
            "--run r7",
            "--connect tcp/127.0.0.1:4100",
            "--scenario /s/party.toml",
            "--seed 42",
            "--initial fixed:5",
            "--human-timeout-secs 60",
        ] {
            assert!(args.contains(part), "{part:?} in {args}");
        }
        assert!(args.contains(&format!("--state-dir {}", dir.path().join("agents").display())));
        let bare = PlayOptions { run_dir: None, ..options.clone() };
        assert!(agent_args(&bare).unwrap_err().to_string().contains("--run ID or --run-dir"));

        // A secure run's directory hands the player its own credential file, by path.
        let secure = serde_json::json!({"run": "r7", "endpoint": "tcp/127.0.0.1:4100", "status": "running",
            "scenario_file": "/s/party.toml", "seed": 42, "agent_args": [], "secure": true});
        std::fs::write(dir.path().join("meta.json"), secure.to_string()).unwrap();
        let err = agent_args(&options).unwrap_err().to_string();
        assert!(err.contains("holds no credentials"), "{err}");
        let alice = crate::credentials::RunSecrets::issue(
            dir.path(),
            &RunId::new("r7").unwrap(),
            &[bus_schema::acl::Grant::Participant(bus_schema::ParticipantName::new("Alice").unwrap())],
        )
        .unwrap()
        .participant(&bus_schema::ParticipantName::new("Alice").unwrap())
        .unwrap();
        let args = agent_args(&options).unwrap().join(" ");
        assert!(args.contains(&format!("--credentials {}", alice.display())), "{args}");
        let bob = PlayOptions { name: "Bob".into(), ..options };
        let err = agent_args(&bob).unwrap_err().to_string();
        assert!(err.contains("no credential was issued to Bob"), "{err}");
    }
}
