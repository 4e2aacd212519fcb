//! The `multi_host` section of `launch bench`: two simulated hosts, a and b (network
//! namespaces with their own `/dev/shm`, joined by a veth pair: `scripts/hosts.sh`), a
//! `launch host b` agent, and `dual-arm` run alternately on one host and with `arm-2` on
//! host b (`--place arm-2=b --connect`), each also with nodes that answer at once (the
//! round trip alone). Needs root and the script; otherwise the section says why it was
//! skipped.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use serde_json::Value;

use super::number;

/// Alternating runs of each placement.
const RUNS: usize = 5;
/// How long one run may take before the bench gives up on it.
const RUN_TIMEOUT: Duration = Duration::from_secs(120);
/// The bench's hosts (`scripts/hosts.sh` prefix).
fn prefix() -> String {
    format!("bench{}", std::process::id())
}

/// The section's figures (seconds).
#[derive(Debug, Default, Serialize)]
pub struct MultiHost {
    /// Why the section was not measured (not root, no `scripts/hosts.sh`), if it was not.
    pub skipped: Option<String>,
    /// Median round trip of `dual-arm` with nodes that answer at once: all on host a,
    /// and with arm-2 on host b.
    pub same_host_round_median: f64,
    pub across_round_median: f64,
    /// `dual-arm`, default method, coordination to the full stopping test (NSSE and step
    /// at most 1e-12): medians of [`RUNS`] runs each, alternating.
    pub same_host_seconds: f64,
    pub across_seconds: f64,
    /// `across_seconds / same_host_seconds` (goal: at most 2).
    pub across_ratio: f64,
    /// The same runs to the first round with NSSE at most 1e-12 (the error test alone).
    pub same_host_to_error_seconds: f64,
    pub across_to_error_seconds: f64,
    /// Round trips of the default run, and the largest J difference of the placed runs
    /// from the one-host runs.
    pub rounds: u64,
    pub max_cost_difference: f64,
}

/// The hosts, taken down when dropped.
struct Hosts {
    script: PathBuf,
    prefix: String,
}

impl Hosts {
    fn exec(&self, host: &str) -> Command {
        let mut c = Command::new("bash");
        c.arg(&self.script).args(["exec", &self.prefix, host, "--"]);
        c
    }

    fn addr(&self, host: &str) -> Result<String> {
        let out = Command::new("bash")
            .arg(&self.script)
            .args(["addr", &self.prefix, host])
            .output()
            .context("scripts/hosts.sh addr")?;
        Ok(String::from_utf8_lossy(&out.stdout).trim().to_owned())
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        let _ = Command::new("bash")
            .arg(&self.script)
            .args(["down", &self.prefix])
            .status();
    }
}

fn script() -> Option<PathBuf> {
    [
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/hosts.sh"),
        PathBuf::from("scripts/hosts.sh"),
    ]
    .into_iter()
    .find(|p| p.is_file())
}

/// Measures the section, or says why not.
pub fn run(out: &Path, say: &dyn Fn(&str)) -> Result<MultiHost> {
    let Some(script) = script() else {
        return Ok(skipped(
            "scripts/hosts.sh not found (run launch bench from the repository)",
        ));
    };
    if !rustix::process::geteuid().is_root() {
        return Ok(skipped(
            "simulated hosts need root (network and mount namespaces)",
        ));
    }
    say("multi_host: hosts a and b, a launch host agent on b");
    let hosts = Hosts {
        script,
        prefix: prefix(),
    };
    let up = Command::new("bash")
        .arg(&hosts.script)
        .args(["up", &hosts.prefix, "a", "b"])
        .output()
        .context("scripts/hosts.sh up")?;
    if !up.status.success() {
        bail!(
            "scripts/hosts.sh up failed: {}",
            String::from_utf8_lossy(&up.stderr)
        );
    }
    let endpoint = format!("tcp/{}:7447", hosts.addr("b")?);
    let mut agent = start_agent(&hosts, &endpoint)?;
    let measured = measure(&hosts, &endpoint, out, say);
    let _ = rustix::process::kill_process(
        rustix::process::Pid::from_child(&agent),
        rustix::process::Signal::TERM,
    );
    let _ = agent.wait();
    measured
}

fn skipped(why: &str) -> MultiHost {
    MultiHost {
        skipped: Some(why.to_owned()),
        same_host_round_median: f64::NAN,
        across_round_median: f64::NAN,
        same_host_seconds: f64::NAN,
        across_seconds: f64::NAN,
        across_ratio: f64::NAN,
        same_host_to_error_seconds: f64::NAN,
        across_to_error_seconds: f64::NAN,
        ..MultiHost::default()
    }
}

