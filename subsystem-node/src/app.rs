//! What every binary of the workspace shares: logging set-up, the scenario argument, the
//! output folder, durations from the command line. Binary support only (it reports with
//! `anyhow` context, as binaries do); the numerical core does not use it.

use std::path::Path;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::Layer;

use crate::scenario::{builtin, parse_scenario, Scenario};

/// The stderr log layer: `RUST_LOG` wins, else `default_filter` (for example
/// `"warn,subsystem_node=info,protocol=info"`); colours only on a terminal.
pub fn log_layer<S>(default_filter: &str) -> impl Layer<S>
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
{
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    tracing_subscriber::fmt::layer()
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .with_filter(filter)
}

/// Installs [`log_layer`] as the process's only subscriber (a second call does nothing).
pub fn init_tracing(default_filter: &str) {
    let _ = tracing_subscriber::registry()
        .with(log_layer(default_filter))
        .try_init();
}

/// Whether a scenario argument names a file rather than a built-in: it contains a `/` or
/// ends in `.toml`. A built-in name always means the built-in, even where a file of that
/// name sits in the working folder (write `./dual-arm` for the file).
pub fn is_scenario_path(arg: &str) -> bool {
    arg.contains('/') || arg.ends_with(".toml")
}

/// A scenario argument: a built-in name (`dual-arm`, `dual-arm-paper`, `ring-N`, ...) or
/// the path of a TOML file (see [`is_scenario_path`]).
pub fn load_scenario(arg: &str) -> Result<Scenario> {
    if !is_scenario_path(arg) {
        return builtin(arg).map_err(anyhow::Error::from);
    }
    let path = Path::new(arg);
    if path.is_dir() {
        bail!("scenario {} is a folder, not a TOML file", path.display());
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scenario file {}", path.display()))?;
    parse_scenario(&text).with_context(|| format!("in scenario file {}", path.display()))
}

/// A positive number of seconds from option `--what`.
pub fn seconds(what: &str, s: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .with_context(|| format!("--{what} must be a positive number of seconds, got {s}"))
}

/// Creates the output folder `dir` and checks that files can be written in it, before any
/// work: a run must not compute for minutes and then lose its results.
pub fn prepare_output_dir(dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        bail!("output folder {} exists and is not a folder", dir.display());
    }
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let probe = dir.join(format!(".armada-write-test-{}", std::process::id()));
    std::fs::write(&probe, b"")
        .with_context(|| format!("output folder {} is not writable", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// The command line of a thin binary, or the exit code after clap printed why not:
/// 0 for `--help` and `--version`, 1 for a usage error (2 is not used by the binaries; 3
/// means "ran, did not converge").
pub fn parse_args<P: clap::Parser>() -> std::result::Result<P, std::process::ExitCode> {
    P::try_parse().map_err(|e| {
        let _ = e.print();
        if e.use_stderr() {
            std::process::ExitCode::FAILURE
        } else {
            std::process::ExitCode::SUCCESS
        }
    })
}
