//! Simulated machines for the multi-host tests: a [`Hosts`] is a set of hosts made by
//! `scripts/hosts.sh` (see its usage text), each a network namespace with a private mount
//! namespace (fresh tmpfs at `/dev/shm` and `/tmp/iceoryx2`), joined in a star by veth
//! pairs: the first host is the hub, with a pair to each other host. Nothing passes
//! between two hosts except over these pairs, and nothing of them is in the namespaces of
//! the test itself.
//!
//! Each [`Hosts::up`] picks its own prefix, `at<pid>-<n>` (the test process's pid and a
//! counter), so that the tests of one process, and tests of several processes at once,
//! never meet; the hosts of different prefixes share no link, so they all use the
//! script's default addresses. Dropping a [`Hosts`] takes its hosts down (also when the
//! test panics): every process in them is killed. A test process that died without
//! dropping its hosts leaves them behind; the next [`Hosts::up`] on the machine takes
//! down those whose pid is gone.
//!
//! Making hosts needs root (precisely: the capabilities `CAP_SYS_ADMIN` and
//! `CAP_NET_ADMIN`) and the programs `ip`, `nsenter`, `unshare` and `mount`;
//! [`hosts_or_skip`] skips a test loudly without them (or fails it under
//! `ARMADA_REQUIRE_ALL=1`, see [`crate::prerequisite`]).

use std::ffi::OsStr;
use std::fmt;
use std::net::Ipv4Addr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};

use crate::{find_program, prerequisite};

/// Where the script keeps the state of each prefix (the host names, the holders' pids).
pub const STATE_ROOT: &str = "/run/armada-hosts";

/// The programs the script needs, and the Debian package of each.
const PROGRAMS: [(&str, &str); 5] = [
    ("ip", "iproute2"),
    ("nsenter", "util-linux"),
    ("unshare", "util-linux"),
    ("mount", "mount"),
    ("bash", "bash"),
];

/// Why hosts cannot be made on this machine (not root, a program missing).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unavailable {
    /// What is missing and how to get it.
    pub reason: String,
}

impl fmt::Display for Unavailable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.reason)
    }
}

impl std::error::Error for Unavailable {}

/// `scripts/hosts.sh` of this checkout.
pub fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/hosts.sh")
}

/// The hosts `names` (the first is the hub), or `None` after a loud `SKIPPED` line when
/// this machine cannot make them; panics instead under `ARMADA_REQUIRE_ALL=1`.
pub fn hosts_or_skip(names: &[&str]) -> Option<Hosts> {
    match Hosts::up(names) {
        Ok(hosts) => Some(hosts),
        Err(unavailable) => {
            prerequisite(
                "the means to simulate hosts (root, network and mount namespaces)",
                false,
                &unavailable.reason,
            );
            None
        }
    }
}

/// Simulated hosts, taken down when dropped.
#[derive(Debug)]
pub struct Hosts {
    prefix: String,
    names: Vec<String>,
}

