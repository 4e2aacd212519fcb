//! Runs across hosts (README "More than one machine"): the hosts are network namespaces
//! made by `scripts/hosts.sh` (`armada_tests::hosts`), each with its own `/dev/shm` and
//! iceoryx2 root, joined only by veth pairs; every process runs inside one. Each test
//! starts `launch host` agents, runs `launch run --place` on host a, and checks the run
//! against the same run on one host, or how a failure on another host is reported.
//!
//! Without root (or `ip`, `nsenter`, `unshare`) the tests print `SKIPPED` and pass,
//! unless `ARMADA_REQUIRE_ALL=1`.

mod util;

use std::path::Path;
use std::time::{Duration, Instant};

use armada_tests::hosts::{hosts_or_skip, Hosts};
use util::{bin, result, Fixture, FAULT, FAULT_NODE};

/// The zenoh port of every agent (each host has its own addresses).
const PORT: u16 = 7447;
/// How long an agent gets to come up, and a run to finish.
const UP: Duration = Duration::from_secs(20);
const RUN: Duration = Duration::from_secs(120);

/// `tcp/ADDR:PORT` of `addr`.
fn tcp(addr: std::net::Ipv4Addr) -> String {
    format!("tcp/{addr}:{PORT}")
}

/// Starts the agent of host `name` with `args` (endpoints); waits until it is up.
fn agent(f: &mut Fixture, hosts: &Hosts, name: &str, args: &[&str], env: &[(&str, &str)]) -> usize {
    agent_named(f, hosts, name, name, args, env)
}

/// Starts an agent that calls itself `agent_name` on host `host`.
fn agent_named(
    f: &mut Fixture,
    hosts: &Hosts,
    host: &str,
    agent_name: &str,
    args: &[&str],
    env: &[(&str, &str)],
) -> usize {
    let mut c = hosts.command(host, bin("launch"));
    c.arg("host").arg(agent_name).args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    let i = f.spawn(&format!("agent-{agent_name}"), c);
    let up = f.proc(i).wait_for_line("host agent up", UP);
    if !up {
        f.dump();
    }
    assert!(up, "the agent {agent_name} on host {host} did not come up");
    i
}

/// `launch run SCENARIO --out OUT ARGS...` on host `name`, to its end: (exit code, output).
fn run_on(
    f: &mut Fixture,
    hosts: &Hosts,
    name: &str,
    scenario: &str,
    out: &Path,
    args: &[&str],
    env: &[(&str, &str)],
) -> (Option<i32>, String) {
    let i = spawn_run(f, hosts, name, scenario, out, args, env);
    let status = f.proc(i).wait_timeout(RUN);
    let output = f.proc(i).output();
    assert!(status.is_some(), "launch run did not end:\n{output}");
    (status.and_then(|s| s.code()), output)
}

fn spawn_run(
    f: &mut Fixture,
    hosts: &Hosts,
    name: &str,
    scenario: &str,
    out: &Path,
    args: &[&str],
    env: &[(&str, &str)],
) -> usize {
    let mut c = hosts.command(name, bin("launch"));
    c.args(["run", scenario, "--quiet", "--out"])
        .arg(out)
        .args(args);
    c.env("RUST_LOG", "warn,launch=info");
    for (k, v) in env {
        c.env(k, v);
    }
    f.spawn(&format!("launch-{name}"), c)
}

/// The largest difference of the two runs' torques, and their costs.
fn compare(placed: &Path, local: &Path) -> (f64, f64, f64) {
    let (a, b) = (result(placed), result(local));
    let torques = |v: &serde_json::Value| -> Vec<f64> {
        let mut all = Vec::new();
        fn walk(v: &serde_json::Value, all: &mut Vec<f64>) {
            match v {
                serde_json::Value::Array(xs) => xs.iter().for_each(|x| walk(x, all)),
                serde_json::Value::Number(n) => all.push(n.as_f64().expect("number")),
                _ => {}
            }
        }
        walk(&v["torques"], &mut all);
        all
    };
    let (ta, tb) = (torques(&a), torques(&b));
    assert_eq!(ta.len(), tb.len(), "torque counts differ");
    assert!(!ta.is_empty(), "no torques in result.json");
    let diff = ta
        .iter()
        .zip(&tb)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    let cost = |v: &serde_json::Value| v["cost"].as_f64().expect("cost");
    (diff, cost(&a), cost(&b))
}

