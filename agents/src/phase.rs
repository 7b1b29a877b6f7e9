//! What a participant is doing within its turn ("proposing", "value update 4/10", "imagining 2/3"), so a
//! run's progress can show it: the mind reports its phase, the runner publishes it on `state/<agent>` as it
//! changes (as "thinking: <phase>").

use std::sync::atomic::{AtomicUsize, Ordering};
use tokio::sync::watch;

/// Where a mind reports its phase; a reporter made with [`Default`] reports nowhere (tests, catch-up).
#[derive(Debug, Clone, Default)]
pub struct PhaseReporter(Option<watch::Sender<String>>);

impl PhaseReporter {
    /// A reporter and the receiver the runner watches.
    pub fn channel() -> (Self, watch::Receiver<String>) {
        let (tx, rx) = watch::channel(String::new());
        (Self(Some(tx)), rx)
    }

    /// The mind is now doing `phase`.
    pub fn set(&self, phase: impl Into<String>) {
        if let Some(tx) = &self.0 {
            tx.send_replace(phase.into());
        }
    }

    /// A counter of `total` pieces of work done in parallel, reported as "`label` k/total" as each ends.
    pub fn counter(&self, label: &str, total: usize) -> PhaseCounter<'_> {
        self.set(format!("{label} 0/{total}"));
        PhaseCounter { reporter: self, label: label.to_owned(), total, done: AtomicUsize::new(0) }
    }
}

/// See [`PhaseReporter::counter`].
pub struct PhaseCounter<'a> {
    reporter: &'a PhaseReporter,
    label: String,
    total: usize,
    done: AtomicUsize,
}

impl PhaseCounter<'_> {
    /// One more piece is done.
    pub fn tick(&self) {
        let done = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        self.reporter.set(format!("{} {done}/{}", self.label, self.total));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_counter_reports_each_piece_done() {
        let (reporter, rx) = PhaseReporter::channel();
        let c = reporter.counter("value update", 10);
        assert_eq!(*rx.borrow(), "value update 0/10");
        c.tick();
        c.tick();
        assert_eq!(*rx.borrow(), "value update 2/10");
        PhaseReporter::default().set("nowhere");
    }
}