impl Hosts {
    /// Makes the hosts `names` (at least two, each 1-12 of `[a-z0-9-]`; the first is the
    /// hub) under a fresh prefix. `Err` when this machine cannot (checked before trying);
    /// panics with the script's message when the script fails all the same.
    pub fn up(names: &[&str]) -> Result<Hosts, Unavailable> {
        available()?;
        take_down_stale();
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let prefix = format!(
            "at{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        );
        let hosts = Hosts {
            prefix,
            names: names.iter().map(|n| n.to_string()).collect(),
        };
        let mut args = vec!["up", hosts.prefix.as_str()];
        args.extend(names);
        hosts.run(&args);
        Ok(hosts)
    }

    /// The prefix of these hosts: host `name` is the network namespace `<prefix>-<name>`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The host names, the hub first.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The network namespace of host `name` (as `ip netns list` shows it).
    pub fn namespace(&self, name: &str) -> String {
        self.check(name);
        format!("{}-{name}", self.prefix)
    }

    /// A command that runs `program` inside host `name` (through the script's `exec`,
    /// which becomes `program`: its pid, exit status and signals are `program`'s). Add
    /// arguments, environment and pipes, then spawn it.
    pub fn command(&self, name: &str, program: impl AsRef<OsStr>) -> Command {
        self.check(name);
        let mut c = Command::new("bash");
        c.arg(script())
            .args(["exec", &self.prefix, name, "--"])
            .arg(program);
        c
    }

    /// The address of host `name` on its pair with the hub (for the hub: on its pair
    /// with the second host).
    pub fn addr(&self, name: &str) -> Ipv4Addr {
        self.addr_query(&[name])
    }

    /// The address of host `name` on the pair that joins it to `peer` (one of the two is
    /// the hub); `addr_toward(hub, x)` is where `x` reaches the hub.
    pub fn addr_toward(&self, name: &str, peer: &str) -> Ipv4Addr {
        self.addr_query(&[name, peer])
    }

    /// Takes host `name`'s end of its pair down (`up == false`: the host drops off the
    /// network) or up again; for the hub, all of its ends.
    pub fn link(&self, name: &str, up: bool) {
        self.check(name);
        self.run(&["link", &self.prefix, name, if up { "up" } else { "down" }]);
    }

    /// The pid of the process that holds host `name`'s namespaces (`nsenter -t PID -m -n`
    /// enters the host).
    pub fn holder(&self, name: &str) -> u32 {
        self.check(name);
        let path = Path::new(STATE_ROOT)
            .join(&self.prefix)
            .join(format!("{name}.pid"));
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
        text.trim()
            .parse()
            .unwrap_or_else(|e| panic!("{}: `{}`: {e}", path.display(), text.trim()))
    }

    fn addr_query(&self, args: &[&str]) -> Ipv4Addr {
        for name in args {
            self.check(name);
        }
        let mut all = vec!["addr", self.prefix.as_str()];
        all.extend(args);
        let out = self.run(&all);
        let text = String::from_utf8_lossy(&out.stdout);
        text.trim()
            .parse()
            .unwrap_or_else(|e| panic!("hosts.sh addr {args:?} printed `{}`: {e}", text.trim()))
    }

    fn check(&self, name: &str) {
        assert!(
            self.names.iter().any(|n| n == name),
            "no host {name} among {:?}",
            self.names
        );
    }

    /// Runs the script with `args`; panics with its output if it fails.
    fn run(&self, args: &[&str]) -> Output {
        let out = script_output(args)
            .unwrap_or_else(|e| panic!("cannot run {}: {e}", script().display()));
        assert!(
            out.status.success(),
            "hosts.sh {}: {}\n{}{}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        out
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        match script_output(&["down", &self.prefix]) {
            Ok(out) if out.status.success() => {}
            Ok(out) => eprintln!(
                "hosts.sh down {}: {}: {}",
                self.prefix,
                out.status,
                String::from_utf8_lossy(&out.stderr)
            ),
            Err(e) => eprintln!("hosts.sh down {}: {e}", self.prefix),
        }
    }
}

fn script_output(args: &[&str]) -> std::io::Result<Output> {
    Command::new("bash")
        .arg(script())
        .args(args)
        .stdin(Stdio::null())
        .output()
}

/// `Ok` when this process can make hosts: effective uid 0 with `CAP_SYS_ADMIN` and
/// `CAP_NET_ADMIN`, and every program of [`PROGRAMS`] on `PATH`.
fn available() -> Result<(), Unavailable> {
    let status = std::fs::read_to_string("/proc/self/status").map_err(|e| Unavailable {
        reason: format!("cannot read /proc/self/status ({e}): not Linux?"),
    })?;
    let field = |key: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .map(str::trim)
            .unwrap_or("")
            .to_owned()
    };
    // "Uid:\treal\teffective\tsaved\tfs".
    let euid = field("Uid:")
        .split_whitespace()
        .nth(1)
        .unwrap_or("")
        .to_owned();
    if euid != "0" {
        return Err(Unavailable {
            reason: format!("not root (effective uid {euid}): run the test as root"),
        });
    }
    let caps = u64::from_str_radix(&field("CapEff:"), 16).unwrap_or(0);
    const CAP_NET_ADMIN: u32 = 12;
    const CAP_SYS_ADMIN: u32 = 21;
    if caps & (1 << CAP_NET_ADMIN) == 0 || caps & (1 << CAP_SYS_ADMIN) == 0 {
        return Err(Unavailable {
            reason: format!(
                "root without CAP_NET_ADMIN and CAP_SYS_ADMIN (CapEff {caps:x}; a container \
                 needs --privileged or these capabilities)"
            ),
        });
    }
    for (program, package) in PROGRAMS {
        if find_program(&[program], &[&format!("/usr/sbin/{program}")]).is_none() {
            return Err(Unavailable {
                reason: format!("{program} is missing: apt-get install {package}"),
            });
        }
    }
    Ok(())
}

/// Takes down the hosts of test processes that are gone (prefix `at<pid>-<n>` whose pid
/// no longer exists); a failure only leaves them for the next time.
fn take_down_stale() {
    let Ok(entries) = std::fs::read_dir(STATE_ROOT) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(prefix) = name.to_str() else {
            continue;
        };
        let Some(pid) = test_pid(prefix) else {
            continue;
        };
        if !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = script_output(&["down", prefix]);
        }
    }
}

/// The pid in a prefix `at<pid>-<n>` made by [`Hosts::up`].
fn test_pid(prefix: &str) -> Option<u32> {
    let (pid, n) = prefix.strip_prefix("at")?.split_once('-')?;
    n.parse::<u32>().ok()?;
    pid.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::test_pid;

    #[test]
    fn only_the_prefixes_of_tests_name_a_pid() {
        assert_eq!(test_pid("at1234-0"), Some(1234));
        assert_eq!(test_pid("at1234-17"), Some(1234));
        assert_eq!(test_pid("demo"), None);
        assert_eq!(test_pid("at-1"), None);
        assert_eq!(test_pid("at12-x"), None);
        assert_eq!(test_pid("atx-1"), None);
    }
}