/// Files of armada in host `name`'s `/dev/shm` and iceoryx2 root.
fn armada_files(hosts: &Hosts, name: &str) -> String {
    let out = hosts
        .command(name, "sh")
        .args(["-c", "ls /dev/shm /tmp/iceoryx2/nodes /tmp/iceoryx2/services 2>/dev/null | grep armada || true"])
        .output()
        .expect("list files");
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

/// Waits until host `name` keeps no file of armada (the agent removes a run's files just
/// after its nodes exit).
fn assert_clean(hosts: &Hosts, name: &str) {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let left = armada_files(hosts, name);
        if left.is_empty() {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "host {name} kept files of armada:\n{left}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Hosts a and b with an agent on b listening for the others (`env` for the agent):
/// the hosts, the fixture, b's endpoint and the agent's index; `None` if skipped.
fn hosts_a_b(env: &[(&str, &str)]) -> Option<(Hosts, Fixture, String, usize)> {
    let hosts = hosts_or_skip(&["a", "b"])?;
    let mut f = Fixture::new();
    let b = tcp(hosts.addr("b"));
    let agent_b = agent(&mut f, &hosts, "b", &["--listen", &b], env);
    Some((hosts, f, b, agent_b))
}

/// Host b's agent (process `agent_b`) ended the run, and neither host keeps its files.
fn ended_everywhere(f: &mut Fixture, hosts: &Hosts, agent_b: usize) {
    let ended = f
        .proc(agent_b)
        .wait_for_line("run ended", Duration::from_secs(15));
    assert!(
        ended,
        "host b's agent did not end the run:\n{}",
        f.proc(agent_b).output()
    );
    assert_clean(hosts, "a");
    assert_clean(hosts, "b");
}

#[test]
fn dual_arm_with_arm_2_on_host_b_equals_one_host() {
    let Some((hosts, mut f, b, _)) = hosts_a_b(&[]) else {
        return;
    };
    let placed = f.temp_dir("placed");
    let (code, output) = run_on(
        &mut f,
        &hosts,
        "a",
        "dual-arm",
        &placed,
        &["--place", "arm-2=b", "--connect", &b, "--host-name", "a"],
        &[],
    );
    assert_eq!(code, Some(0), "placed run failed:\n{output}");
    assert!(output.contains("host took its subsystems"), "{output}");
    let local = f.temp_dir("local");
    let (code, output) = run_on(&mut f, &hosts, "a", "dual-arm", &local, &[], &[]);
    assert_eq!(code, Some(0), "one-host run failed:\n{output}");
    let (diff, placed_j, local_j) = compare(&placed, &local);
    assert!(diff <= 1e-12, "torques differ by {diff:e} N m");
    assert!(
        (placed_j - local_j).abs() <= 1e-12 * local_j.abs(),
        "J {placed_j} against {local_j}"
    );
    let agent_log = f.proc(0).output();
    assert!(
        agent_log.contains("host{name=b}"),
        "the agent names its host:\n{agent_log}"
    );
    assert!(
        agent_log.contains("node started") && agent_log.contains("subsystem=arm-2"),
        "{agent_log}"
    );
    assert_clean(&hosts, "a");
    assert_clean(&hosts, "b");
}

/// What `launch clean --dry-run` on host `name` says of the runs it sees.
fn runs_seen(hosts: &Hosts, name: &str) -> String {
    let listed = hosts
        .command(name, bin("launch"))
        .args(["clean", "--dry-run"])
        .output()
        .expect("launch clean");
    String::from_utf8_lossy(&listed.stdout).trim().to_owned()
}

#[test]
fn hosts_share_nothing_but_the_network() {
    let Some(hosts) = hosts_or_skip(&["a", "b"]) else {
        return;
    };
    let mut f = Fixture::new();
    // A run on host a whose object takes its time in Setup: its services exist meanwhile.
    let out = f.temp_dir("alone");
    let fault_node = bin(FAULT_NODE);
    let env = [
        (FAULT, "object=pause-in-setup:4000"),
        ("ARMADA_NODE_PROGRAM", fault_node.to_str().expect("path")),
    ];
    let i = spawn_run(&mut f, &hosts, "a", "dual-arm", &out, &[], &env);
    let deadline = Instant::now() + Duration::from_secs(20);
    while armada_files(&hosts, "a").is_empty() {
        assert!(
            Instant::now() < deadline,
            "host a never had the run's files:\n{}",
            f.proc(i).output()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let on_a = runs_seen(&hosts, "a");
    assert!(
        on_a.contains("; 1 live run(s)") || on_a.contains(" and 1 run(s) younger"),
        "host a does not see its run:\n{on_a}"
    );
    assert_eq!(
        armada_files(&hosts, "b"),
        "",
        "host b sees host a's iceoryx2 files"
    );
    let on_b = runs_seen(&hosts, "b");
    assert!(
        on_b.contains("; 0 live run(s) and 0 run(s) younger"),
        "host b sees host a's run:\n{on_b}"
    );
    let status = f.proc(i).wait_timeout(RUN);
    assert!(
        status.is_some_and(|s| s.success()),
        "{}",
        f.proc(i).output()
    );
}

#[test]
fn ring_8_over_three_hosts_equals_one_host() {
    let Some(hosts) = hosts_or_skip(&["a", "b", "c"]) else {
        return;
    };
    let mut f = Fixture::new();
    let (ab, ac) = (
        tcp(hosts.addr_toward("a", "b")),
        tcp(hosts.addr_toward("a", "c")),
    );
    agent(
        &mut f,
        &hosts,
        "a",
        &["--listen", &ab, "--listen", &ac],
        &[],
    );
    agent(&mut f, &hosts, "b", &["--connect", &ab], &[]);
    agent(&mut f, &hosts, "c", &["--connect", &ac], &[]);
    let placed = f.temp_dir("placed");
    let place = [
        "--place",
        "arm-3=b",
        "--place",
        "arm-4=b",
        "--place",
        "arm-7=c",
        "--place",
        "object=c",
        "--host-name",
        "a",
        "--connect",
        &ab,
    ];
    let (code, output) = run_on(&mut f, &hosts, "a", "ring-8", &placed, &place, &[]);
    assert_eq!(code, Some(0), "placed run failed:\n{output}");
    let local = f.temp_dir("local");
    let (code, output) = run_on(&mut f, &hosts, "a", "ring-8", &local, &[], &[]);
    assert_eq!(code, Some(0), "one-host run failed:\n{output}");
    let (diff, placed_j, local_j) = compare(&placed, &local);
    assert!(diff <= 1e-12, "torques differ by {diff:e} N m");
    assert!(
        (placed_j - local_j).abs() <= 1e-12 * local_j.abs(),
        "J {placed_j} against {local_j}"
    );
    for h in ["a", "b", "c"] {
        assert_clean(&hosts, h);
    }
}

#[test]
fn node_killed_on_host_b_is_reported_naming_subsystem_and_host() {
    let fault_node = bin(FAULT_NODE);
    let env = [
        ("ARMADA_NODE_PROGRAM", fault_node.to_str().expect("path")),
        (FAULT, "arm-2=crash-at-round:4"),
    ];
    let Some((hosts, mut f, b, agent_b)) = hosts_a_b(&env) else {
        return;
    };
    let out = f.temp_dir("killed");
    let started = Instant::now();
    let (code, output) = run_on(
        &mut f,
        &hosts,
        "a",
        "dual-arm",
        &out,
        &["--place", "arm-2=b", "--connect", &b, "--host-name", "a"],
        &[],
    );
    let took = started.elapsed();
    assert_ne!(code, Some(0), "the run went on without arm-2:\n{output}");
    assert!(
        output.contains("arm-2 on host b: its node process"),
        "the error names neither the subsystem nor its host:\n{output}"
    );
    assert!(
        took < Duration::from_secs(30),
        "the death took {took:?} to end the run"
    );
    ended_everywhere(&mut f, &hosts, agent_b);
}

#[test]
fn host_b_dropping_off_is_reported_within_seconds() {
    let Some((hosts, mut f, b, agent_b)) = hosts_a_b(&[]) else {
        return;
    };
    // The object, on host a, takes its time in Setup: the run waits while b's link goes.
    let out = f.temp_dir("dropped");
    let i = spawn_run(
        &mut f,
        &hosts,
        "a",
        "dual-arm",
        &out,
        &["--place", "arm-2=b", "--connect", &b, "--host-name", "a"],
        &[
            (FAULT, "object=pause-in-setup:20000"),
            (
                "ARMADA_NODE_PROGRAM",
                bin(FAULT_NODE).to_str().expect("path"),
            ),
        ],
    );
    assert!(
        f.proc(agent_b).wait_for_line("relaying", UP),
        "host b never relayed:\n{}",
        f.proc(i).output()
    );
    // Long enough for arm-2 to register through the relay.
    std::thread::sleep(Duration::from_millis(1500));
    hosts.link("b", false);
    let cut = Instant::now();
    let status = f.proc(i).wait_timeout(RUN);
    let output = f.proc(i).output();
    assert!(
        status.is_some_and(|s| !s.success()),
        "the run did not fail:\n{output}"
    );
    assert!(
        output.contains("arm-2 on host b: the host dropped off the network"),
        "the error names neither the subsystem nor its host:\n{output}"
    );
    let reported = f
        .proc(i)
        .line_time("node process of arm-2 died")
        .or_else(|| f.proc(i).line_time("arm-2 on host b"))
        .expect("a report");
    let after = reported.saturating_duration_since(cut);
    assert!(
        after < Duration::from_secs(6),
        "reported {after:?} after the link went down"
    );
    // Host b, cut off, stops its node and removes the run's files by itself.
    ended_everywhere(&mut f, &hosts, agent_b);
}

#[test]
fn two_runs_over_the_same_two_hosts_at_once() {
    let Some((hosts, mut f, b, _)) = hosts_a_b(&[]) else {
        return;
    };
    let place = ["--place", "arm-2=b", "--connect", &b, "--host-name", "a"];
    let (one, two) = (f.temp_dir("one"), f.temp_dir("two"));
    let i = spawn_run(&mut f, &hosts, "a", "dual-arm", &one, &place, &[]);
    let j = spawn_run(&mut f, &hosts, "a", "dual-arm", &two, &place, &[]);
    for k in [i, j] {
        let status = f.proc(k).wait_timeout(RUN);
        let output = f.proc(k).output();
        assert!(
            status.is_some_and(|s| s.success()),
            "a run failed:\n{output}"
        );
    }
    let (diff, j1, j2) = compare(&one, &two);
    assert!(
        diff <= 1e-12 && (j1 - j2).abs() <= 1e-12 * j1.abs(),
        "the runs differ: {diff:e}, J {j1} and {j2}"
    );
    assert_clean(&hosts, "a");
    assert_clean(&hosts, "b");
}

/// `scripts/certs.sh DIR HOSTS...`: an authority in `dir` and a certificate per host.
/// `None` (skipped loudly) without openssl.
fn certs(dir: &Path, hosts: &[&str]) -> Option<()> {
    let openssl = armada_tests::find_program(&["openssl"], &["/usr/bin/openssl"]);
    if !armada_tests::prerequisite("openssl", openssl.is_some(), "apt-get install openssl") {
        return None;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/certs.sh");
    let made = std::process::Command::new("bash")
        .arg(script)
        .arg(dir)
        .args(hosts)
        .output()
        .expect("scripts/certs.sh");
    assert!(
        made.status.success(),
        "certs.sh failed: {}",
        String::from_utf8_lossy(&made.stderr)
    );
    Some(())
}

/// The TLS options of host `name` with the certificates in `dir`.
fn tls_args(dir: &Path, name: &str) -> Vec<String> {
    let file = |f: String| dir.join(f).display().to_string();
    vec![
        "--tls-cert".into(),
        file(format!("{name}.pem")),
        "--tls-key".into(),
        file(format!("{name}.key")),
        "--tls-ca".into(),
        file("ca.pem".into()),
    ]
}

#[test]
fn tls_run_converges_and_hosts_without_the_authority_are_refused() {
    let Some(hosts) = hosts_or_skip(&["a", "b"]) else {
        return;
    };
    let mut f = Fixture::new();
    let (ours, theirs) = (f.temp_dir("certs"), f.temp_dir("foreign"));
    if certs(&ours, &["a", "b"])
        .and(certs(&theirs, &["x"]))
        .is_none()
    {
        return;
    }
    let b = format!("tls/{}:{PORT}", hosts.addr("b"));
    let mut args = vec!["--listen".to_string(), b.clone()];
    args.extend(tls_args(&ours, "b"));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let agent_b = agent(&mut f, &hosts, "b", &args, &[]);
    // A host with a certificate of another authority, and one without TLS at all, try to
    // join through b.
    let mut x = vec!["--connect".to_string(), b.clone()];
    x.extend(tls_args(&theirs, "x"));
    let x: Vec<&str> = x.iter().map(String::as_str).collect();
    agent_named(&mut f, &hosts, "a", "x", &x, &[]);
    let plain = format!("tcp/{}:{PORT}", hosts.addr("b"));
    agent_named(&mut f, &hosts, "a", "y", &["--connect", &plain], &[]);
    assert!(
        f.proc(agent_b).wait_for_line("DecryptError", UP)
            || f.proc(agent_b).wait_for_line("InvalidContentType", UP),
        "host b took no notice of the foreign host:\n{}",
        f.proc(agent_b).output()
    );
    let mut run = vec![
        "--connect".to_string(),
        b.clone(),
        "--host-name".into(),
        "a".into(),
    ];
    run.extend(tls_args(&ours, "a"));
    let place = |s: &str| -> Vec<String> {
        let mut v = vec!["--place".to_string(), s.to_string()];
        v.extend(run.iter().cloned());
        v
    };
    // The run, with the foreign hosts still knocking, converges as on one host.
    let placed = f.temp_dir("placed");
    let args = place("arm-2=b");
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, output) = run_on(&mut f, &hosts, "a", "dual-arm", &placed, &args, &[]);
    assert_eq!(code, Some(0), "the run over TLS failed:\n{output}");
    let local = f.temp_dir("local");
    let (code, output) = run_on(&mut f, &hosts, "a", "dual-arm", &local, &[], &[]);
    assert_eq!(code, Some(0), "one-host run failed:\n{output}");
    let (diff, placed_j, local_j) = compare(&placed, &local);
    assert!(diff <= 1e-12 && (placed_j - local_j).abs() <= 1e-12 * local_j.abs());
    // Neither joined: nothing answers for them.
    for host in ["x", "y"] {
        let out = f.temp_dir(host);
        let args = place(&format!("arm-2={host}"));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, output) = run_on(&mut f, &hosts, "a", "dual-arm", &out, &args, &[]);
        assert_ne!(code, Some(0), "a run reached host {host}:\n{output}");
        assert!(
            output.contains(&format!("host {host} did not answer")),
            "host {host} was not refused:\n{output}"
        );
    }
    // A launch without a certificate cannot join either.
    let out = f.temp_dir("plain");
    let (code, output) = run_on(
        &mut f,
        &hosts,
        "a",
        "dual-arm",
        &out,
        &[
            "--place",
            "arm-2=b",
            "--connect",
            &plain,
            "--host-name",
            "a",
        ],
        &[],
    );
    assert_ne!(code, Some(0), "a run without TLS reached host b:\n{output}");
    assert!(output.contains("cannot join the zenoh network"), "{output}");
    assert_clean(&hosts, "a");
    assert_clean(&hosts, "b");
}

#[test]
fn a_node_started_by_hand_on_host_b_joins_the_run() {
    let Some((hosts, mut f, b, agent_b)) = hosts_a_b(&[]) else {
        return;
    };
    let out = f.temp_dir("by-hand");
    let place = [
        "--place",
        "arm-2=b",
        "--by-hand",
        "arm-2",
        "--connect",
        &b,
        "--host-name",
        "a",
    ];
    let i = spawn_run(&mut f, &hosts, "a", "dual-arm", &out, &place, &[]);
    let needle = "by hand: launch node --run ";
    assert!(
        f.proc(i).wait_for_line(needle, UP),
        "no run id to join:\n{}",
        f.proc(i).output()
    );
    let line = f.proc(i).line(needle).expect("the line");
    let run = line
        .split(needle)
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .expect("run id");
    // The agent relays but starts nothing: the node is the user's.
    let mut c = hosts.command("b", bin("subsystem-node"));
    c.args(["--run", run, "--subsystem", "arm-2"])
        .env("RUST_LOG", "info");
    let node = f.spawn("arm-2-by-hand", c);
    let status = f.proc(i).wait_timeout(RUN);
    assert!(
        status.is_some_and(|s| s.success()),
        "the run failed:\n{}",
        f.proc(i).output()
    );
    assert!(
        f.proc(node).wait_timeout(UP).is_some_and(|s| s.success()),
        "{}",
        f.proc(node).output()
    );
    let agent_log = f.proc(agent_b).output();
    assert!(
        !agent_log.contains("agent: node started"),
        "the agent started a node:\n{agent_log}"
    );
    assert!(result(&out)["converged"].as_bool().unwrap_or(false));
    ended_everywhere(&mut f, &hosts, agent_b);
}

#[test]
fn closed_loop_with_arm_2_on_host_b_equals_the_centralised_loop() {
    let Some((hosts, mut f, b, agent_b)) = hosts_a_b(&[]) else {
        return;
    };
    let out = f.temp_dir("mpc");
    let mut c = hosts.command("a", bin("launch"));
    c.args(["mpc", "--steps", "4", "--quiet", "--out"])
        .arg(&out)
        .args(["--place", "arm-2=b", "--connect", &b, "--host-name", "a"]);
    let i = f.spawn("launch-mpc", c);
    let status = f.proc(i).wait_timeout(RUN);
    let output = f.proc(i).output();
    assert!(
        status.is_some_and(|s| s.success()),
        "the loop failed:\n{output}"
    );
    let r = util::mpc::report(&out);
    let steps = r["steps"].as_array().expect("steps");
    assert_eq!(steps.len(), 4);
    for (k, s) in steps.iter().enumerate() {
        assert_eq!(s["status"], "converged", "step {k}: {s}");
    }
    let hier = util::mpc::applied(&r["steps"]);
    let central = util::mpc::applied(&r["centralized_steps"]);
    let difference = util::mpc::largest_difference(&hier, &central);
    assert!(difference <= 1e-9, "applied torques differ by {difference}");
    let (j, jc) = (
        r["closed_loop_cost"].as_f64().expect("J_cl"),
        r["centralized_closed_loop_cost"].as_f64().expect("J_cl"),
    );
    assert!((j - jc).abs() <= 1e-9 * jc, "J_cl {j} against {jc}");
    let agent_log = f.proc(agent_b).output();
    assert!(agent_log.contains("subsystem=arm-2"), "{agent_log}");
    ended_everywhere(&mut f, &hosts, agent_b);
}