fn start_agent(hosts: &Hosts, endpoint: &str) -> Result<Child> {
    let exe = std::env::current_exe().context("finding the launch executable")?;
    let mut child = hosts
        .exec("b")
        .arg(exe)
        .args(["host", "b", "--listen", endpoint])
        .env("RUST_LOG", "warn,launch=info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("starting launch host b")?;
    let (tx, rx) = mpsc::channel();
    let stderr = child.stderr.take().expect("piped");
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(|l| l.ok()) {
            if line.contains("host agent up") {
                let _ = tx.send(());
            }
        }
    });
    if rx.recv_timeout(Duration::from_secs(20)).is_err() {
        let _ = child.kill();
        bail!("launch host b did not come up within 20 s");
    }
    Ok(child)
}

fn measure(hosts: &Hosts, endpoint: &str, out: &Path, say: &dyn Fn(&str)) -> Result<MultiHost> {
    let place = [
        "--place",
        "arm-2=b",
        "--host-name",
        "a",
        "--connect",
        endpoint,
    ];
    let floor = ["--trivial-nodes", "--method", "anderson"];
    let (mut same, mut across, mut same_round, mut across_round) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut same_error, mut across_error) = (Vec::new(), Vec::new());
    let (mut rounds, mut max_cost_difference) = (0, 0.0f64);
    for k in 0..RUNS {
        say(&format!(
            "multi_host: run {} of {RUNS}, one host and across",
            k + 1
        ));
        let one = run_in(hosts, out, &format!("multi_host/same-{k}"), &[])?;
        let two = run_in(hosts, out, &format!("multi_host/across-{k}"), &place)?;
        same.push(number(&one["coordination_seconds"]));
        across.push(number(&two["coordination_seconds"]));
        same_error.push(number(&one["error_met_seconds"]));
        across_error.push(number(&two["error_met_seconds"]));
        rounds = two["rounds"].as_u64().unwrap_or(0);
        max_cost_difference =
            max_cost_difference.max((number(&one["cost"]) - number(&two["cost"])).abs());
        let one = run_in(hosts, out, &format!("multi_host/same-floor-{k}"), &floor)?;
        let args: Vec<&str> = floor.iter().chain(&place).copied().collect();
        let two = run_in(hosts, out, &format!("multi_host/across-floor-{k}"), &args)?;
        same_round.push(number(&one["round_times"]["all"]["median_seconds"]));
        across_round.push(number(&two["round_times"]["all"]["median_seconds"]));
    }
    let (s, a) = (super::quantile(same, 0.5), super::quantile(across, 0.5));
    Ok(MultiHost {
        skipped: None,
        same_host_round_median: super::quantile(same_round, 0.5),
        across_round_median: super::quantile(across_round, 0.5),
        same_host_seconds: s,
        across_seconds: a,
        across_ratio: a / s,
        same_host_to_error_seconds: super::quantile(same_error, 0.5),
        across_to_error_seconds: super::quantile(across_error, 0.5),
        rounds,
        max_cost_difference,
    })
}

/// `launch run dual-arm ARGS` inside host a; its `result.json`.
fn run_in(hosts: &Hosts, out: &Path, case: &str, args: &[&str]) -> Result<Value> {
    let exe = std::env::current_exe().context("finding the launch executable")?;
    let dir = std::path::absolute(out.join(case)).context("output folder")?;
    let mut child = hosts
        .exec("a")
        .arg(exe)
        .args(["run", "dual-arm", "--quiet", "--progress", "never", "--out"])
        .arg(&dir)
        .args(args)
        .spawn()
        .with_context(|| format!("running launch run {}", args.join(" ")))?;
    let deadline = std::time::Instant::now() + RUN_TIMEOUT;
    let status = loop {
        if let Some(status) = child.try_wait().context("waiting for launch run")? {
            break status;
        }
        if std::time::Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            bail!(
                "launch run dual-arm {} did not end within {RUN_TIMEOUT:?}",
                args.join(" ")
            );
        }
        // A bounded poll of a child that takes a fraction of a second.
        std::thread::sleep(Duration::from_millis(20));
    };
    if !matches!(status.code(), Some(0) | Some(3)) {
        bail!(
            "launch run dual-arm {} failed on host a: {status}",
            args.join(" ")
        );
    }
    let path = dir.join("result.json");
    super::read_json(&path)
}

/// The section in `bench.md`.
pub fn markdown(m: &MultiHost) -> String {
    if let Some(why) = &m.skipped {
        return format!("Across hosts: skipped ({why}).\n");
    }
    let ms = |s: f64| format!("{:.3} ms", s * 1e3);
    format!(
        "Across hosts (dual-arm, arm-2 on host b over zenoh, median of {RUNS} alternating runs): \
         round trip {} on one host, {} across; to NSSE <= 1e-12 {} on one host, {} across; \
         to the full stopping test {} on one host, {} across ({:.2}x; goal at most 2x), {} \
         round trips; J of the placed runs within {:.1e} of the one-host runs.\n",
        ms(m.same_host_round_median),
        ms(m.across_round_median),
        ms(m.same_host_to_error_seconds),
        ms(m.across_to_error_seconds),
        ms(m.same_host_seconds),
        ms(m.across_seconds),
        m.across_ratio,
        m.rounds,
        m.max_cost_difference,
    )
}
