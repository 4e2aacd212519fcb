//! The loop's plant as a process, seen from the coordinator ([`PlantSide`] over the
//! plant's iceoryx2 services, docs/processes.md "The plant"): a measurement is the
//! plant's report of step `k` (published to the nodes before it reports it), applying is
//! the word `Advance` once the arm nodes handed over their plans.

use std::rc::Rc;
use std::time::{Duration, Instant};

use protocol::ipc::PlantClient;
use protocol::plant::{FromPlant, ToPlant};
use protocol::{ProtocolError, RunId, SubsystemId};
use subsystem_node::receding::SystemState;
use tracing::warn;

use crate::closed_loop::PlantSide;
use crate::ipc_transport::Republish;
use crate::loop_record::unpack_state;
use crate::paced::Measured;
use crate::{Error, Party, Result};

fn plant_error(what: &str) -> impl FnOnce(ProtocolError) -> Error + '_ {
    move |e| Error::Transport {
        party: Party::Plant,
        reason: format!("{what}: {e}"),
    }
}

/// The plant process of a run.
#[derive(Debug)]
pub struct PlantProcess {
    client: Rc<PlantClient>,
    arms: usize,
    timeout: Duration,
    stopped: bool,
}

impl PlantProcess {
    /// Opens the plant's services of `run` (waiting up to `open` for the plant); a report
    /// may take up to `timeout`.
    pub fn open(run: &RunId, arms: usize, open: Duration, timeout: Duration) -> Result<Self> {
        let client = PlantClient::open(run, open, Duration::from_millis(200))
            .map_err(plant_error("opening the plant's services"))?;
        Ok(Self {
            client: Rc::new(client),
            arms,
            timeout,
            stopped: false,
        })
    }

    /// Starts the loop: the plant measures `x(t_0)` and publishes it under `nonce`.
    pub fn start(&self, nonce: u64) -> Result<()> {
        self.client
            .send(&ToPlant::Start { nonce })
            .map_err(plant_error("starting the plant"))
    }

    /// How the transport has the plant publish a step's measurement again to the
    /// replacement of a dead node.
    pub fn republisher(&self) -> Republish {
        let client = Rc::clone(&self.client);
        Republish(Box::new(move |subsystem: SubsystemId, _step| {
            client
                .send(&ToPlant::Republish {
                    subsystem: subsystem.code(),
                })
                .map_err(|e| e.to_string())
        }))
    }

    /// Tells the plant that the loop ended (it writes its record and exits).
    pub fn stop(&mut self, reason: &str) {
        if self.stopped {
            return;
        }
        self.stopped = true;
        let stop = ToPlant::Stop {
            reason: reason.to_owned(),
        };
        if let Err(e) = self.client.send(&stop) {
            warn!(error = %e, "could not tell the plant to stop");
        }
    }
}

impl Drop for PlantProcess {
    fn drop(&mut self) {
        self.stop("the coordinator stopped");
    }
}

impl PlantProcess {
    /// A report's measurement: its step and state (a `Failed` report is the error).
    fn measurement(&self, report: FromPlant) -> Result<Measured> {
        let bad = |reason: String| Error::Transport {
            party: Party::Plant,
            reason,
        };
        match report {
            FromPlant::Measured { step, state } => {
                let state = unpack_state(&state, self.arms).ok_or_else(|| {
                    bad(format!(
                        "a measurement of {} numbers for {} arms",
                        state.len(),
                        self.arms
                    ))
                })?;
                Ok(Measured {
                    step: step as usize,
                    state,
                })
            }
            FromPlant::Failed { step, reason } => {
                Err(bad(format!("failed at step {step}: {reason}")))
            }
        }
    }

    /// Paced by the wall clock: the newest measurement the plant reported (waiting for
    /// one if none is queued; older ones are superseded, never planned).
    pub(crate) fn newest(&self) -> Result<Measured> {
        let what = "a measurement";
        let report = self
            .client
            .wait_report(Instant::now() + self.timeout, what)
            .map_err(plant_error(what))?;
        let mut newest = self.measurement(report)?;
        while let Some(report) = self.client.try_report().map_err(plant_error(what))? {
            newest = self.measurement(report)?;
        }
        Ok(newest)
    }
}

impl PlantSide for PlantProcess {
    fn measure(&mut self, step: usize) -> Result<SystemState> {
        let what = format!("the measurement of step {step}");
        let report = self
            .client
            .wait_report(Instant::now() + self.timeout, &what)
            .map_err(plant_error(&what))?;
        let m = self.measurement(report)?;
        if m.step != step {
            return Err(Error::Transport {
                party: Party::Plant,
                reason: format!(
                    "the measurement of step {} while waiting for step {step}",
                    m.step
                ),
            });
        }
        Ok(m.state)
    }

    fn apply(&mut self, step: usize, _applied: &[[f64; 2]]) -> Result<()> {
        // The plant applies the plans the arm nodes handed it (the committed plan).
        self.client
            .send(&ToPlant::Advance { step: step as u64 })
            .map_err(plant_error("telling the plant to advance"))
    }
}
