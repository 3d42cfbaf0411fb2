//! The entry of a service process: logs to stderr (RUST_LOG, default `info`), a shutdown on
//! SIGINT/SIGTERM, then the service; an error becomes one line `program: error: …` and exit 1
//! (`EXIT_CONFIG` for a configuration error).

use std::process::ExitCode;

use crate::Shutdown;

/// Logs to stderr, filtered by RUST_LOG (default `info`); a second call does nothing.
fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt().with_writer(std::io::stderr).with_env_filter(filter).try_init();
}

/// Runs `service` with a shutdown SIGINT and SIGTERM request, after logging is set up, and
/// turns its outcome into the exit code (`program` names it in the error line).
pub fn service_main(program: &str, service: impl FnOnce(Shutdown) -> anyhow::Result<()>) -> ExitCode {
    init_logging();
    let result =
        Shutdown::on_signals().map_err(|e| anyhow::anyhow!("cannot install the signal handler: {e}")).and_then(service);
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{program}: error: {e:#}");
            if crate::is_config_error(&e) { ExitCode::from(crate::EXIT_CONFIG) } else { ExitCode::FAILURE }
        }
    }
}
