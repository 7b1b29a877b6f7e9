//! The embedded model's thread: it takes calls from the backend's channel, starts as many as there are
//! sequences and cache room for, and decodes them together, a token each per forward pass, until each is
//! answered. A call arriving while others decode joins them at the next pass (continuous batching): the
//! ten ratings of a step, sent together, decode together, and a rating's check starts as soon as its
//! rating is answered.

use super::decoding::{Decoding, Next};
use super::engine::{Engine, EngineStats, PassError, CHUNK};
use crate::backend::{BackendError, RawCompletion};
use crate::request::ChatRequest;
use std::collections::VecDeque;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};

/// One call for the engine thread, with where to send its answer.
pub(super) struct Job {
    /// What to answer.
    pub request: ChatRequest,
    /// Raised when the caller gave up (its timeout passed): the call stops at its next token.
    pub cancel: Arc<AtomicBool>,
    /// Where the answer goes.
    pub reply: tokio::sync::oneshot::Sender<Result<RawCompletion, BackendError>>,
}

impl Job {
    fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    fn answer(self, answer: Result<RawCompletion, BackendError>) {
        let _ = self.reply.send(answer);
    }
}

/// A call in flight: its job and its decoding state.
struct Flight {
    job: Job,
    decoding: Decoding,
}

/// The calls waiting and in flight, and whether the host's turn at the model is held.
struct Scheduler<'e, 'm> {
    engine: &'e mut Engine<'m>,
    waiting: VecDeque<Job>,
    /// In the order they started: the newest last, the first to wait again when the cache is full.
    flying: Vec<Flight>,
    /// Whether cache room came back (a call ended) since a call last found none: until it has, starting
    /// that call again would only fail again, after prefilling part of it.
    room_changed: bool,
}

/// Serves calls until the backend is dropped (the channel's sender with it).
pub(super) fn serve(engine: &mut Engine, queue: mpsc::Receiver<Job>, host_lock: &Path, stats: &Mutex<EngineStats>) {
    let mut s = Scheduler { engine, waiting: VecDeque::new(), flying: Vec::new(), room_changed: true };
    let mut turn: Option<HostTurn> = None;
    loop {
        if s.flying.is_empty() && s.waiting.is_empty() {
            turn = None; // the host's turn passes on between bursts of calls
            match queue.recv() {
                Ok(job) => s.waiting.push_back(job),
                Err(_) => return,
            }
        }
        s.waiting.extend(queue.try_iter());
        if turn.is_none() {
            match HostTurn::take(host_lock) {
                Ok(t) => turn = Some(t),
                Err(e) => {
                    s.waiting.drain(..).for_each(|job| job.answer(Err(e.clone())));
                    continue;
                }
            }
        }
        s.admit();
        s.step();
        *stats.lock().unwrap_or_else(|e| e.into_inner()) = s.engine.stats;
    }
}

impl Scheduler<'_, '_> {
    /// Starts waiting calls while sequences and room last.
    fn admit(&mut self) {
        while self.engine.has_free_sequence() && (self.room_changed || self.flying.is_empty()) {
            let Some(job) = self.waiting.pop_front() else { break };
            if job.cancelled() {
                job.answer(Err(BackendError::Transient(
                    "embedded model: the call was cancelled before it started".into(),
                )));
                continue;
            }
            match self.engine.start(&job.request) {
                Ok(decoding) => {
                    tracing::debug!(
                        purpose = job.request.purpose.as_str(),
                        prompt = decoding.pos,
                        reused = decoding.reused,
                        prefill_ms = decoding.started.elapsed().as_millis() as u64,
                        in_flight = self.flying.len() + 1,
                        "embedded call started"
                    );
                    self.flying.push(Flight { job, decoding });
                }
                Err(PassError::NoRoom) if !self.flying.is_empty() => {
                    tracing::debug!(in_flight = self.flying.len(), "no cache room for another call; it waits");
                    self.waiting.push_front(job);
                    self.engine.stats.deferred += 1;
                    self.room_changed = false;
                    break;
                }
                Err(PassError::NoRoom) => job.answer(Err(BackendError::Permanent(
                    "embedded model: the prompt does not fit the model's key/value cache".into(),
                ))),
                Err(PassError::Failed(e)) => job.answer(Err(e)),
            }
        }
    }

