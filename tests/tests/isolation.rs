//! Isolation and access of a live run, with the real binaries: a third process
//! (`armada-intruder`, which opens the run's services with iceoryx2 directly) can neither
//! publish into nor read from any channel of it, and its wake-ups change nothing; the run's
//! files in `/dev/shm` and iceoryx2's root folder are owner-only while every node is attached.
//!
//! Both hold the run in its setup (`object=pause-in-setup:MS`, see `armada_tests::fault`),
//! when every node has opened its services. Every wait has a deadline; the [`Fixture`]
//! kills children on drop and removes the runs' shared memory.

mod util;

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::time::Duration;

use protocol::ipc::SHM_DIR;
use util::runs::{assert_clean, assert_undisturbed_cost, launched_run, start_faulty_launch, LONG};
use util::Fixture;

/// The test binary that intrudes on a run.
const INTRUDER: &str = "armada-intruder";
/// Long enough for the checks to happen while the run is held in its setup.
const PAUSE: &str = "object=pause-in-setup:2000";

/// Starts `launch run dual-arm` held in the object's setup; the fixture index of `launch`
/// and the run id, once every node is attached.
fn held_run(fx: &mut Fixture, out: &Path) -> (usize, protocol::RunId) {
    let i = start_faulty_launch(fx, out, PAUSE, &[], &[]);
    assert!(
        fx.proc(i)
            .wait_for_line("fault injection: pausing in setup", Duration::from_secs(30)),
        "the object is in its setup"
    );
    let run = launched_run(fx, i);
    (i, run)
}

fn finishes_undisturbed(fx: &mut Fixture, i: usize, out: &Path, what: &str) {
    let status = fx.proc(i).wait_timeout(LONG).expect("launch finishes");
    assert_eq!(status.code(), Some(0), "{what}: the run converges");
    assert_undisturbed_cost(out, what);
    assert_clean(fx, i);
}

#[test]
fn no_third_process_can_publish_into_or_read_from_a_live_run() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("intruder");
    let (i, run) = held_run(&mut fx, &out);
    // The object first: it replaces its response publisher when its pause ends, the one
    // moment another process could take that slot.
    for subsystem in ["object", "arm-1", "arm-2"] {
        let mut c = std::process::Command::new(util::bin(INTRUDER));
        c.args([run.as_str(), subsystem]).env("RUST_LOG", "warn");
        let intruder = fx.spawn(&format!("intruder {subsystem}"), c);
        let status = fx
            .proc(intruder)
            .wait_timeout(Duration::from_secs(20))
            .expect("the intruder finishes");
        let said = fx.proc(intruder).output();
        assert!(
            status.success(),
            "{subsystem}: every attempt was made:\n{said}"
        );
        for channel in [
            "coordinator_to_node",
            "node_to_coordinator",
            "control_to_node",
            "control_to_coordinator",
        ] {
            for refused in [
                format!("{channel}: publisher refused: ExceedsMaxSupportedPublishers"),
                format!("{channel}: subscriber refused: ExceedsMaxSupportedSubscribers"),
            ] {
                assert!(
                    said.contains(&refused),
                    "{subsystem}: expected {refused:?}:\n{said}"
                );
            }
        }
    }
    // The wake-ups it could send (two notifiers per event service) are ignored.
    finishes_undisturbed(&mut fx, i, &out, "an intruder on every channel");
}

#[test]
fn a_live_runs_shared_memory_is_owner_only() {
    let mut fx = Fixture::new();
    let out = fx.temp_dir("owner-only");
    let (i, run) = held_run(&mut fx, &out);
    let files = protocol::ipc::run_leftovers(&run).expect("list the run's files");
    // iceoryx2's root folder, /tmp/iceoryx2 by default.
    let root = std::path::PathBuf::from(protocol::run_config(&run).global.root_path().to_string());
    for dir in [Path::new(SHM_DIR), &root] {
        assert!(
            files.iter().any(|f| f.starts_with(dir)),
            "the live run has files in {}: {files:?}",
            dir.display()
        );
    }
    // iceoryx2's per-prefix management segment is the one file it makes for everyone.
    let (shared, own): (Vec<_>, Vec<_>) = files.iter().partition(|f| {
        f.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.ends_with(".global_mgmt"))
    });
    assert!(shared.len() <= 1, "one management segment: {shared:?}");
    let open: Vec<String> = own
        .iter()
        .filter_map(|f| {
            let mode = std::fs::symlink_metadata(f).ok()?.permissions().mode() & 0o7777;
            (mode & 0o077 != 0).then(|| format!("{} {mode:o}", f.display()))
        })
        .collect();
    eprintln!(
        "{} files of the live run checked, {} management segment left out",
        own.len(),
        shared.len()
    );
    assert!(open.is_empty(), "files others may use: {open:#?}");
    finishes_undisturbed(&mut fx, i, &out, "the run whose files were checked");
}
