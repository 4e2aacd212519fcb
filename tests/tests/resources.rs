//! The resource guard, against the real binaries: a run too large for the machine's
//! memory, or one with more subsystem processes than one machine may run, is refused
//! within a second with the guard's message, and nothing of it starts (no child process,
//! no shared memory); and the estimate the guard uses is an upper bound of the peak
//! resident memory that runs measure (`result.json`'s `processes[].peak_rss_kb`), within
//! a small factor.

mod util;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use coordinator::coordination::CoordinationOptions;
use coordinator::resources::{estimate, human, Placement};
use subsystem_node::scenario::parse_scenario;
use util::{bin, result, Fixture, Proc};

/// The guard's memory message, and its process-limit message.
const OUT_OF_MEMORY: &str = "of memory at once but the machine has";
const TOO_MANY: &str = "subsystem processes, more than the";

fn dual_arm_with(intervals: usize, substeps: usize) -> String {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/dual-arm.toml"),
    )
    .expect("scenarios/dual-arm.toml");
    let text = text.replacen("intervals = 10\n", &format!("intervals = {intervals}\n"), 1);
    let text = text.replacen("substeps = 20\n", &format!("substeps = {substeps}\n"), 1);
    let horizon = format!("intervals = {intervals}\ninterval = 0.1\nsubsteps = {substeps}\n");
    assert!(text.contains(&horizon), "the edit did not apply");
    text
}

/// Everything of the run ids that `launch` with process id `pid` makes (`r<pid hex>-...`):
/// processes whose environment names such a run, and files in `/dev/shm` or
/// `/tmp/iceoryx2` under such a prefix.
fn traces_of_runs_of(pid: u32) -> Vec<String> {
    let tag = format!("_r{pid:x}-");
    let env = format!("ARMADA_RUN=r{pid:x}-");
    let mut found = Vec::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        let mut stack = vec![std::path::PathBuf::from(dir)];
        while let Some(d) = stack.pop() {
            for entry in std::fs::read_dir(&d).into_iter().flatten().flatten() {
                let path = entry.path();
                if path.to_string_lossy().contains(&tag) {
                    found.push(path.display().to_string());
                }
                if path.is_dir() {
                    stack.push(path);
                }
            }
        }
    }
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let environ = entry.path().join("environ");
        if let Ok(bytes) = std::fs::read(&environ) {
            if bytes
                .split(|b| *b == 0)
                .any(|v| v.starts_with(env.as_bytes()))
            {
                found.push(format!("process {}", entry.path().display()));
            }
        }
    }
    found
}

/// Runs `program args` (RUST_LOG=debug, so that a spawn would be logged); returns the exit
/// code, the output and how long it took, and checks that nothing of a run started.
fn refused(program: &str, args: &[&str]) -> (Option<i32>, String, Duration) {
    let mut c = Command::new(bin(program));
    c.args(args)
        .env("RUST_LOG", "debug")
        .env_remove("ARMADA_RUN");
    if program == "coordinator" {
        c.env("ARMADA_RUN", "guard-refusal");
    }
    let t0 = Instant::now();
    let mut p = Proc::spawn(program, c);
    let pid = p.pid();
    let status = p.wait_timeout(Duration::from_secs(30));
    let took = t0.elapsed();
    let out = p.output();
    if status.is_none() {
        p.kill();
    }
    assert!(
        status.is_some(),
        "{program} {args:?} did not finish:\n{out}"
    );
    for started in [
        "starting the processes of the run",
        "spawned",
        "waiting for the nodes",
    ] {
        assert!(
            !out.contains(started),
            "{program} {args:?} started something ({started}):\n{out}"
        );
    }
    let traces = traces_of_runs_of(pid);
    assert!(traces.is_empty(), "{program} {args:?} left {traces:?}");
    if program == "coordinator" {
        let prefix = protocol::RunId::new("guard-refusal").unwrap().prefix();
        let shm: Vec<_> = std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .collect();
        assert!(shm.is_empty(), "the coordinator created {shm:?}");
    }
    (status.and_then(|s| s.code()), out, took)
}