    /// Ends a call in flight with `answer`, freeing its sequence.
    fn land(&mut self, index: usize, answer: impl FnOnce(&Decoding, &Engine) -> Result<RawCompletion, BackendError>) {
        let flight = self.flying.remove(index);
        let result = answer(&flight.decoding, self.engine);
        tracing::debug!(
            purpose = flight.job.request.purpose.as_str(),
            generated = flight.decoding.generated(),
            ms = flight.decoding.started.elapsed().as_millis() as u64,
            ok = result.is_ok(),
            "embedded call ended"
        );
        self.engine.release(&flight.decoding);
        self.room_changed = true;
        flight.job.answer(result);
    }

    /// One token for every call in flight: each chooses (or ends), then all run in one pass.
    fn step(&mut self) {
        let mut i = 0;
        while i < self.flying.len() {
            let flight = &mut self.flying[i];
            if flight.job.cancelled() {
                let made = flight.decoding.generated();
                self.land(i, |_, _| {
                    Err(BackendError::Transient(format!("embedded model: the call was cancelled after {made} tokens")))
                });
                continue;
            }
            if flight.decoding.run.is_empty() {
                match flight.decoding.next() {
                    Ok(Next::Run(run)) => flight.decoding.run = run,
                    Ok(Next::Done) => {
                        self.land(i, |d, engine| d.finish(engine.tokenizer()));
                        continue;
                    }
                    Err(e) => {
                        self.land(i, |_, _| Err(e));
                        continue;
                    }
                }
            }
            i += 1;
        }
        let mut start = 0;
        while start < self.flying.len() {
            // As many calls as fit one pass (a call alone always gets one).
            let mut end = start + 1;
            let mut tokens = self.flying[start].decoding.run.len();
            while end < self.flying.len() && tokens + self.flying[end].decoding.run.len() <= CHUNK {
                tokens += self.flying[end].decoding.run.len();
                end += 1;
            }
            let mut group: Vec<&mut Decoding> = self.flying[start..end].iter_mut().map(|f| &mut f.decoding).collect();
            match self.engine.decode(&mut group) {
                Ok(()) => start = end,
                Err(PassError::NoRoom) => {
                    self.make_room();
                    return;
                }
                Err(PassError::Failed(e)) => {
                    for _ in start..end {
                        let e = e.clone();
                        self.land(start, |_, _| Err(e));
                    }
                }
            }
        }
    }

    /// The cache is full: drop the last prompt kept for reuse, else send the newest call back to wait
    /// (it starts again from its prompt once room comes back), else fail the only call.
    fn make_room(&mut self) {
        if self.engine.drop_working() {
            return;
        }
        if self.flying.len() > 1 {
            if let Some(flight) = self.flying.pop() {
                tracing::debug!(
                    in_flight = self.flying.len(),
                    "the cache is full; the newest call waits to start again"
                );
                self.engine.release(&flight.decoding);
                self.engine.stats.preempted += 1;
                self.waiting.push_front(flight.job);
                self.room_changed = false;
            }
        } else if !self.flying.is_empty() {
            self.land(0, |_, _| {
                Err(BackendError::Permanent("embedded model: the answer outgrew the model's key/value cache".into()))
            });
        }
    }
}

/// This host's turn at the model: an exclusive lock on a file beside it, released on drop (or by the
/// kernel when the process dies). A lock that cannot be taken (a read-only model directory) is logged and
/// skipped: generation still works, only without the host-wide turn-taking.
struct HostTurn(Option<std::fs::File>);

impl HostTurn {
    fn take(path: &Path) -> Result<Self, BackendError> {
        let file = match std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(path) {
            Ok(file) => file,
            Err(e) => {
                tracing::warn!(lock = %path.display(), error = %e, "cannot open the host's model lock; generating without it");
                return Ok(Self(None));
            }
        };
        file.lock().map_err(|e| BackendError::Transient(format!("locking {}: {e}", path.display())))?;
        Ok(Self(Some(file)))
    }
}

impl Drop for HostTurn {
    fn drop(&mut self) {
        if let Some(file) = &self.0 {
            let _ = file.unlock();
        }
    }
}
