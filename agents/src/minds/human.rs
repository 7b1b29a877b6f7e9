//! A human player (section 6.3.2's human annotators, live): a person at a terminal plays a participant. The
//! first screen shows the place, as the paper's annotators had the environment description: its text, every
//! facility and who is present (`?` or `look` shows it again at any turn). Each turn shows the time, what the
//! participant perceives and, in a desire-driven role, how it feels (the value system keeps its desires as it
//! does a baseline's, and here shows their descriptions), then reads the action from the terminal. With a
//! time-out, a turn nobody answers lets the party go on: the participant stays put.

use crate::error::AgentError;
use crate::memory::{observe, Memory};
use crate::snapshot::MindState;
use crate::tracker::ValueTracker;
use crate::Decision;
use bus_schema::{DesireReport, Turn};
use llm::LlmClient;
use scenario::{Participant, Scenario};
use std::io::Write;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, BufReader, Lines, Stdin};

/// Longest action a player may type; the rest is cut (and the player told).
pub const MAX_ACTION_CHARS: usize = 300;

/// How the player is asked.
#[derive(Debug, Clone, Default)]
pub struct HumanOptions {
    /// How long to wait for an answer before the participant stays put (None: wait as long as it takes).
    pub timeout: Option<Duration>,
}

/// A participant played from the terminal.
pub struct HumanMind {
    name: String,
    scenario: Arc<Scenario>,
    tracker: ValueTracker,
    memory: Memory,
    input: Lines<BufReader<Stdin>>,
    timeout: Option<Duration>,
    /// Whether this process has shown the place yet (a restarted player sees it again).
    shown_place: bool,
}

/// What a player types to see the place again.
pub const LOOK: [&str; 2] = ["?", "look"];

impl HumanMind {
    /// A player for `me`.
    pub fn new(
        scenario: Arc<Scenario>,
        me: &Participant,
        llm: LlmClient,
        seed: u64,
        draws: u64,
        options: &HumanOptions,
    ) -> Self {
        Self {
            name: me.name.to_string(),
            tracker: ValueTracker::new(scenario.clone(), me, llm, seed, draws),
            memory: Memory::new(scenario.d2a.memory_chars),
            scenario,
            input: BufReader::new(tokio::io::stdin()).lines(),
            timeout: options.timeout,
            shown_place: false,
        }
    }

    /// Where the player's process reports what it is doing within a turn.
    pub fn report_phases_to(&mut self, phase: crate::phase::PhaseReporter) {
        self.tracker.report_phases_to(phase);
    }

    /// Shows the turn and reads the action.
    pub async fn answer(&mut self, turn: &Turn) -> Result<Decision, AgentError> {
        let (reasoning, settled) = self.tracker.begin_turn(turn).await?;
        let settled = Some(settled);
        observe(&mut self.memory, &self.scenario, turn);
        self.memory.forget_overflow();
        if turn.closing {
            say(&format!("\n== {} ==\n{}\nThe party is over. Thank you for playing.", turn.start, outcome_line(turn)));
            return Ok(Decision { text: String::new(), settled, acted_on: None, reasoning: Some(reasoning) });
        }
        self.tracker.decay(turn.step);
        self.tracker.describe().await?;
        let acted_on = Some(self.tracker.report());
        if !self.shown_place {
            say(&self.place());
            self.shown_place = true;
        }
        say(&self.screen(turn));
        self.tracker.phase().set("waiting for the player");
        // One deadline for the turn: looking at the place does not buy more time.
        let deadline = self.timeout.map(|limit| tokio::time::Instant::now() + limit);
        let line = loop {
            let typed = match deadline {
                Some(at) => tokio::time::timeout_at(at, self.input.next_line()).await.ok(),
                None => Some(self.input.next_line().await),
            };
            match typed {
                Some(Ok(Some(line))) if LOOK.contains(&line.trim().to_lowercase().as_str()) => {
                    say(&format!("{}\n> ", self.place()));
                }
                Some(Ok(Some(line))) => break line.trim().to_owned(),
                Some(Ok(None)) | Some(Err(_)) => break String::new(), // no terminal input (closed): stay put
                None => {
                    say("(no answer in time)");
                    break String::new();
                }
            }
        };
        let mut text = if line.is_empty() { format!("{} stays put", self.name) } else { line };
        if text.chars().count() > MAX_ACTION_CHARS {
            text = text.chars().take(MAX_ACTION_CHARS).collect();
            say(&format!("(cut to {MAX_ACTION_CHARS} characters)"));
        }
        self.memory.remember(format!("[{}] {} chose to: {}", turn.start, self.name, text));
        Ok(Decision { text, settled, acted_on, reasoning: Some(reasoning) })
    }

    /// The place as the annotators had it: the environment, every facility, and who is present.
    fn place(&self) -> String {
        let mut s = format!(
            "\n== Where you are ==\n{}\nWhat there is here (nothing else exists):\n",
            self.scenario.environment
        );
        for f in &self.scenario.facilities {
            s.push_str(&format!("- {f}\n"));
        }
        s.push_str(&format!("People present: {}.", self.tracker.roster().join(", ")));
        s
    }

    fn screen(&self, turn: &Turn) -> String {
        let mut s = format!(
            "\n== {} - {} (step {} of {}) ==\nYou are {}.\n{}\n",
            turn.start,
            turn.end,
            turn.step,
            turn.total_steps,
            self.name,
            outcome_line(turn)
        );
        if !turn.perceptions.is_empty() {
            s.push_str("You notice:\n");
            for p in &turn.perceptions {
                s.push_str(&format!("- {p}\n"));
            }
        }
        s.push_str(&format!("How {} feels:\n", self.name));
        for f in self.tracker.feelings() {
            s.push_str(&format!("- {}: {}\n", f.dimension, f.text));
        }
        s.push_str(&format!(
            "What does {} do for the next {} minutes? (only what the place offers; ? or look to see the place; Enter to stay put)\n> ",
            self.name, turn.step_minutes
        ));
        s
    }

    /// Replays a turn answered in an earlier life (from the GM's history).
    pub fn catch_up(&mut self, turn: &Turn, action: Option<&bus_schema::Action>) {
        observe(&mut self.memory, &self.scenario, turn);
        if let Some(report) = action.and_then(|a| a.acted_on.as_ref().or(a.settled.as_ref())) {
            self.tracker.adopt(report, true);
        }
        if let Some(a) = action.filter(|a| !turn.closing && !a.text.is_empty()) {
            self.memory.remember(format!("[{}] {} chose to: {}", turn.start, self.name, a.text));
        }
        self.memory.forget_overflow();
    }

    /// What it needs to resume: memory and the tracker.
    pub fn state(&self) -> MindState {
        MindState { tracker: Some(self.tracker.state()), ..MindState::of_memory(&self.memory) }
    }

    /// Resumes from a saved state.
    pub fn restore(&mut self, state: &MindState) {
        state.restore_memory(&mut self.memory);
        if let Some(t) = &state.tracker {
            self.tracker.restore(t);
        }
    }

    /// Current desires, for telemetry.
    pub fn desires(&self) -> DesireReport {
        self.tracker.report()
    }
}

fn outcome_line(turn: &Turn) -> String {
    match &turn.last_outcome {
        Some(o) => format!("What happened: {}", o.text),
        None => "The day begins.".to_owned(),
    }
}

/// Prints to the player's terminal (stdout; the logs go to stderr).
fn say(text: &str) {
    let mut out = std::io::stdout().lock();
    let _ = write!(out, "{text}");
    if !text.ends_with("> ") {
        let _ = writeln!(out);
    }
    let _ = out.flush();
}