#[test]
fn a_horizon_too_large_for_the_machine_is_refused_within_a_second() {
    let mut fx = Fixture::new();
    let dir = fx.temp_dir("guard-memory");
    let path = dir.join("long.toml");
    std::fs::write(&path, dual_arm_with(100_000, 10)).unwrap();
    let file = path.to_str().unwrap();
    let out_dir = dir.join("out");
    let out = out_dir.to_str().unwrap();
    let cases: [(&str, Vec<&str>); 4] = [
        ("launch", vec!["run", file, "--out", out]),
        (
            "launch",
            vec!["run", file, "--transport", "in-process", "--out", out],
        ),
        ("launch", vec!["centralized", file, "--out", out]),
        ("coordinator", vec![file, "--out", out]),
    ];
    for (program, args) in cases {
        let (code, out, took) = refused(program, &args);
        assert_eq!(code, Some(1), "{program} {args:?}:\n{out}");
        assert!(out.contains(OUT_OF_MEMORY), "{program} {args:?}:\n{out}");
        assert!(
            out.contains("horizon.intervals = 100000, horizon.substeps = 10"),
            "{program} {args:?}: the error does not name the fields:\n{out}"
        );
        assert!(
            took < Duration::from_secs(1),
            "{program} {args:?}: {took:?}"
        );
    }
    assert!(
        !out_dir.exists(),
        "a refused run wrote {}",
        out_dir.display()
    );
}

#[test]
fn more_subsystem_processes_than_the_limit_are_refused_within_a_second() {
    let (code, out, took) = refused("launch", &["run", "ring-999", "--out", "/nonexistent"]);
    assert_eq!(code, Some(1), "{out}");
    assert!(
        out.contains(&format!("1000 {TOO_MANY} 128")),
        "ring-999:\n{out}"
    );
    assert!(took < Duration::from_secs(1), "ring-999: {took:?}");
    // The limit is an option: dual-arm's 3 subsystem processes exceed 2 and fit 3.
    let (code, out, _) = refused(
        "launch",
        &[
            "run",
            "dual-arm",
            "--max-processes",
            "2",
            "--out",
            "/nonexistent",
        ],
    );
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains(&format!("3 {TOO_MANY} 2")), "{out}");
    let mut fx = Fixture::new();
    let dir = fx.temp_dir("guard-limit");
    let i = fx.launch_run(
        "launch",
        &["dual-arm", "--max-processes", "3", "--max-iterations", "1"],
        &dir,
        &[],
    );
    let status = fx.proc(i).wait_timeout(Duration::from_secs(120));
    assert_eq!(
        status.and_then(|s| s.code()),
        Some(3),
        "{}",
        fx.proc(i).output()
    );
}

/// `intervals = 5000` with 20 substeps: refused up front where the estimate does not fit
/// the machine's available memory; where it fits, it runs (one iteration) to its end.
#[test]
fn a_long_fine_horizon_is_refused_or_runs_as_the_estimate_says() {
    let text = dual_arm_with(5000, 20);
    let scenario = parse_scenario(&text).expect("valid scenario");
    let run = estimate(
        &scenario,
        &CoordinationOptions::default(),
        Placement::Processes,
    );
    let available = coordinator::machine::available_memory().expect("MemAvailable");
    let mut fx = Fixture::new();
    let dir = fx.temp_dir("guard-5000");
    let path = dir.join("long.toml");
    std::fs::write(&path, &text).unwrap();
    let file = path.to_str().unwrap();
    if run.at_once > available as f64 {
        let (code, out, took) = refused("launch", &["run", file, "--out", "/nonexistent"]);
        assert_eq!(code, Some(1), "{out}");
        assert!(out.contains(OUT_OF_MEMORY), "{out}");
        assert!(took < Duration::from_secs(1), "{took:?}");
    } else {
        let out = dir.join("out");
        let i = fx.launch_run("launch", &[file, "--max-iterations", "1"], &out, &[]);
        let status = fx.proc(i).wait_timeout(Duration::from_secs(3600));
        let code = status.and_then(|s| s.code());
        assert!(matches!(code, Some(0) | Some(3)), "{}", fx.proc(i).output());
    }
}

