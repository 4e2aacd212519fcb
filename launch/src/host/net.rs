//! The zenoh network between hosts: endpoints, TLS, the lease that bounds how late a lost
//! host is noticed, and the key expressions of armada on it.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use protocol::{RunId, SubsystemId};
use tracing::warn;
use zenoh::Wait;

/// How long a zenoh link may stay silent before the peer counts as gone. With a keep-alive
/// every quarter of it, a host that drops off is noticed within this time; the coordinator
/// then reports its subsystems at its next liveness scan (200 ms), inside 3 s in all.
pub const LEASE: Duration = Duration::from_millis(2000);

/// How long `launch run --connect` tries to reach its endpoints.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// The network options shared by `launch host` and `launch run --connect`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct NetArgs {
    /// A zenoh endpoint to connect to (repeatable): `tcp/ADDR:PORT` (unencrypted: for
    /// trusted networks) or `tls/ADDR:PORT` (needs --tls-cert, --tls-key and --tls-ca).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// This host's certificate (PEM), signed by the --tls-ca authority.
    #[arg(long, value_name = "FILE")]
    pub tls_cert: Option<PathBuf>,
    /// The private key (PEM) of --tls-cert.
    #[arg(long, value_name = "FILE")]
    pub tls_key: Option<PathBuf>,
    /// The certificate authority (PEM) that every host's certificate must be signed by.
    #[arg(long, value_name = "FILE")]
    pub tls_ca: Option<PathBuf>,
}

/// Whether a session listens for other hosts or only connects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A host agent: a zenoh router (it routes between the hosts that connect to it).
    Agent,
    /// `launch run --connect`: a zenoh peer of the agent it connects to.
    Run,
}

/// The checked endpoints and certificate files of one session.
#[derive(Debug)]
pub struct Network {
    listen: Vec<String>,
    connect: Vec<String>,
    tls: Option<[PathBuf; 3]>,
}

impl Network {
    /// Checks `listen` and `args` before anything starts: every endpoint is `tcp/` or
    /// `tls/`; a `tls/` endpoint needs the three certificate files, which must be readable.
    pub fn new(listen: &[String], args: &NetArgs) -> Result<Self> {
        let mut any_tls = false;
        for (option, e) in listen
            .iter()
            .map(|e| ("--listen", e))
            .chain(args.connect.iter().map(|e| ("--connect", e)))
        {
            let (proto, address) = e.split_once('/').unwrap_or(("", ""));
            match proto {
                "tcp" | "tls" if address.contains(':') => any_tls |= proto == "tls",
                _ => bail!(
                    "{option} {e}: not an endpoint armada uses; write tcp/ADDR:PORT or tls/ADDR:PORT"
                ),
            }
        }
        let files = [&args.tls_cert, &args.tls_key, &args.tls_ca];
        let tls = match (files, any_tls) {
            ([Some(cert), Some(key), Some(ca)], _) => {
                for (option, path) in [("--tls-cert", cert), ("--tls-key", key), ("--tls-ca", ca)] {
                    std::fs::File::open(path)
                        .with_context(|| format!("{option} {}: cannot read it", path.display()))?;
                }
                Some([cert.clone(), key.clone(), ca.clone()])
            }
            ([None, None, None], false) => None,
            (_, true) if files.iter().any(|f| f.is_none()) => {
                bail!("a tls/ endpoint needs all of --tls-cert, --tls-key and --tls-ca")
            }
            _ => bail!("--tls-cert, --tls-key and --tls-ca go together, with tls/ endpoints"),
        };
        if tls.is_some() && !any_tls {
            bail!(
                "--tls-cert, --tls-key and --tls-ca need a tls/ endpoint (--listen or --connect)"
            );
        }
        Ok(Self {
            listen: listen.to_vec(),
            connect: args.connect.clone(),
            tls,
        })
    }

    /// Whether this session has any endpoint at all.
    pub fn is_empty(&self) -> bool {
        self.listen.is_empty() && self.connect.is_empty()
    }

