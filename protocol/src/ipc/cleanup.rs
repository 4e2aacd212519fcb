//! What runs leave in `/dev/shm` and iceoryx2's root folder (`/tmp/iceoryx2` by default),
//! found by the run's prefix `armada<len>_<id>_` in every name, and its removal.

use std::path::{Path, PathBuf};
use std::time::Duration;

use iceoryx2::prelude::Config;
use tracing::{debug, info};

use super::liveness::scan_nodes;
use crate::naming::{run_config, RunId};
use crate::LinkError;

/// The shared-memory directory iceoryx2 uses on this platform.
pub const SHM_DIR: &str = "/dev/shm";

/// iceoryx2's root folder (the same for every run: runs differ by prefix only).
fn iceoryx2_root(config: &Config) -> PathBuf {
    PathBuf::from(config.global.root_path().to_string())
}

/// Every file and directory a run has in `/dev/shm` and in iceoryx2's root folder
/// (`/tmp/iceoryx2` by default): the entries whose name starts with the run's prefix.
pub fn run_leftovers(run: &RunId) -> Result<Vec<PathBuf>, LinkError> {
    let prefix = run.prefix();
    let mut found = Vec::new();
    collect_prefixed(Path::new(SHM_DIR), &prefix, false, &mut found)?;
    collect_prefixed(&iceoryx2_root(&run_config(run)), &prefix, true, &mut found)?;
    Ok(found)
}

fn collect_prefixed(
    dir: &Path,
    prefix: &str,
    recurse: bool,
    found: &mut Vec<PathBuf>,
) -> Result<(), LinkError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(cleanup_error(dir, &e)),
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let matches = entry
            .file_name()
            .to_str()
            .is_some_and(|n| n.starts_with(prefix));
        if matches {
            found.push(path);
        } else if recurse && entry.file_type().is_ok_and(|t| t.is_dir()) {
            collect_prefixed(&path, prefix, recurse, found)?;
        }
    }
    Ok(())
}

fn cleanup_error(path: &Path, e: &std::io::Error) -> LinkError {
    LinkError::Cleanup {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Removes what a finished run leaves behind (iceoryx2 keeps one `..._global_mgmt` segment
/// per prefix after a clean exit; a crash leaves more). First reaps dead nodes of the run;
/// refuses with `Err(RunStillAlive)` if a node of the run is still alive. Returns the
/// removed paths.
///
/// A node's folder in iceoryx2's root (`nodes/<node id>/`) is named by its id, not by the
/// run: it is removed when it is empty once the run's files are gone (a process killed
/// while it created its node leaves it so).
pub fn remove_run_leftovers(run: &RunId) -> Result<Vec<PathBuf>, LinkError> {
    let config = run_config(run);
    let scan = scan_nodes(&config);
    let alive = scan.alive.len();
    if alive > 0 {
        return Err(LinkError::RunStillAlive {
            run: run.to_string(),
            alive,
        });
    }
    let (root, prefix) = (iceoryx2_root(&config), run.prefix());
    let found = run_leftovers(run)?;
    for path in &found {
        let removed = if path.is_dir() {
            std::fs::remove_dir_all(path)
        } else {
            std::fs::remove_file(path)
        };
        match removed {
            Ok(()) => debug!(path = %path.display(), "removed run leftover"),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(cleanup_error(path, &e)),
        }
        remove_emptied_folders(&root, &prefix, path);
    }
    if !found.is_empty() {
        info!(run = %run, removed = found.len(), "removed run leftovers");
    }
    Ok(found)
}

/// Removes the node folders that removing `removed`, a file of the run with `prefix`,
/// left empty: its own folder if that is a node's (two levels below `root`, such as
/// `nodes/<node id>/`), and, for a node's monitor file `nodes/<prefix><node id>.<suffix>`,
/// the folder `nodes/<node id>/` of that node. A process killed while it created its node
/// leaves such a folder (named by the node id, not the run) with at most the node's
/// details in it.
fn remove_emptied_folders(root: &Path, prefix: &str, removed: &Path) {
    let Some(folder) = removed.parent() else {
        return;
    };
    let depth = folder
        .strip_prefix(root)
        .map(|rel| rel.components().count())
        .unwrap_or(0);
    let node_id = removed
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_prefix(prefix))
        .map(|rest| &rest[..rest.bytes().take_while(u8::is_ascii_digit).count()])
        .filter(|id| !id.is_empty());
    let candidate = match (depth, node_id) {
        (1, Some(id)) => folder.join(id),
        (d, _) if d >= 2 => folder.to_path_buf(),
        _ => return,
    };
    // Fails, and leaves it, unless it is empty.
    if std::fs::remove_dir(&candidate).is_ok() {
        debug!(path = %candidate.display(), "removed an emptied node folder");
    }
}

/// The run a shared-memory or iceoryx2 file belongs to, from its name: `armada<len>_<id>_…`
/// gives `id` (the length makes the parse unambiguous). `None` for anything else.
pub fn run_of_file_name(name: &str) -> Option<RunId> {
    let rest = name.strip_prefix("armada")?;
    let digits = rest.bytes().take_while(u8::is_ascii_digit).count();
    if digits == 0 || digits > 2 {
        return None;
    }
    let len: usize = rest[..digits].parse().ok()?;
    let rest = rest[digits..].strip_prefix('_')?;
    let id = rest.get(..len)?;
    rest[len..].strip_prefix('_')?;
    let run = RunId::new(id).ok()?;
    // Round trip: the name must start with exactly this run's prefix.
    name.starts_with(&run.prefix()).then_some(run)
}

/// What one run has left in `/dev/shm` and iceoryx2's root folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Leftovers {
    /// The run.
    pub run: RunId,
    /// Its files and directories.
    pub paths: Vec<PathBuf>,
    /// Time since the newest of them was modified (zero if unknown).
    pub age: Duration,
}

/// Every run that has files in `/dev/shm` or iceoryx2's root folder, live or dead, sorted
/// by run id. `launch clean` removes those without a live process
/// ([`remove_run_leftovers`] checks).
pub fn all_leftovers() -> Result<Vec<Leftovers>, LinkError> {
    let mut found = Vec::new();
    collect_prefixed(Path::new(SHM_DIR), "armada", false, &mut found)?;
    collect_prefixed(
        &iceoryx2_root(&Config::default()),
        "armada",
        true,
        &mut found,
    )?;
    let mut runs: std::collections::BTreeMap<RunId, Leftovers> = Default::default();
    let now = std::time::SystemTime::now();
    for path in found {
        let Some(run) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(run_of_file_name)
        else {
            continue;
        };
        let age = std::fs::symlink_metadata(&path)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| now.duration_since(t).ok())
            .unwrap_or_default();
        let entry = runs.entry(run.clone()).or_insert_with(|| Leftovers {
            run,
            paths: Vec::new(),
            age: Duration::MAX,
        });
        entry.paths.push(path);
        entry.age = entry.age.min(age);
    }
    Ok(runs.into_values().collect())
}
