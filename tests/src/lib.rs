//! armada's integration tests (in `tests/`), the test-only node build they start for
//! fault injection ([`fault`], the `armada-fault-node` binary), the simulated machines of
//! the multi-host tests ([`hosts`]), and the check of a test's prerequisites
//! ([`prerequisite`]).

use std::path::PathBuf;

pub mod fault;
pub mod hosts;

/// Whether a test's prerequisite (a program such as Chromium, root, network namespaces)
/// is `available`. Without it the test prints a loud `SKIPPED` line saying what is
/// missing and `how_to_get` it, and the caller returns (the test passes); with
/// `ARMADA_REQUIRE_ALL=1` in the environment (as CI sets it), a missing prerequisite
/// fails the test instead.
pub fn prerequisite(what: &str, available: bool, how_to_get: &str) -> bool {
    if available {
        return true;
    }
    let required = std::env::var("ARMADA_REQUIRE_ALL").is_ok_and(|v| v == "1");
    assert!(
        !required,
        "{what} is missing and ARMADA_REQUIRE_ALL=1 requires it: {how_to_get}"
    );
    eprintln!(
        "SKIPPED: {what} is missing ({how_to_get}); set ARMADA_REQUIRE_ALL=1 to fail instead"
    );
    false
}

/// The first of `names` found as an executable file on `PATH`, else the first of
/// `fallbacks` that exists.
pub fn find_program(names: &[&str], fallbacks: &[&str]) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    let on_path = std::env::split_paths(&path)
        .flat_map(|dir| names.iter().map(move |n| dir.join(n)))
        .find(|p| p.is_file());
    on_path.or_else(|| fallbacks.iter().map(PathBuf::from).find(|p| p.is_file()))
}
