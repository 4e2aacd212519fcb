//! `launch run` over iceoryx2: spawns the coordinator and one node per subsystem as
//! separate OS processes of one fresh run (this executable in its `coordinator` and `node`
//! roles; `ARMADA_NODE_PROGRAM` names another node executable, for example a node built
//! for a debugger or a test build, which gets the same environment), prefixes their output
//! with their names, supervises them, removes the run's shared memory and prints the
//! summary. A signal stops every process of the run, then `launch` exits with 128 + the
//! signal's number (130 for Ctrl-C).
//!
//! Supervision is event-driven: a reader thread per pipe reports end-of-file (a child
//! closes its pipes when it exits) and a signal thread reports SIGINT/SIGTERM, all on one
//! channel; the main thread waits on it with a deadline (a 1 s backstop re-checks every
//! child). When a child fails, or on a signal, every child gets SIGTERM and, after a grace
//! period, SIGKILL.
//!
//! With `--restart N` a node that dies while the coordinator is still up is respawned (up
//! to `N` times per node, with `ARMADA_INCARNATION` = its restart count); the coordinator,
//! started with `--restarts N`, waits for it, re-sends `Setup` and the current predictions.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, ExitStatus, Stdio};
use std::sync::mpsc::{self, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use coordinator::report::RunResult;
use protocol::ipc::remove_run_leftovers;
use protocol::RunId;
use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;
use subsystem_node::model::Problem;
use tracing::{debug, info, warn};

use crate::cli::RunArgs;

/// The reliability options of `launch run` (flattened into its arguments).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ReliabilityArgs {
    /// Respawn a node whose process dies, up to this many times per node; the run goes on
    /// from the current round (0: a dead node ends the run).
    #[arg(long, default_value_t = 0)]
    pub restart: u32,
}
use crate::common::load_scenario;

/// Time the coordinator gets to notice a failed node and say so before everybody is
/// stopped.
const FAILURE_GRACE: Duration = Duration::from_secs(1);
/// Time the nodes get to exit after the coordinator finished (they exit on its Shutdown).
const NODES_AFTER_COORDINATOR: Duration = Duration::from_secs(5);
/// Time between SIGTERM and SIGKILL.
const TERM_GRACE: Duration = Duration::from_secs(3);
/// Backstop period of the supervision loop.
const BACKSTOP: Duration = Duration::from_secs(1);

#[derive(Debug)]
enum Event {
    /// A pipe of child `i` reached end-of-file.
    Closed(usize),
    /// SIGINT or SIGTERM reached `launch`.
    Signal(i32),
}

#[derive(Debug)]
struct Proc {
    name: String,
    child: Child,
    status: Option<ExitStatus>,
    readers: Vec<JoinHandle<()>>,
    termed: bool,
}

/// How to start a process of a run: a program and its first arguments.
#[derive(Debug, Clone)]
pub(crate) struct Program {
    path: PathBuf,
    args: Vec<&'static str>,
}

impl Program {
    /// This executable in `role`.
    pub(crate) fn role(role: &'static str) -> Result<Self> {
        let path = std::env::current_exe().context("cannot find the launch executable")?;
        Ok(Self {
            path,
            args: vec![role],
        })
    }

    /// The node program: `ARMADA_NODE_PROGRAM` if set (it must exist), else this
    /// executable as `launch node`.
    pub(crate) fn node() -> Result<Self> {
        match std::env::var_os(NODE_PROGRAM) {
            Some(path) => {
                let path = PathBuf::from(path);
                if !path.is_file() {
                    bail!("{NODE_PROGRAM}={} is not a file", path.display());
                }
                Ok(Self {
                    path,
                    args: Vec::new(),
                })
            }
            None => Self::role("node"),
        }
    }

    pub(crate) fn command(&self) -> Command {
        let mut c = Command::new(&self.path);
        c.args(&self.args);
        c
    }
}

