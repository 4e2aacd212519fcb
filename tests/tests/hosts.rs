//! The simulated hosts of the multi-host tests (`armada_tests::hosts`, made by
//! `scripts/hosts.sh`): three hosts a (the hub), b and c reach each other over their
//! pairs only, have a `/dev/shm` and a `/tmp/iceoryx2` each that no other host (nor this
//! test's own namespace) sees, drop off the network and come back with `link`, and leave
//! nothing behind once dropped: no namespace, no state, no process.
//!
//! Without root the test prints `SKIPPED` and passes, unless `ARMADA_REQUIRE_ALL=1`.

mod util;

use std::net::{Ipv4Addr, SocketAddrV4};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use armada_tests::hosts::{hosts_or_skip, Hosts, STATE_ROOT};
use util::{alive, Fixture, Proc};

const PROBE: &str = env!("CARGO_BIN_EXE_armada-net-probe");
const PORT: u16 = 4242;
/// The deadline of every wait of this test.
const WAIT: Duration = Duration::from_secs(5);

fn at(addr: Ipv4Addr) -> String {
    SocketAddrV4::new(addr, PORT).to_string()
}

/// `program args` inside host `name`, to its end (within [`WAIT`]): its exit code (`None`
/// if killed) and its output.
fn run_in(hosts: &Hosts, name: &str, program: &str, args: &[&str]) -> (Option<i32>, String) {
    let mut c = hosts.command(name, program);
    c.args(args);
    let mut p = Proc::spawn(&format!("{program} in {name}"), c);
    let Some(status) = p.wait_timeout(WAIT) else {
        p.kill();
        panic!(
            "{program} {args:?} in host {name} still runs after {WAIT:?}: {}",
            p.output()
        );
    };
    (status.code(), p.output())
}

/// Host `from` connects to `to` (port [`PORT`]); its exit code and output.
fn reach(hosts: &Hosts, from: &str, to: Ipv4Addr) -> (Option<i32>, String) {
    run_in(
        hosts,
        from,
        PROBE,
        &["connect", &at(to), "--timeout-ms", "1000"],
    )
}

fn assert_reaches(hosts: &Hosts, from: &str, to: Ipv4Addr) {
    let (code, output) = reach(hosts, from, to);
    assert_eq!(code, Some(0), "{from} -> {to}: {output}");
    assert!(
        output.contains(&format!("answer: hello from {}", at(to))),
        "{from} -> {to}: {output}"
    );
}

fn assert_unreachable(hosts: &Hosts, from: &str, to: Ipv4Addr) {
    let (code, output) = reach(hosts, from, to);
    assert_eq!(code, Some(1), "{from} -> {to} should fail: {output}");
    assert!(
        output.contains(&format!(
            "cannot connect to {}: Network is unreachable",
            at(to)
        )),
        "{from} -> {to}: {output}"
    );
}

/// Starts a listener inside host `name` on `addrs`; waits until it listens.
fn listener(fx: &mut Fixture, hosts: &Hosts, name: &str, addrs: &[Ipv4Addr]) -> usize {
    let mut c = hosts.command(name, PROBE);
    c.arg("listen").args(addrs.iter().map(|a| at(*a)));
    let i = fx.spawn(&format!("listener in {name}"), c);
    for a in addrs {
        let line = format!("listening on {}", at(*a));
        assert!(
            fx.proc(i).wait_for_line(&line, WAIT),
            "listener in {name}: no `{line}` within {WAIT:?}: {}",
            fx.proc(i).output()
        );
    }
    i
}

/// The interfaces and addresses of this test's own network namespace.
fn own_network() -> String {
    ["link", "addr"]
        .iter()
        .map(|what| {
            let out = Command::new("ip")
                .args(["-o", what, "show"])
                .output()
                .unwrap_or_else(|e| panic!("ip -o {what} show: {e}"));
            String::from_utf8_lossy(&out.stdout).into_owned()
        })
        .collect()
}

