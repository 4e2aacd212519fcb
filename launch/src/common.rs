//! Helpers shared by the subcommands: logging, output files (the scenario argument and the
//! output-folder check are `subsystem_node::app`'s, shared with the other binaries).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
pub use subsystem_node::app::{load_scenario, prepare_output_dir};

/// Logging to stderr, level from `RUST_LOG` (default `warn`, or `error` with `--quiet`),
/// beside the progress lines of in-process runs (`crate::progress`, its own filter).
pub fn init_tracing(quiet: bool) {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let default = if quiet { "error" } else { "warn" };
    let _ = tracing_subscriber::registry()
        .with(subsystem_node::app::log_layer(default))
        .with(crate::progress::layer())
        .try_init();
}

/// Creates `dir` and writes `name` in it.
pub fn write_output(dir: &Path, name: &str, contents: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output folder {}", dir.display()))?;
    let path = dir.join(name);
    std::fs::write(&path, contents).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}