/// The environment variable that names another node executable.
const NODE_PROGRAM: &str = "ARMADA_NODE_PROGRAM";

fn pipe_reader(
    name: String,
    index: usize,
    pipe: impl Read + Send + 'static,
    tx: Sender<Event>,
) -> JoinHandle<()> {
    std::thread::spawn(move || {
        let mut reader = BufReader::new(pipe);
        let mut line = Vec::new();
        loop {
            line.clear();
            match reader.read_until(b'\n', &mut line) {
                Ok(0) | Err(_) => break,
                Ok(_) => {
                    let text = String::from_utf8_lossy(&line);
                    if crate::progress::consumed(&name, &text) {
                        continue;
                    }
                    // Never panic on a closed stderr: keep draining so the child never
                    // blocks on a full pipe.
                    let _ = writeln!(
                        std::io::stderr().lock(),
                        "[{name}] {}",
                        text.trim_end_matches(['\n', '\r'])
                    );
                }
            }
        }
        let _ = tx.send(Event::Closed(index));
    })
}

fn spawn(name: &str, mut command: Command, index: usize, tx: &Sender<Event>) -> Result<Proc> {
    let mut child = command
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start {name}"))?;
    let mut readers = Vec::new();
    if let Some(out) = child.stdout.take() {
        readers.push(pipe_reader(name.to_owned(), index, out, tx.clone()));
    }
    if let Some(err) = child.stderr.take() {
        readers.push(pipe_reader(name.to_owned(), index, err, tx.clone()));
    }
    debug!(process = name, pid = child.id(), "spawned");
    Ok(Proc {
        name: name.to_owned(),
        child,
        status: None,
        readers,
        termed: false,
    })
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(s)) => format!("signal {s}"),
        _ => status.to_string(),
    }
}

fn signal(p: &Proc, sig: rustix::process::Signal) {
    let pid = rustix::process::Pid::from_child(&p.child);
    if let Err(e) = rustix::process::kill_process(pid, sig) {
        debug!(process = %p.name, error = %e, "could not signal");
    }
}

/// Runs `args` as separate processes.
pub fn run(args: RunArgs, quiet: bool) -> Result<ExitCode> {
    // Validate before spawning anything, and learn the subsystems.
    let scenario = load_scenario(&args.scenario)?;
    let problem = Problem::new(&scenario);
    let options = args.options();
    options.validate()?;
    let placement = args.placement.placement(&problem)?;
    if !placement.remote.is_empty() && args.reliability.restart > 0 {
        bail!("--restart respawns nodes of this host only: drop it, or --place");
    }
    let resources = coordinator::resources::Placement::Processes;
    coordinator::machine::guard(&scenario, &options, resources, args.guard.max_processes)?;
    crate::common::prepare_output_dir(&args.out)?;
    let coordinator_program = Program::role("coordinator")?;
    let node_program = Program::node()?;
    let run = RunId::fresh();
    let max_restarts = args.reliability.restart;
    let mut names: Vec<String> = (1..=problem.arm_count())
        .map(|i| format!("arm-{i}"))
        .collect();
    names.push("object".into());

    names.retain(|n| !placement.is_remote(n));

    let rust_log = child_log(quiet);
    let mut placed =
        crate::host::Placed::start(&args.placement, &placement, &run, &problem, &rust_log, None)?;
    let mut c = coordinator_program.command();
    // Every coordination setting in one JSON argument: no flag mapping to keep in step
    // with the methods.
    let json = serde_json::to_string(&options).context("encoding the coordination options")?;
    c.arg(&args.scenario)
        .arg("--options-json")
        .arg(json)
        .arg("--out")
        .arg(&args.out)
        .env("ARMADA_RUN", run.as_str())
        .env("ARMADA_RESTARTS", max_restarts.to_string())
        .env("RUST_LOG", crate::progress::coordinator_log(&rust_log));
    if args.trivial_nodes {
        c.arg("--trivial-nodes");
    }
    let ended = run_processes(
        &run,
        c,
        &names,
        &node_program,
        &rust_log,
        max_restarts,
        Vec::new(),
        &mut || placed.iter_mut().for_each(crate::host::Placed::stop),
    )?;
    let checked = ended
        .check()
        .map_err(|e| match placed.as_ref().map(|p| p.losses()) {
            Some(lost) if !lost.is_empty() => e.context(format!("lost: {}", lost.join("; "))),
            _ => e,
        });
    let code = match checked? {
        Ok(code) => code,
        Err(interrupted) => return Ok(interrupted),
    };
    let path = args.out.join("result.json");
    let result = read_result(&path)?;
    crate::outputs::finish(&result, &path, &problem, options.tolerance, quiet)?;
    if !quiet && !ended.restarted.is_empty() {
        println!("restarted       {}", ended.restarted.join("; "));
    }
    Ok(if code == Some(0) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(coordinator::report::EXIT_NOT_CONVERGED)
    })
}

