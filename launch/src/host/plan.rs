//! A run offered to a host agent: what the agent needs to relay its subsystems and start
//! their nodes (the scenario and settings reach the nodes in `Setup`, as on one host).
//! Sent as a zenoh query to the agent's `armada/hosts/<host>/runs`; the agent answers
//! `accepted` or why not.

use std::time::Duration;

use anyhow::{anyhow, bail, Result};
use protocol::ipc::Relayed;
use protocol::PROTOCOL_VERSION;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use super::net;

/// How long the coordinator's side waits for an agent's answer.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(10);

/// A run offered to one host.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunPlan {
    /// The protocol version of the coordinator's side (the agent must have the same).
    pub protocol_version: u32,
    /// The run id.
    pub run: String,
    /// The host of the coordinator.
    pub coordinator_host: String,
    /// The subsystems placed on the addressed host.
    pub subsystems: Vec<Relayed>,
    /// Those of them whose node the user starts by hand there (the agent only relays).
    pub by_hand: Vec<protocol::SubsystemId>,
    /// The log filter of the nodes.
    pub rust_log: String,
}

/// The agent's answer.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum Answer {
    /// The agent relays the run and started its nodes.
    Accepted,
    /// Why not.
    Refused(String),
}

/// Offers `plan` to the agent of `host` and waits for its answer.
pub fn offer(session: &zenoh::Session, host: &str, plan: &RunPlan) -> Result<()> {
    let body = serde_json::to_vec(plan)?;
    let replies = session
        .get(net::host_runs(host))
        .payload(body)
        .timeout(ANSWER_TIMEOUT)
        .wait()
        .map_err(|e| anyhow!("cannot ask host {host}: {e}"))?;
    let Ok(reply) = replies.recv() else {
        bail!(
            "host {host} did not answer within {} s: is `launch host {host}` running and connected to the network?",
            ANSWER_TIMEOUT.as_secs()
        );
    };
    let sample = reply
        .result()
        .map_err(|e| anyhow!("host {host} answered with an error: {e:?}"))?;
    match serde_json::from_slice::<Answer>(&sample.payload().to_bytes()) {
        Ok(Answer::Accepted) => Ok(()),
        Ok(Answer::Refused(why)) => bail!("host {host} refused the run: {why}"),
        Err(e) => bail!("host {host} answered something else than armada's answer: {e}"),
    }
}

impl RunPlan {
    /// Decodes an offer and checks what an agent can check before starting anything.
    pub fn decode(bytes: &[u8]) -> Result<Self> {
        let plan: RunPlan =
            serde_json::from_slice(bytes).map_err(|e| anyhow!("not an armada run plan: {e}"))?;
        if plan.protocol_version != PROTOCOL_VERSION {
            bail!(
                "protocol version {} of the coordinator's side; this host has {PROTOCOL_VERSION}",
                plan.protocol_version
            );
        }
        protocol::RunId::new(&plan.run)?;
        if plan.subsystems.is_empty() {
            bail!("the plan places no subsystem here");
        }
        Ok(plan)
    }
}
