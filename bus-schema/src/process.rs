//! How every process of the bus starts and stops: one log format, and one shutdown signal (Ctrl-C or
//! SIGTERM) that is passed into the library's `run` so it can leave the bus cleanly.

use tracing_subscriber::EnvFilter;

/// The module whose debug output holds the session's configuration, secrets included.
const QUIET_CONFIG_DUMP: &str = "zenoh::api::session=info";

/// Logs to stderr, filtered by `RUST_LOG` (default: info for this project, warnings for zenoh and llama.cpp).
pub fn init_tracing() {
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn,zenoh_transport=warn,llama-cpp-2=warn"))
        // zenoh prints its whole configuration at debug level when a session opens, the usrpwd password of
        // a `--secure` run's credential in it: that line never reaches a log, whatever RUST_LOG says.
        .add_directive(QUIET_CONFIG_DUMP.parse().expect("a valid directive"));
    // Colours only on a terminal: logs that go to files (`runs/<id>/logs`) stay greppable.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi).try_init();
}

/// Resolves on the first Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Exit code of a participant whose configuration is wrong (bad arguments, an unreadable scenario, a model
/// that cannot be set up): starting it again cannot help, so `d2a run` fails the run instead of restarting
/// it. 78 is `EX_CONFIG` of sysexits(3); every other failure exits with 1 and may be restarted.
pub const EXIT_CONFIG: u8 = 78;

/// The exit code of a binary's `main`: the error, with its causes, goes to the log and to stderr.
pub fn exit_code<E: std::fmt::Display>(binary: &str, result: Result<(), E>) -> std::process::ExitCode {
    exit_code_classified(binary, result, |_| false)
}

/// [`exit_code`], exiting with [`EXIT_CONFIG`] when `is_config` says the error is one no restart can fix.
pub fn exit_code_classified<E: std::fmt::Display>(
    binary: &str,
    result: Result<(), E>,
    is_config: impl FnOnce(&E) -> bool,
) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            let config = is_config(&e);
            let kind = if config { "configuration error: " } else { "" };
            tracing::error!("{kind}{e:#}");
            eprintln!("{binary}: {kind}{e:#}");
            if config {
                std::process::ExitCode::from(EXIT_CONFIG)
            } else {
                std::process::ExitCode::FAILURE
            }
        }
    }
}

/// A fresh process-incarnation id (16 random hex digits), so a restarted process is told apart.
pub fn new_instance_id() -> crate::InstanceId {
    let mut bytes = [0u8; 8];
    if getrandom::fill(&mut bytes).is_err() {
        // No OS randomness: fall back on time and pid, still distinct across restarts.
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
        bytes = ((nanos as u64) ^ (u64::from(std::process::id()) << 40)).to_le_bytes();
    }
    crate::InstanceId::new(format!("{:016x}", u64::from_le_bytes(bytes))).expect("hex digits are a valid id")
}