fn read_result(path: &Path) -> Result<RunResult> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the coordinator's {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("cannot parse {}", path.display()))
}

/// The log filter of a run's children: launch's level unless `RUST_LOG` says otherwise.
pub(crate) fn child_log(quiet: bool) -> String {
    std::env::var("RUST_LOG").unwrap_or_else(|_| if quiet { "error" } else { "warn" }.into())
}

/// How the processes of a run ended.
#[derive(Debug)]
pub(crate) struct Ended {
    /// The run.
    pub run: RunId,
    /// The coordinator's exit status.
    pub coordinator: Option<ExitStatus>,
    /// The first other process that failed on its own (not stopped by `launch`).
    pub first_failure: Option<String>,
    /// The signal that stopped the run.
    pub interrupted: Option<i32>,
    /// What was restarted, for the summary.
    pub restarted: Vec<String>,
    /// Every process's name and pid (the last incarnation's).
    pub pids: Vec<(String, u32)>,
}

impl Ended {
    /// The pid of process `name`.
    pub(crate) fn pid_of(&self, name: &str) -> Option<u32> {
        self.pids.iter().find(|(n, _)| n == name).map(|(_, p)| *p)
    }

    /// The coordinator's exit code, 0 or 3 (converged, or ran and did not converge); an
    /// error naming the first process that failed otherwise; `Ok(Err(status))` when a
    /// signal stopped the run (launch exits with 128 + its number).
    pub(crate) fn check(&self) -> Result<std::result::Result<Option<i32>, ExitCode>> {
        let run = &self.run;
        if let Some(sig) = self.interrupted {
            eprintln!("launch: interrupted by signal {sig}; stopped every process of run {run}");
            return Ok(Err(ExitCode::from(128 + u8::try_from(sig).unwrap_or(0))));
        }
        let code = self.coordinator.and_then(|s| s.code());
        match code {
            Some(0) | Some(3) => {}
            _ => {
                let how = self
                    .coordinator
                    .map(describe)
                    .unwrap_or_else(|| "no status".into());
                match &self.first_failure {
                    Some(f) => bail!("run {run} failed: {f}; the coordinator ended with {how}"),
                    None => bail!("run {run} failed: the coordinator ended with {how}"),
                }
            }
        }
        if let Some(f) = &self.first_failure {
            warn!(run = %run, "{f}");
        }
        Ok(Ok(code))
    }
}

