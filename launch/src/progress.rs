//! The live progress of `d2a run`, fed by tapping the run's own turns, telemetry, actions and events.
//!
//! On a terminal it is a status line (the step being worked on and each participant's phase) with the
//! step's events printed above it. Without one (piped to a file, under CI) the same news comes as plain
//! lines: each step's start, every action and outcome, restarts, absences, and a heartbeat naming who is
//! still thinking, so a long run never looks dead.

use bus_schema::{decode_sample, Action, AgentState, ParticipantName, RunKeys, StepEvents, Turn};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::time::Instant;
use zenoh::sample::Sample;

/// Where the progress goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// A live status line on a terminal, with events printed above it.
    Terminal,
    /// Plain lines on stderr, for files and pipes.
    Lines,
    /// Only restarts and failures (an experiment's inner runs).
    Quiet,
}

impl Output {
    /// The terminal display when stderr is one, plain lines otherwise; `Quiet` when progress is not wanted.
    pub fn detect(show_progress: bool) -> Self {
        match (show_progress, std::io::stderr().is_terminal()) {
            (false, _) => Self::Quiet,
            (true, true) => Self::Terminal,
            (true, false) => Self::Lines,
        }
    }
}

/// One participant in the step being worked on.
#[derive(Debug, Clone)]
struct Member {
    /// The `phase` of its latest telemetry for this step, shown verbatim; before any, that it has its turn.
    phase: String,
    /// Its action for this step is in.
    acted: bool,
}

/// What the display knows.
pub struct Progress {
    output: Output,
    bar: Option<ProgressBar>,
    total: u32,
    /// The step being worked on (0 before the first turn; `total + 1` for the closing turn).
    step: u32,
    step_started: Instant,
    members: BTreeMap<ParticipantName, Member>,
    restarts: u32,
    /// Set once the live GM has confirmed the end of the run (by the launcher, which asks it when an event
    /// says "finished": anyone on the bus can publish such an event, only the GM's own answer counts).
    pub finished: bool,
}

impl Progress {
    /// A display for a run of `total` steps.
    pub fn new(total: u32, output: Output) -> Self {
        let bar = (output == Output::Terminal).then(|| {
            let bar = ProgressBar::new_spinner();
            bar.set_style(
                ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}").expect("the template is valid"),
            );
            bar.enable_steady_tick(std::time::Duration::from_millis(200));
            bar
        });
        let progress = Self {
            output,
            bar,
            total,
            step: 0,
            step_started: Instant::now(),
            members: BTreeMap::new(),
            restarts: 0,
            finished: false,
        };
        progress.refresh();
        progress
    }

    /// The step being worked on (0 before the first turn; past the step count in the closing turn).
    pub fn step(&self) -> u32 {
        self.step
    }

    /// Prints a line (above the status line on a terminal).
    pub fn println(&self, line: impl AsRef<str>) {
        match &self.bar {
            Some(bar) => bar.println(line),
            None => crate::say!("{}", line.as_ref()),
        }
    }

    /// Prints a line of step-by-step news, which an experiment's quiet inner runs leave out.
    fn news(&self, line: impl AsRef<str>) {
        if self.output != Output::Quiet {
            self.println(line);
        }
    }

    /// Counts and shows a restart of a child process.
    pub fn restarted(&mut self, line: &str) {
        self.restarts += 1;
        self.println(line);
        self.refresh();
    }

    /// Which step is being worked on, e.g. `step 2/3`.
    fn step_label(&self) -> String {
        match self.step {
            0 => "starting".to_owned(),
            s if s > self.total => "closing turn".to_owned(),
            s => format!("step {s}/{}", self.total),
        }
    }

    /// `Alice: thinking, Bob: acted`: every member of the current step with its phase.
    fn phases(&self) -> String {
        let phases: Vec<String> = self
            .members
            .iter()
            .map(|(name, m)| format!("{name}: {}", if m.acted { "acted" } else { m.phase.as_str() }))
            .collect();
        phases.join(", ")
    }

    fn refresh(&self) {
        let Some(bar) = &self.bar else { return };
        let mut msg = self.step_label();
        if !self.members.is_empty() {
            msg.push_str(&format!(" | {}", self.phases()));
        }
        if self.restarts > 0 {
            msg.push_str(&format!(" | restarts: {}", self.restarts));
        }
        bar.set_message(msg);
    }

    /// A line saying who is still at work, for output without a terminal (called every heartbeat).
    pub fn heartbeat(&self) {
        if self.output != Output::Lines || self.finished || self.step == 0 {
            return;
        }
        let waiting: Vec<String> =
            self.members.iter().filter(|(_, m)| !m.acted).map(|(name, m)| format!("{name}: {}", m.phase)).collect();
        let elapsed = self.step_started.elapsed().as_secs();
        let doing = if waiting.is_empty() {
            "the GM is resolving the actions".to_owned()
        } else {
            format!("still thinking: {}", waiting.join(", "))
        };
        self.println(format!("{} ({elapsed} s): {doing}", self.step_label()));
    }

    /// Updates from one tapped sample. True when the sample announces the end of the run: a claim only,
    /// which the caller confirms with the live GM before setting [`Self::finished`].
    pub fn observe(&mut self, sample: &Sample) -> bool {
        let mut claims_end = false;
        let key = sample.key_expr().as_str();
        let from = RunKeys::last_chunk(key);
        if key.contains("/turn/") {
            if let (Ok(turn), Some(name)) = (decode_sample::<Turn>(sample), from) {
                self.turn(&turn, name);
            }
        } else if key.contains("/state/") {
            if let Ok(state) = decode_sample::<AgentState>(sample) {
                // Only a participant's own key speaks for it, and only about the step under way.
                if from.as_ref() == Some(&state.agent) && state.step == self.step {
                    if let Some(m) = self.members.get_mut(&state.agent) {
                        m.phase = state.phase;
                    }
                }
            }
        } else if key.contains("/act/") {
            if let Ok(action) = decode_sample::<Action>(sample) {
                if action.id.step == self.step {
                    if let Some(m) = self.members.get_mut(&action.id.agent) {
                        m.acted = true;
                    }
                }
            }
        } else if key.ends_with("/event") {
            if let Ok(events) = decode_sample::<StepEvents>(sample) {
                claims_end = events.finished;
                self.events(&events);
            }
        }
        self.refresh();
        claims_end
    }

    fn turn(&mut self, turn: &Turn, name: ParticipantName) {
        self.total = turn.total_steps;
        if turn.step > self.step {
            self.step = turn.step;
            self.step_started = Instant::now();
            self.members.clear();
            if turn.closing {
                self.news("closing turn: the participants settle the last outcome");
            } else {
                self.news(format!("{} begins ({} to {})", self.step_label(), turn.start, turn.end));
            }
        }
        if turn.step == self.step {
            self.members.entry(name).or_insert_with(|| Member { phase: "has its turn".to_owned(), acted: false });
        }
    }

    fn events(&mut self, events: &StepEvents) {
        if events.finished {
            // The GM's last publication repeats the last step's events with `finished`: said already.
            return;
        }
        for e in &events.entries {
            if e.absent {
                self.news(format!("[{}] {} was away (absent for step {})", events.start, e.agent, events.step));
                continue;
            }
            self.news(format!("[{}] {}: {}", events.start, e.agent, e.action));
            let mark = if e.failed { " (failed)" } else { "" };
            self.news(format!("[{}]   -> {}{mark}", events.start, e.outcome));
        }
    }

    /// Clears the display.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}
