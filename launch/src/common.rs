//! Helpers shared by the subcommands: scenario resolution, logging, output files.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use subsystem_node::scenario::{builtin, parse_scenario, Scenario};

/// Logging to stderr, level from `RUST_LOG` (default `warn`, or `error` with `--quiet`),
/// beside the progress lines of in-process runs (`crate::progress`, its own filter).
pub fn init_tracing(quiet: bool) {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    use tracing_subscriber::Layer;
    let default = if quiet { "error" } else { "warn" };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let log = tracing_subscriber::fmt::layer()
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .with_filter(filter);
    let _ = tracing_subscriber::registry()
        .with(log)
        .with(crate::progress::layer())
        .try_init();
}

/// A scenario argument: a built-in name (`dual-arm`, `dual-arm-paper`, `ring-N`) or the
/// path of a TOML file.
pub fn load_scenario(arg: &str) -> Result<Scenario> {
    let path = Path::new(arg);
    let looks_like_file = arg.ends_with(".toml") || arg.contains('/') || path.is_file();
    if looks_like_file {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read scenario file {}", path.display()))?;
        parse_scenario(&text).with_context(|| format!("scenario file {}", path.display()))
    } else {
        builtin(arg).map_err(anyhow::Error::from)
    }
}

/// Creates `dir` and writes `name` in it.
pub fn write_output(dir: &Path, name: &str, contents: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let path = dir.join(name);
    std::fs::write(&path, contents).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}
