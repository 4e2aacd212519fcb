//! Helpers for tests that spawn armada's real binaries (in the manner of ripgrep's
//! `tests/util.rs`).
//!
//! Cargo sets `CARGO_BIN_EXE_<name>` only for a package's own binaries, so this package
//! builds the workspace binaries once per test process (`cargo build --workspace --bins`
//! with the profile whose folder holds this test executable: `--profile test` for
//! `target/debug`, whose opt-level 2 keeps the numerics fast, `--release` for
//! `target/release`; cargo does nothing when they are up to date) and finds them beside
//! the test executable, in `target/<profile>/`.
//!
//! Every wait has a deadline. A [`Fixture`] owns the children of a test: it kills the ones
//! still running when it drops, prints every child's output if the test failed, and
//! removes the shared memory of the runs it was told about.

#![allow(dead_code)]

pub mod mpc;
pub mod runs;

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::sync::{Arc, Mutex, Once};
use std::time::{Duration, Instant};

use protocol::RunId;

/// `target/<profile>/`: the folder of the test executable's `deps/` folder.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let deps = exe.parent().expect("deps folder");
    let dir = if deps.ends_with("deps") {
        deps.parent().expect("profile folder")
    } else {
        deps
    };
    dir.to_path_buf()
}

/// Builds the workspace binaries once (see the module docs) and returns the path of `name`.
pub fn bin(name: &str) -> PathBuf {
    static BUILD: Once = Once::new();
    let dir = bin_dir();
    BUILD.call_once(|| {
        let target = dir.parent().expect("target folder");
        let profile = match dir.file_name().and_then(|n| n.to_str()) {
            Some("release") => "release",
            _ => "test",
        };
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.toml");
        let output = Command::new(&cargo)
            .args([
                "build",
                "--workspace",
                "--bins",
                "--profile",
                profile,
                "--manifest-path",
            ])
            .arg(&manifest)
            .arg("--target-dir")
            .arg(target)
            .output()
            .expect("run cargo build");
        assert!(
            output.status.success(),
            "cargo build --workspace --bins --profile {profile} failed:\n{}",
            String::from_utf8_lossy(&output.stderr)
        );
    });
    let path = dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(path.is_file(), "{} missing after the build", path.display());
    path
}

/// The variable that tells the test build of the node what goes wrong.
pub const FAULT: &str = "ARMADA_FAULT";
/// The test build of the node that reads [`FAULT`] (`armada_tests::fault`).
pub const FAULT_NODE: &str = "armada-fault-node";

/// Where `env` sets [`FAULT`], makes `launch` start [`FAULT_NODE`] for its nodes (the
/// product's own node has no fault injection).
pub fn with_fault_node(c: &mut Command, env: &[(&str, &str)]) {
    if env.iter().any(|(k, _)| *k == FAULT) {
        c.env("ARMADA_NODE_PROGRAM", bin(FAULT_NODE));
    }
}

/// A fresh, unique run id.
pub fn fresh_run() -> RunId {
    RunId::fresh()
}

