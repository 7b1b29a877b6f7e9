//! A hand-made party: a router, the GM and participants started one process each, as a user would start
//! them on separate hosts, all sharing one argument list. Also a scripted stand-in participant (a TEST DOUBLE
//! of an agent process) that answers its turns from a fixed script, for tests that need exact actions.

use crate::procs::{exit_within, free_endpoint, participant, start_router, KillOnDrop};
use bus_schema::process::new_instance_id;
use bus_schema::{decode_sample, open_client, publish, Action, ActionId, ParticipantName, Role, RunId, RunKeys, Turn};
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::Duration;
use tempfile::TempDir;

/// The outdoor party scenario of the repository.
pub const OUTDOOR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/outdoor-party.toml");

/// How long a test waits for one of a party's processes to exit before it fails as stalled: a guard
/// against a hang (which would otherwise hold CI until its own limit), never a timing check.
pub const STALL: Duration = Duration::from_secs(300);

/// A router on a free loopback port and the arguments every process of one run shares.
pub struct HandMadeParty {
    /// Holds the run's outputs (`<run>/trace.jsonl`), the state directory and the logs.
    pub dir: TempDir,
    /// The router's endpoint.
    pub endpoint: String,
    /// The run id.
    pub run: String,
    common: Vec<String>,
    router: KillOnDrop,
}

impl HandMadeParty {
    /// Starts the router of run `run` of `scenario`, whose processes use the model at `llm_url` (an
    /// OpenAI-compatible server, usually the scripted double) and the run seed `seed`.
    pub fn start(run: &str, scenario: &str, llm_url: &str, seed: u64) -> Self {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let endpoint = free_endpoint();
        let router = start_router(&endpoint);
        let common = [
            "--connect",
            &endpoint,
            "--run",
            run,
            "--scenario",
            scenario,
            "--seed",
            &seed.to_string(),
            "--llm",
            "openai",
            "--base-url",
            llm_url,
        ]
        .map(String::from)
        .to_vec();
        Self { dir, endpoint, run: run.to_owned(), common, router }
    }

    /// Kills the router (every session loses its link at once), then, once `while_down` returns, starts a
    /// new one on the same endpoint: the participants must find it again on their own.
    pub async fn restart_router<F: std::future::Future<Output = ()>>(&mut self, while_down: F) {
        let _ = self.router.0.kill();
        let _ = self.router.0.wait();
        while_down.await;
        self.router = start_router(&self.endpoint);
    }

    /// A session on the party's router: how a test watches and pokes the run, as any client could.
    pub async fn session(&self) -> zenoh::Session {
        open_client(std::slice::from_ref(&self.endpoint)).await.expect("a session on the party's router")
    }

    /// The run's key expressions.
    pub fn keys(&self) -> RunKeys {
        RunKeys::new(RunId::new(&self.run).expect("a valid run id"))
    }

    /// Waits for `process`, started under `label`, to exit (failing the test with its log after [`STALL`]).
    pub async fn exit_of(&self, process: KillOnDrop, label: &str) -> ExitStatus {
        exit_within(process, STALL, &self.log(label)).await
    }

    /// Where participants keep their journals (`--state-dir`).
    pub fn state_dir(&self) -> PathBuf {
        self.dir.path().join("agents")
    }

    /// The run's trace file.
    pub fn trace_path(&self) -> PathBuf {
        self.dir.path().join(&self.run).join("trace.jsonl")
    }

    /// The trace as JSON values, one per line.
    pub fn trace(&self) -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(self.trace_path()).expect("the trace exists");
        text.lines().map(|l| serde_json::from_str(l).expect("every trace line is JSON")).collect()
    }

    /// The log file of a process label (`gm`, `Alice`, `Alice-2`).
    pub fn log(&self, label: &str) -> PathBuf {
        self.dir.path().join(format!("{label}.log"))
    }

    /// The GM of `steps` steps, with `extra` arguments (e.g. `--resend-ms 200`), logging to `gm.log` (or
    /// `<label>.log` when started again under another label).
    pub fn gm(&self, label: &str, steps: u32, extra: &[&str]) -> KillOnDrop {
        let mut args = self.common.clone();
        args.extend(["--steps".into(), steps.to_string(), "--out".into(), self.dir.path().display().to_string()]);
        args.extend(extra.iter().map(|s| s.to_string()));
        spawn("d2a-gm", &args, &self.log(label))
    }

    /// The participant `name` of the scenario, journaling in [`Self::state_dir`], logging to `<label>.log`.
    pub fn agent(&self, name: &str, label: &str, extra: &[&str]) -> KillOnDrop {
        self.agent_in(name, label, &self.state_dir(), extra)
    }

    /// As [`Self::agent`], journaling in `state_dir` (another host's disk).
    pub fn agent_in(&self, name: &str, label: &str, state_dir: &Path, extra: &[&str]) -> KillOnDrop {
        let mut args = self.common.clone();
        args.extend(["--name".into(), name.into(), "--state-dir".into(), state_dir.display().to_string()]);
        args.extend(extra.iter().map(|s| s.to_string()));
        spawn("d2a-agent", &args, &self.log(label))
    }
}

fn spawn(bin: &str, args: &[String], log: &Path) -> KillOnDrop {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    participant(bin, &args, log)
}

/// TEST DOUBLE of a participant process: answers each turn of `name` with `script(step)`, in-process on
/// its own zenoh session with its own liveliness token, until the closing turn is answered.
pub async fn scripted_participant(endpoint: &str, run: &str, name: &str, script: impl Fn(u32) -> String) -> Vec<Turn> {
    let session = open_client(&[endpoint.to_owned()]).await.expect("a session");
    let keys = RunKeys::new(RunId::new(run).expect("a run id"));
    let me = ParticipantName::new(name).expect("a name");
    let turns = session.declare_subscriber(keys.turn(&me)).await.expect("subscribe to turns");
    let instance = new_instance_id();
    let _token = session.liveliness().declare_token(keys.alive(Role::Agent, name, &instance)).await.expect("token");
    let mut seen: Vec<Turn> = Vec::new();
    loop {
        let turn: Turn = decode_sample(&turns.recv_async().await.expect("turns")).expect("a turn");
        let text = if turn.closing { String::new() } else { script(turn.step) };
        let action = Action {
            id: ActionId { run: keys.run().clone(), agent: me.clone(), step: turn.step },
            instance: instance.clone(),
            text,
            settled: None,
            acted_on: None,
            usage: Vec::new(),
            reasoning: None,
        };
        publish(&session, &keys.act(&me), &action).await.expect("publish the action");
        let closing = turn.closing;
        if !seen.iter().any(|t| t.step == turn.step) {
            seen.push(turn);
        }
        if closing {
            break;
        }
    }
    let _ = session.close().await;
    seen
}