fn netns_list() -> String {
    let out = Command::new("ip")
        .args(["netns", "list"])
        .output()
        .expect("ip netns list");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn hosts_meet_over_their_pairs_only_and_leave_nothing_behind() {
    let Some(hosts) = hosts_or_skip(&["a", "b", "c"]) else {
        return;
    };
    let mut fx = Fixture::new();
    let prefix = hosts.prefix().to_owned();
    let a_to_b = hosts.addr_toward("a", "b");
    let a_to_c = hosts.addr_toward("a", "c");
    let (b, c) = (hosts.addr("b"), hosts.addr("c"));
    assert_eq!(
        hosts.addr("a"),
        a_to_b,
        "the hub's own address is the one toward b"
    );
    assert_eq!(hosts.addr_toward("b", "a"), b);
    assert_ne!(a_to_b, a_to_c, "each pair has its own subnet");

    // Nothing of the hosts is in this namespace.
    let own = own_network();
    for addr in [a_to_b, a_to_c, b, c] {
        assert!(
            !own.contains(&format!(" {addr}/")),
            "{addr} is in the test's own namespace: {own}"
        );
    }
    assert!(
        !own.contains(": to-"),
        "a pair's end in the test's own namespace: {own}"
    );

    // (a) The hosts meet over their pairs, and only there: b and c have no pair.
    let la = listener(&mut fx, &hosts, "a", &[a_to_b, a_to_c]);
    listener(&mut fx, &hosts, "c", &[c]);
    assert_reaches(&hosts, "b", a_to_b);
    assert_reaches(&hosts, "c", a_to_c);
    assert_reaches(&hosts, "a", c);
    assert_unreachable(&hosts, "b", c);

    // (b) /dev/shm and /tmp/iceoryx2 are the host's own, shared by its processes.
    let file = format!("armada-hosts-test-{prefix}");
    let paths = [format!("/dev/shm/{file}"), format!("/tmp/iceoryx2/{file}")];
    let write = format!("echo host-a > {} && echo host-a > {}", paths[0], paths[1]);
    let (code, output) = run_in(&hosts, "a", "sh", &["-c", &write]);
    assert_eq!(code, Some(0), "writing in host a: {output}");
    for path in &paths {
        let (code, output) = run_in(&hosts, "a", "cat", &[path]);
        assert_eq!(
            (code, output.trim()),
            (Some(0), "host-a"),
            "{path} from another process of host a"
        );
        let (code, output) = run_in(&hosts, "b", "cat", &[path]);
        assert_eq!(code, Some(1), "{path} from host b: {output}");
        assert!(
            output.contains("No such file or directory"),
            "{path} from host b: {output}"
        );
        assert!(
            !Path::new(path).exists(),
            "{path} of host a is in the test's own namespace"
        );
    }

    // Commands start in the caller's folder.
    let here = std::env::current_dir().expect("current folder");
    let (code, output) = run_in(&hosts, "b", "pwd", &[]);
    assert_eq!((code, Path::new(output.trim())), (Some(0), here.as_path()));

    // (c) b drops off the network and comes back; c stays on it meanwhile.
    hosts.link("b", false);
    assert_unreachable(&hosts, "b", a_to_b);
    assert_reaches(&hosts, "c", a_to_c);
    hosts.link("b", true);
    assert_reaches(&hosts, "b", a_to_b);

    // (d) Dropped, the hosts leave nothing behind, and every process in them is killed.
    let holders: Vec<u32> = ["a", "b", "c"].iter().map(|n| hosts.holder(n)).collect();
    let namespaces: Vec<String> = ["a", "b", "c"].iter().map(|n| hosts.namespace(n)).collect();
    let list = netns_list();
    for ns in &namespaces {
        assert!(
            list.lines()
                .any(|l| l.split_whitespace().next() == Some(ns)),
            "{ns}: {list}"
        );
    }
    assert!(holders.iter().all(|p| alive(*p)), "holders {holders:?}");
    drop(hosts);
    let list = netns_list();
    for ns in &namespaces {
        assert!(
            !list
                .lines()
                .any(|l| l.split_whitespace().next() == Some(ns)),
            "{ns} is left after the hosts dropped: {list}"
        );
    }
    let state = Path::new(STATE_ROOT).join(&prefix);
    assert!(!state.exists(), "{} is left", state.display());
    let deadline = Instant::now() + WAIT;
    while holders.iter().any(|p| alive(*p)) {
        assert!(
            Instant::now() < deadline,
            "holders left {WAIT:?} after the hosts dropped: {:?}",
            holders.iter().filter(|p| alive(**p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = fx.proc(la).wait_timeout(WAIT);
    assert!(
        status.is_some_and(|s| s.code().is_none()),
        "the listener in host a was not killed with its host: {status:?}"
    );
}