/// Spawns the coordinator (`coordinator`, its command ready), one node per name in
/// `names` and the `extra` processes (never respawned) of `run`, supervises them until
/// every one has exited, calls `before_cleanup` (a relay between hosts stops there), and
/// removes the run's shared memory.
pub(crate) fn run_processes(
    run: &RunId,
    coordinator: Command,
    names: &[String],
    node_program: &Program,
    rust_log: &str,
    max_restarts: u32,
    extra: Vec<(String, Command)>,
    before_cleanup: &mut dyn FnMut(),
) -> Result<Ended> {
    let run = run.clone();
    let rust_log = rust_log.to_owned();
    let (tx, rx) = mpsc::channel();
    let mut signals =
        Signals::new([SIGINT, SIGTERM]).context("cannot install the SIGINT/SIGTERM handler")?;
    let signal_handle = signals.handle();
    let signal_thread = {
        let tx = tx.clone();
        std::thread::spawn(move || {
            for s in signals.forever() {
                if tx.send(Event::Signal(s)).is_err() {
                    break;
                }
            }
        })
    };

    info!(run = %run, nodes = ?names, "starting the processes of the run");
    let mut procs: Vec<Proc> = Vec::new();
    let spawned = (|| -> Result<()> {
        procs.push(spawn("coordinator", coordinator, 0, &tx)?);
        for name in names {
            let c = node_command(node_program, &run, name, &rust_log, 0);
            let index = procs.len();
            procs.push(spawn(name, c, index, &tx)?);
        }
        for (name, c) in extra {
            let index = procs.len();
            procs.push(spawn(&name, c, index, &tx)?);
        }
        Ok(())
    })();

    let mut respawn = Respawn {
        node_program: node_program.clone(),
        run: run.clone(),
        rust_log: rust_log.clone(),
        max: max_restarts,
        nodes: names.len(),
        used: vec![0; procs.len()],
        done: Vec::new(),
        retired: Vec::new(),
        tx,
    };
    let supervised = supervise(&mut procs, &rx, spawned.is_err(), &mut respawn);
    drop(respawn.tx);
    for r in respawn.retired.drain(..) {
        let _ = r.join();
    }
    signal_handle.close();
    let _ = signal_thread.join();
    for p in &mut procs {
        for r in p.readers.drain(..) {
            let _ = r.join();
        }
    }
    before_cleanup();
    match remove_run_leftovers(&run) {
        Ok(removed) => debug!(run = %run, removed = removed.len(), "run leftovers removed"),
        Err(e) => warn!(run = %run, error = %e, "could not remove the run's shared memory"),
    }
    spawned?;
    let first_failure = procs
        .iter()
        .skip(1)
        .find(|p| p.status.is_some_and(|s| !s.success()) && !p.termed)
        .map(|p| {
            format!(
                "{} ended with {}",
                p.name,
                describe(p.status.expect("checked"))
            )
        });
    Ok(Ended {
        run,
        coordinator: procs[0].status,
        first_failure,
        interrupted: supervised,
        restarted: respawn.done,
        pids: procs
            .iter()
            .map(|p| (p.name.clone(), p.child.id()))
            .collect(),
    })
}

/// The command of node `name`; `incarnation` counts its restarts.
pub(crate) fn node_command(
    program: &Program,
    run: &RunId,
    name: &str,
    rust_log: &str,
    incarnation: u32,
) -> Command {
    let mut c = program.command();
    c.env("ARMADA_RUN", run.as_str())
        .env("ARMADA_SUBSYSTEM", name)
        .env("ARMADA_INCARNATION", incarnation.to_string())
        .env("RUST_LOG", rust_log);
    c
}

/// What the supervisor needs to respawn dead nodes.
#[derive(Debug)]
struct Respawn {
    node_program: Program,
    run: RunId,
    rust_log: String,
    /// Restarts allowed per node.
    max: u32,
    /// Nodes (processes 1 ..= nodes; the processes after them are never respawned).
    nodes: usize,
    /// Restarts used, per process index.
    used: Vec<u32>,
    /// What was restarted, for the summary.
    done: Vec<String>,
    /// Pipe readers of replaced processes.
    retired: Vec<JoinHandle<()>>,
    tx: Sender<Event>,
}

