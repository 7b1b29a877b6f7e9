//! What `d2a` says on its console (stdout and stderr), written so that a console that goes away never stops
//! the command: `d2a run ... | head -2` or a `tee` killed by the same Ctrl-C closes the pipe, and `println!`
//! would then panic mid-run. A write that fails marks that stream closed and later lines to it are dropped;
//! the run, its children and its `meta.json` carry on as if nothing happened.
//!
//! Also the launcher's log filter: zenoh's own log lines (connection errors with source paths in them, the
//! INFO line each session prints as it closes) stay out of the console unless `RUST_LOG` asks for them.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};

static STDOUT_CLOSED: AtomicBool = AtomicBool::new(false);
static STDERR_CLOSED: AtomicBool = AtomicBool::new(false);

/// Which console stream a line goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// Results a script reads (the trace's path, a page's address, tapped samples).
    Stdout,
    /// Everything said to the person at the terminal.
    Stderr,
}

/// Writes `line` and a newline to `stream`; false (and nothing more is written there) once it is closed.
pub fn line(stream: Stream, line: &str) -> bool {
    let closed = match stream {
        Stream::Stdout => &STDOUT_CLOSED,
        Stream::Stderr => &STDERR_CLOSED,
    };
    if closed.load(Ordering::Relaxed) {
        return false;
    }
    let written = match stream {
        Stream::Stdout => {
            let mut out = std::io::stdout().lock();
            writeln!(out, "{line}").and_then(|()| out.flush())
        }
        Stream::Stderr => writeln!(std::io::stderr().lock(), "{line}"),
    };
    if written.is_err() {
        closed.store(true, Ordering::Relaxed);
    }
    written.is_ok()
}

/// Whether a write to stdout has failed (its reader went away): a command whose output is its point stops.
pub fn stdout_closed() -> bool {
    STDOUT_CLOSED.load(Ordering::Relaxed)
}

/// `eprintln!` that never panics: a line for the person at the terminal.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{ let _ = $crate::console::line($crate::console::Stream::Stderr, &format!($($arg)*)); }};
}

/// `println!` that never panics: a result for whoever reads stdout.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {{ let _ = $crate::console::line($crate::console::Stream::Stdout, &format!($($arg)*)); }};
}

/// The module whose debug output holds a session's configuration, secrets included: never logged.
const QUIET_CONFIG_DUMP: &str = "zenoh::api::session=info";

/// Default log filter of `d2a` itself: this project's crates at info, nothing from zenoh or other libraries
/// (their errors reach the user as our own messages, which say what to do).
const DEFAULT_FILTER: &str =
    "off,d2a=info,launch=info,evaluation=info,bus_schema=info,llm=info,journal=info,scenario=info";

/// Logs to stderr, filtered by `RUST_LOG` when set (zenoh's lines then come as asked), else by
/// [`DEFAULT_FILTER`]. The child processes keep the common setup of `bus_schema::process::init_tracing`,
/// their logs going to files.
pub fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter = match std::env::var("RUST_LOG") {
        Ok(asked) if !asked.trim().is_empty() => {
            let filter = EnvFilter::try_new(&asked).unwrap_or_else(|_| EnvFilter::new(DEFAULT_FILTER));
            // Only debug and trace reach the dump; capping there leaves a quieter RUST_LOG as it was asked.
            let verbose = ["debug", "trace"].iter().any(|l| asked.to_ascii_lowercase().contains(l));
            if verbose {
                filter.add_directive(QUIET_CONFIG_DUMP.parse().expect("a valid directive"))
            } else {
                filter
            }
        }
        _ => EnvFilter::new(DEFAULT_FILTER),
    };
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(|| LogWriter)
        .with_ansi(ansi)
        .log_internal_errors(false)
        .try_init();
}

/// Stderr for log lines, where a failed write is a lost line (tracing would otherwise report it with
/// `eprintln!`, which panics on a closed stderr).
struct LogWriter;

impl Write for LogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if STDERR_CLOSED.load(Ordering::Relaxed) || std::io::stderr().write_all(buf).is_err() {
            STDERR_CLOSED.store(true, Ordering::Relaxed);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// An error and its causes in one line, each cause said once: a cause whose text the line already holds
/// (`cannot read F: No such file` over the io error `No such file`) is not repeated.
pub fn render_error(error: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in error.chain() {
        let said = cause.to_string();
        if said.is_empty() || text.contains(&said) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&said);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cause_already_said_is_not_repeated() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory (os error 2)");
        #[derive(Debug, thiserror::Error)]
        #[error("cannot read x.toml: {source}")]
        struct Read {
            source: std::io::Error,
        }
        let e = anyhow::Error::from(Read { source: io }).context("loading the scenario");
        assert_eq!(
            render_error(&e),
            "loading the scenario: cannot read x.toml: No such file or directory (os error 2)"
        );
        let plain = anyhow::anyhow!("inner").context("outer");
        assert_eq!(render_error(&plain), "outer: inner");
    }
}
