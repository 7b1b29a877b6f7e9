//! The live progress display of `d2a run`, fed by tapping the run's own turns, actions and events.

use bus_schema::{decode_sample, Action, ParticipantName, RunKeys, StepEvents, Turn};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeSet;
use zenoh::sample::Sample;

/// What the display knows.
pub struct Progress {
    bar: ProgressBar,
    thinking: BTreeSet<ParticipantName>,
    step: u32,
    restarts: u32,
    /// Set once the GM announces the end of the run.
    pub finished: bool,
}

impl Progress {
    /// A display for a run of `steps` steps (hidden when stderr is not a terminal).
    pub fn new(steps: u32, visible: bool) -> Self {
        let bar = if visible { ProgressBar::new(u64::from(steps)) } else { ProgressBar::hidden() };
        bar.set_style(
            ProgressStyle::with_template("{spinner} step {pos}/{len} [{elapsed_precise}] {msg}")
                .expect("the template is valid"),
        );
        bar.enable_steady_tick(std::time::Duration::from_millis(200));
        Self { bar, thinking: BTreeSet::new(), step: 0, restarts: 0, finished: false }
    }

    /// Prints a line above the bar.
    pub fn println(&self, line: impl AsRef<str>) {
        if self.bar.is_hidden() {
            eprintln!("{}", line.as_ref()); // no terminal: the line still reaches the log
        } else {
            self.bar.println(line);
        }
    }

    /// Counts and shows a restart of a child process.
    pub fn restarted(&mut self, line: &str) {
        self.restarts += 1;
        self.println(line);
        self.refresh();
    }

    fn refresh(&self) {
        let who: Vec<&str> = self.thinking.iter().map(|n| n.as_str()).collect();
        let mut msg = if who.is_empty() { "resolving".to_owned() } else { format!("thinking: {}", who.join(", ")) };
        if self.restarts > 0 {
            msg.push_str(&format!(" | restarts: {}", self.restarts));
        }
        self.bar.set_message(msg);
    }

    /// Updates from one tapped sample.
    pub fn observe(&mut self, sample: &Sample) {
        let key = sample.key_expr().as_str();
        if key.contains("/turn/") {
            if let Ok(turn) = decode_sample::<Turn>(sample) {
                if turn.step > self.step {
                    self.step = turn.step;
                    self.thinking.clear();
                }
                if let Some(name) = RunKeys::last_chunk(key) {
                    self.thinking.insert(name);
                }
            }
        } else if key.contains("/act/") {
            if let Ok(action) = decode_sample::<Action>(sample) {
                self.thinking.remove(&action.id.agent);
            }
        } else if key.ends_with("/event") {
            if let Ok(ev) = decode_sample::<StepEvents>(sample) {
                self.bar.set_position(u64::from(ev.step));
                if ev.finished {
                    self.finished = true;
                } else {
                    for e in &ev.entries {
                        let mark = if e.failed { " (failed)" } else { "" };
                        self.bar.println(format!("[{}] {}: {}{mark}", ev.start, e.agent, e.outcome));
                    }
                }
            }
        }
        self.refresh();
    }

    /// Clears the display.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}