impl Respawn {
    /// Respawns node `i` if it may be; `true` if it did.
    fn try_respawn(&mut self, procs: &mut [Proc], i: usize) -> bool {
        if i == 0 || i > self.nodes || self.used[i] >= self.max || procs[0].status.is_some() {
            return false;
        }
        let how = procs[i].status.map(describe).unwrap_or_default();
        let name = procs[i].name.clone();
        let old_pid = procs[i].child.id();
        self.used[i] += 1;
        let c = node_command(
            &self.node_program,
            &self.run,
            &name,
            &self.rust_log,
            self.used[i],
        );
        match spawn(&name, c, i, &self.tx) {
            Ok(mut fresh) => {
                let new_pid = fresh.child.id();
                warn!(process = %name, %how, old_pid, new_pid, restart = self.used[i], "node died; respawned it");
                std::mem::swap(&mut procs[i], &mut fresh);
                self.retired.append(&mut fresh.readers);
                self.done.push(format!(
                    "{name} (ended with {how}; restart {} of {}, pid {old_pid} -> {new_pid})",
                    self.used[i], self.max
                ));
                true
            }
            Err(e) => {
                warn!(process = %name, error = %e, "could not respawn");
                false
            }
        }
    }
}

/// Waits until every child has exited; stops them all when one fails or on a signal
/// (a dead node is respawned instead while `respawn` allows). Returns the signal that
/// interrupted the run, if any.
fn supervise(
    procs: &mut [Proc],
    rx: &mpsc::Receiver<Event>,
    stop_now: bool,
    respawn: &mut Respawn,
) -> Option<i32> {
    let mut interrupted = None;
    let mut term_at: Option<Instant> = stop_now.then(Instant::now);
    let mut kill_at: Option<Instant> = None;
    loop {
        // Reap whoever exited.
        let now = Instant::now();
        for i in 0..procs.len() {
            let p = &mut procs[i];
            if p.status.is_some() {
                continue;
            }
            let Ok(Some(status)) = p.child.try_wait() else {
                continue;
            };
            p.status = Some(status);
            debug!(process = %p.name, status = %describe(status), "exited");
            let by = if i == 0 {
                // Coordinator done: nodes follow its Shutdown; if it failed, stop them soon.
                if matches!(status.code(), Some(0) | Some(3)) {
                    NODES_AFTER_COORDINATOR
                } else {
                    FAILURE_GRACE
                }
            } else if status.success() || (term_at.is_none() && respawn.try_respawn(procs, i)) {
                // A clean exit, or a dead node respawned.
                continue;
            } else {
                FAILURE_GRACE
            };
            term_at = Some(term_at.map_or(now + by, |t| t.min(now + by)));
        }
        if procs.iter().all(|p| p.status.is_some()) {
            return interrupted;
        }
        if term_at.is_some_and(|t| now >= t) && kill_at.is_none() {
            for p in procs.iter_mut().filter(|p| p.status.is_none()) {
                p.termed = true;
                signal(p, rustix::process::Signal::TERM);
            }
            kill_at = Some(now + TERM_GRACE);
        }
        if kill_at.is_some_and(|t| now >= t) {
            for p in procs.iter_mut().filter(|p| p.status.is_none()) {
                warn!(process = %p.name, "did not stop after SIGTERM; killing it");
                let _ = p.child.kill();
                let _ = p.child.wait().map(|s| p.status = Some(s));
            }
            continue;
        }
        let next = [
            term_at.filter(|_| kill_at.is_none()),
            kill_at,
            Some(now + BACKSTOP),
        ]
        .into_iter()
        .flatten()
        .min()
        .expect("the backstop is always there");
        match rx.recv_timeout(next.saturating_duration_since(now)) {
            Ok(Event::Signal(s)) => {
                interrupted.get_or_insert(s);
                term_at = Some(Instant::now());
            }
            Ok(Event::Closed(i)) => debug!(process = %procs[i].name, "pipe closed"),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => {
                // Every reader ended and the signal thread is gone: only the backstop is left.
                std::thread::sleep(BACKSTOP.min(next.saturating_duration_since(now)));
            }
        }
    }
}