/// A fresh temporary folder (removed when the fixture drops, unless the test failed).
pub fn temp_dir(tag: &str) -> PathBuf {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let dir = std::env::temp_dir().join(format!(
        "armada-test-{tag}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// A running child with its output captured line by line.
#[derive(Debug)]
pub struct Proc {
    /// Name for messages (`coordinator`, `arm-1`, `launch`, ...).
    pub name: String,
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    /// When each line arrived (same order as `lines`).
    times: Arc<Mutex<Vec<Instant>>>,
    events: Receiver<String>,
    status: Option<ExitStatus>,
}

fn reader(
    pipe: impl Read + Send + 'static,
    lines: Arc<Mutex<Vec<String>>>,
    times: Arc<Mutex<Vec<Instant>>>,
    tx: mpsc::Sender<String>,
) {
    std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines() {
            let Ok(line) = line else { break };
            let mut all = lines.lock().expect("lines");
            all.push(line.clone());
            times.lock().expect("times").push(Instant::now());
            drop(all);
            let _ = tx.send(line);
        }
    });
}

impl Proc {
    /// Spawns `command` with piped output.
    pub fn spawn(name: &str, mut command: Command) -> Proc {
        command
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = command
            .spawn()
            .unwrap_or_else(|e| panic!("cannot spawn {name}: {e}"));
        let lines = Arc::new(Mutex::new(Vec::new()));
        let times = Arc::new(Mutex::new(Vec::new()));
        let (tx, events) = mpsc::channel();
        reader(
            child.stdout.take().expect("stdout"),
            lines.clone(),
            times.clone(),
            tx.clone(),
        );
        reader(
            child.stderr.take().expect("stderr"),
            lines.clone(),
            times.clone(),
            tx,
        );
        Proc {
            name: name.to_owned(),
            child,
            lines,
            times,
            events,
            status: None,
        }
    }

    /// When the first line containing `needle` arrived (read from the pipe), if it did.
    pub fn line_time(&self, needle: &str) -> Option<Instant> {
        let lines = self.lines.lock().expect("lines");
        let times = self.times.lock().expect("times");
        lines
            .iter()
            .position(|l| l.contains(needle))
            .and_then(|i| times.get(i).copied())
    }

    /// The first line containing `needle`.
    pub fn line(&self, needle: &str) -> Option<String> {
        self.lines
            .lock()
            .expect("lines")
            .iter()
            .find(|l| l.contains(needle))
            .cloned()
    }

    /// The OS process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Everything the child printed so far (stdout and stderr interleaved).
    pub fn output(&self) -> String {
        self.lines.lock().expect("lines").join("\n")
    }

    /// Waits until a line containing `needle` appears; `false` at the deadline.
    pub fn wait_for_line(&mut self, needle: &str, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        if self
            .lines
            .lock()
            .expect("lines")
            .iter()
            .any(|l| l.contains(needle))
        {
            return true;
        }
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.events.recv_timeout(left) {
                Ok(line) if line.contains(needle) => return true,
                Ok(_) => {}
                Err(_) => return false,
            }
        }
    }

    /// Waits for the exit, up to `timeout`; `None` if still running then.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.status {
                return Some(s);
            }
            if let Some(s) = self.child.try_wait().expect("try_wait") {
                self.status = Some(s);
                // Let the readers drain the last lines.
                std::thread::sleep(Duration::from_millis(20));
                return Some(s);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Whether the child is still running.
    pub fn running(&mut self) -> bool {
        self.status.is_none() && matches!(self.child.try_wait(), Ok(None))
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) {
        if self.status.is_none() {
            let _ = self.child.kill();
            self.status = self.child.wait().ok();
        }
    }
}

/// The children and runs of one test; cleans up when it drops.
#[derive(Debug, Default)]
pub struct Fixture {
    procs: Vec<Proc>,
    runs: Vec<RunId>,
    dirs: Vec<PathBuf>,
}

impl Fixture {
    /// An empty fixture.
    pub fn new() -> Self {
        Self::default()
    }

    /// Spawns a child; returns its index.
    pub fn spawn(&mut self, name: &str, command: Command) -> usize {
        self.procs.push(Proc::spawn(name, command));
        self.procs.len() - 1
    }

    /// Child `i`.
    pub fn proc(&mut self, i: usize) -> &mut Proc {
        &mut self.procs[i]
    }

    /// Removes `run`'s shared memory when the fixture drops.
    pub fn track_run(&mut self, run: &RunId) {
        self.runs.push(run.clone());
    }

    /// A temporary folder removed when the fixture drops (kept if the test failed).
    pub fn temp_dir(&mut self, tag: &str) -> PathBuf {
        let d = temp_dir(tag);
        self.dirs.push(d.clone());
        d
    }

    /// `subsystem-node` for `subsystem` of `run` (with RUST_LOG=info for the test's log).
    pub fn node(&mut self, run: &RunId, subsystem: &str) -> usize {
        let mut c = Command::new(bin("subsystem-node"));
        c.env("ARMADA_RUN", run.as_str())
            .env("ARMADA_SUBSYSTEM", subsystem)
            .env("RUST_LOG", "info");
        self.spawn(subsystem, c)
    }

    /// `subsystem-node` for `subsystem` of `run` with extra environment; with
    /// `ARMADA_FAULT` the test build of the node that reads it (`armada-fault-node`).
    pub fn node_with(&mut self, run: &RunId, subsystem: &str, env: &[(&str, &str)]) -> usize {
        let program = if env.iter().any(|(k, _)| *k == FAULT) {
            FAULT_NODE
        } else {
            "subsystem-node"
        };
        let mut c = Command::new(bin(program));
        c.env("ARMADA_RUN", run.as_str())
            .env("ARMADA_SUBSYSTEM", subsystem)
            .env("RUST_LOG", "info");
        for (k, v) in env {
            c.env(k, v);
        }
        self.spawn(subsystem, c)
    }