/// One measured process against its estimate.
struct Row {
    what: String,
    measured_kb: u64,
    estimate_kb: u64,
}

fn measure(fx: &mut Fixture, dir: &Path, scenario: &str, args: &[&str]) -> serde_json::Value {
    let mut c = Command::new(bin("launch"));
    c.args(args)
        .arg(scenario)
        .args(["--max-iterations", "2", "--quiet", "--out"])
        .arg(dir);
    let i = fx.spawn("launch", c);
    let status = fx.proc(i).wait_timeout(Duration::from_secs(600));
    let code = status.and_then(|s| s.code());
    assert!(
        matches!(code, Some(0) | Some(3)),
        "launch {args:?} {scenario}: {code:?}\n{}",
        fx.proc(i).output()
    );
    result(dir)
}

fn peak(r: &serde_json::Value, name: &str) -> u64 {
    r["processes"]
        .as_array()
        .expect("processes")
        .iter()
        .find(|p| p["name"] == name)
        .and_then(|p| p["peak_rss_kb"].as_u64())
        .unwrap_or_else(|| panic!("no peak_rss_kb of {name}"))
}

/// Largest estimate over measured peak resident memory the calibration accepts.
const FACTOR: f64 = 3.0;

#[test]
fn the_estimate_is_an_upper_bound_of_measured_peak_memory() {
    let mut fx = Fixture::new();
    let dir = fx.temp_dir("guard-calibration");
    let mut rows = Vec::new();
    let options = CoordinationOptions::default();
    for (name, intervals, substeps) in [("dual-arm", 10, 20), ("n40", 40, 20), ("s100", 10, 100)] {
        let text = dual_arm_with(intervals, substeps);
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, &text).unwrap();
        let file = path.to_str().unwrap();
        let scenario = parse_scenario(&text).unwrap();
        let kb = |p: Placement, process: &str| {
            let e = estimate(&scenario, &options, p);
            let found = e
                .processes
                .iter()
                .find(|q| q.name == process)
                .expect("process");
            (found.estimate.total() / 1024.0) as u64
        };
        let label = format!("N = {intervals}, s = {substeps}");
        let r = measure(&mut fx, &dir.join(format!("{name}-proc")), file, &["run"]);
        for process in ["arm-1", "object", "coordinator"] {
            rows.push(Row {
                what: format!("{label}: {process} (processes)"),
                measured_kb: peak(&r, process),
                estimate_kb: kb(Placement::Processes, process),
            });
        }
        let r = measure(
            &mut fx,
            &dir.join(format!("{name}-inproc")),
            file,
            &["run", "--transport", "in-process"],
        );
        rows.push(Row {
            what: format!("{label}: launch (in-process)"),
            measured_kb: peak(&r, "launch"),
            estimate_kb: kb(Placement::InProcess, "launch"),
        });
        let r = measure(
            &mut fx,
            &dir.join(format!("{name}-central")),
            file,
            &["centralized"],
        );
        rows.push(Row {
            what: format!("{label}: launch centralized"),
            measured_kb: peak(&r, "launch"),
            estimate_kb: kb(Placement::Centralized, "launch"),
        });
    }
    let mut table =
        String::from("| process | measured peak RSS | estimate | ratio |\n|---|---|---|---|\n");
    for r in &rows {
        table += &format!(
            "| {} | {} | {} | {:.2} |\n",
            r.what,
            human(r.measured_kb as f64 * 1024.0),
            human(r.estimate_kb as f64 * 1024.0),
            r.estimate_kb as f64 / r.measured_kb as f64
        );
    }
    eprintln!("{table}");
    for r in &rows {
        assert!(
            r.estimate_kb >= r.measured_kb,
            "not an upper bound:\n{table}"
        );
        // The coordinator's peak is read before its centralised solve, which its
        // estimate includes: only the bound applies to it.
        if !r.what.contains("coordinator") {
            assert!(
                (r.estimate_kb as f64) <= FACTOR * r.measured_kb as f64,
                "{}: more than {FACTOR} times the measurement:\n{table}",
                r.what
            );
        }
    }
}