    /// Opens the zenoh session. Logs once that `tcp/` traffic is unencrypted.
    pub fn open(&self, role: Role) -> Result<zenoh::Session> {
        let plain: Vec<&String> = self
            .listen
            .iter()
            .chain(&self.connect)
            .filter(|e| e.starts_with("tcp/"))
            .collect();
        if !plain.is_empty() {
            warn!(endpoints = ?plain, "traffic over tcp/ endpoints is unencrypted; use tls/ endpoints outside a trusted network");
        }
        let config = self.config(role)?;
        zenoh::open(config).wait().map_err(|e| {
            anyhow::anyhow!(
                "cannot join the zenoh network (listen {:?}, connect {:?}): {e}",
                self.listen,
                self.connect
            )
        })
    }

    fn config(&self, role: Role) -> Result<zenoh::Config> {
        let mut config = zenoh::Config::default();
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| anyhow::anyhow!("zenoh setting {key} = {value}: {e}"))
        };
        let mode = match role {
            Role::Agent => "router",
            // A peer, not a client: a client cut off from its router is not told that the
            // hosts behind it are gone (their liveliness tokens stay), a peer is.
            Role::Run => "peer",
        };
        set("mode", json(mode))?;
        if role == Role::Run {
            // `launch run --connect` fails at once, naming the endpoint, when nobody
            // answers there; an agent keeps retrying until its peers come up.
            set(
                "connect/timeout_ms",
                CONNECT_TIMEOUT.as_millis().to_string(),
            )?;
            set("connect/exit_on_failure", "true".into())?;
        }
        set("listen/endpoints", json(&self.listen))?;
        set("connect/endpoints", json(&self.connect))?;
        // Only the endpoints given: no discovery traffic to anywhere else.
        set("scouting/multicast/enabled", "false".into())?;
        // Gossip tells the peers of one another over the links there are; routers route.
        set("scouting/gossip/enabled", (role == Role::Run).to_string())?;
        set("transport/link/tx/lease", LEASE.as_millis().to_string())?;
        set("transport/link/tx/keep_alive", "4".into())?;
        // zenoh's shared-memory transport between processes of one host is off: iceoryx2
        // carries everything within a host.
        if let Some([cert, key, ca]) = &self.tls {
            let path = |p: &PathBuf| json(&p.display().to_string());
            set("transport/link/tls/root_ca_certificate", path(ca))?;
            set("transport/link/tls/listen_certificate", path(cert))?;
            set("transport/link/tls/listen_private_key", path(key))?;
            set("transport/link/tls/connect_certificate", path(cert))?;
            set("transport/link/tls/connect_private_key", path(key))?;
            // Both ends show a certificate of the run's authority.
            set("transport/link/tls/enable_mtls", "true".into())?;
            // Hosts are named by armada, not by DNS: the authority is what is checked.
            set("transport/link/tls/verify_name_on_connect", "false".into())?;
        }
        Ok(config)
    }
}

/// The JSON text of a setting's value.
fn json<T: serde::Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

/// Checks a host name: what `--place SUBSYSTEM=HOST` and `launch host NAME` accept.
pub fn check_host_name(name: &str) -> Result<()> {
    if name.is_empty()
        || name.len() > 32
        || !name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
    {
        bail!("host name {name:?}: 1 to 32 ASCII letters, digits, '-' or '_'");
    }
    Ok(())
}

/// The liveliness token of host agent `host`.
pub fn host_token(host: &str) -> String {
    format!("armada/hosts/{host}")
}

/// The queryable through which host agent `host` takes runs.
pub fn host_runs(host: &str) -> String {
    format!("armada/hosts/{host}/runs")
}

/// The liveliness token of the coordinator's side of `run`.
pub fn coordinator_token(run: &RunId) -> String {
    format!("armada/runs/{run}/coordinator")
}

/// Which way a frame goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Coordinator's host to a node's host.
    ToNode,
    /// A node's host to the coordinator's host.
    ToCoordinator,
}

/// The key expression of `subsystem`'s frames of `run` going `direction`: one key per
/// direction, so zenoh keeps their order (a `Setup` before the requests that follow it).
pub fn frames_key(run: &RunId, direction: Direction, subsystem: SubsystemId) -> String {
    let way = match direction {
        Direction::ToNode => "to_node",
        Direction::ToCoordinator => "to_coordinator",
    };
    format!("armada/runs/{run}/{way}/{subsystem}")
}