    /// `launch run <args> --out <out>` with extra environment; `RUST_LOG=info` (children
    /// inherit it) unless `env` says otherwise.
    pub fn launch_run(
        &mut self,
        name: &str,
        args: &[&str],
        out: &Path,
        env: &[(&str, &str)],
    ) -> usize {
        let mut c = Command::new(bin("launch"));
        c.arg("run")
            .args(args)
            .arg("--out")
            .arg(out)
            .env("RUST_LOG", "info");
        for (k, v) in env {
            c.env(k, v);
        }
        with_fault_node(&mut c, env);
        self.spawn(name, c)
    }

    /// `coordinator` of `run` with `args`.
    pub fn coordinator(&mut self, run: &RunId, args: &[&str], out: &Path) -> usize {
        let mut c = Command::new(bin("coordinator"));
        c.args(args)
            .arg("--out")
            .arg(out)
            .env("ARMADA_RUN", run.as_str())
            .env("RUST_LOG", "info");
        self.spawn("coordinator", c)
    }

    /// Prints every child's output (for a failing test).
    pub fn dump(&self) {
        for p in &self.procs {
            eprintln!("----- {} (pid {}) -----\n{}", p.name, p.pid(), p.output());
        }
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        let failed = std::thread::panicking();
        // SIGTERM first, so that a `launch` stops its own children (a SIGKILLed launch
        // would orphan them); SIGKILL whatever is left after a bounded wait.
        let mut running = false;
        for p in &mut self.procs {
            if p.running() {
                running = true;
                let _ = Command::new("kill")
                    .args(["-TERM", &p.pid().to_string()])
                    .stdout(Stdio::null())
                    .stderr(Stdio::null())
                    .status();
            }
        }
        if running {
            let deadline = Instant::now() + Duration::from_secs(6);
            for p in &mut self.procs {
                let _ = p.wait_timeout(deadline.saturating_duration_since(Instant::now()));
            }
        }
        for p in &mut self.procs {
            p.kill();
        }
        if failed {
            self.dump();
        }
        for run in &self.runs {
            if let Err(e) = protocol::ipc::remove_run_leftovers(run) {
                eprintln!("cleanup of run {run}: {e}");
            }
        }
        if !failed {
            for d in &self.dirs {
                let _ = std::fs::remove_dir_all(d);
            }
        }
    }
}

/// CPU seconds (user + system) a process has used, from `/proc/<pid>/stat`.
pub fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("read /proc/<pid>/stat");
    // Fields after the command name (which is in parentheses and may contain spaces).
    let rest = &stat[stat.rfind(')').expect("comm") + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the whole line: 12 and 13 after the comm.
    let ticks: u64 =
        fields[11].parse::<u64>().expect("utime") + fields[12].parse::<u64>().expect("stime");
    ticks as f64 / clock_ticks()
}

fn clock_ticks() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(100.0)
}

/// Whether a process with this pid exists (and is not a zombie).
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => {
            let state = stat[stat.rfind(')').map_or(0, |i| i + 2)..].chars().next();
            !matches!(state, Some('Z') | Some('X'))
        }
        Err(_) => false,
    }
}

/// Reads `dir/result.json`.
pub fn result(dir: &Path) -> serde_json::Value {
    let path = dir.join("result.json");
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    serde_json::from_str(&text).expect("parse result.json")
}

/// The run id `launch` logged (`run=<id>` in its "starting the processes" info line).
pub fn logged_run(output: &str) -> Option<RunId> {
    let line = output
        .lines()
        .find(|l| l.contains("starting the processes of the run"))?;
    let start = line.find("run=")? + 4;
    let id: String = line[start..]
        .chars()
        .take_while(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '_')
        .collect();
    RunId::new(&id).ok()
}

/// Every pid `launch` logged for its children (`spawned process="NAME" pid=N`, at
/// `RUST_LOG=launch=debug`).
pub fn spawned_pids(output: &str) -> Vec<u32> {
    output
        .lines()
        .filter(|l| l.contains("spawned process="))
        .filter_map(|l| {
            l.split("pid=")
                .nth(1)?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .collect()
}

/// The cross-check of the bad-input tables: for cases `(what, needle, output)`, one
/// failure for every needle that also occurs in the output of another case. A needle that
/// an unrelated error matches as well (a word of the temporary path every message
/// contains, the prefix of every file error) proves nothing about its own case.
pub fn needles_shared(cases: &[(String, String, String)]) -> Vec<String> {
    let mut failures = Vec::new();
    for (i, (what, needle, _)) in cases.iter().enumerate() {
        for (j, (other, _, output)) in cases.iter().enumerate() {
            if i != j && output.contains(needle.as_str()) {
                failures.push(format!(
                    "{what}: its needle `{needle}` also matches the output of {other}:\n{output}"
                ));
            }
        }
    }
    failures
}
