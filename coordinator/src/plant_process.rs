//! The plant process of a closed loop (`launch plant`; docs/processes.md "The plant"):
//! it stands in for the robot. It creates the plant's services, and per step `k` it
//! measures the coupled model's state `x(t_k)` (with the scenario's noise), publishes
//! to each node its part and reports the whole to the coordinator, then, at the
//! coordinator's `Advance`, applies the first interval of the plans the arm nodes handed
//! over and integrates one control interval (with the scenario's pushes and its own
//! object mass). It is the only process that knows the true state. At `Stop` (or when
//! the coordinator dies) it writes its record, `plant.json`, and exits.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use protocol::ipc::{ArmPlan, PlantEvent, PlantLink};
use protocol::plant::{FromPlant, ToPlant};
use protocol::{LinkError, ProtocolError, RunId, SubsystemId};
use subsystem_node::app::{load_scenario, seconds};
use subsystem_node::plant::Plant;
use subsystem_node::receding::{PlanArrival, SystemState};
use subsystem_node::scenario::Scenario;
use subsystem_node::solver::SolveStatus;
use tracing::{info, warn};

use crate::loop_record::{measurement_of, pack_state, PacedPlantRecord, PlantRecord};
use crate::paced::{PacedLink, PacedPlant, PlanRecord};

/// The log filter of a plant process when `RUST_LOG` is unset.
pub const DEFAULT_LOG: &str = "warn,coordinator=info,protocol=info";

/// The plant of a closed loop: integrates the coupled model with the scenario's pushes,
/// publishes what each subsystem measures and applies the plans the arms hand over.
#[derive(Debug, Clone, clap::Args)]
pub struct PlantArgs {
    /// Run id shared with the coordinator and the nodes.
    #[arg(long, env = "ARMADA_RUN")]
    pub run: RunId,
    /// A built-in scenario or a TOML file (the same as the coordinator's).
    #[arg(default_value = "dual-arm-push")]
    pub scenario: String,
    /// Steps of the loop.
    #[arg(long)]
    pub steps: usize,
    /// Where to write the plant's record (JSON).
    #[arg(long)]
    pub record: PathBuf,
    /// Pace the loop by the wall clock with this period (s; the control interval `T` for
    /// `launch mpc --realtime`): step `k` is measured at `k P` after the start, its plan
    /// is waited for until `P` later, and a late plan is not applied (docs/model.md
    /// "Receding horizon", real time). Without it the plant advances at the coordinator's
    /// word (lockstep).
    #[arg(long)]
    pub pace_period: Option<f64>,
    /// Seconds to wait for each word of the coordinator.
    #[arg(long, env = "ARMADA_WAIT_SECONDS", default_value_t = 60.0)]
    pub wait_seconds: f64,
}

/// The whole plant process after its arguments are parsed: logging, [`run`], the error
/// printed once, the exit code (0, or 1 on any error).
pub fn main(args: &PlantArgs) -> ExitCode {
    subsystem_node::app::init_tracing(DEFAULT_LOG);
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("plant: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

/// The subsystems of `scenario`: its arms, then the object.
fn subsystems(arms: usize) -> Result<Vec<SubsystemId>> {
    let mut ids = Vec::with_capacity(arms + 1);
    for a in 1..=arms {
        ids.push(SubsystemId::arm(u32::try_from(a)?)?);
    }
    ids.push(SubsystemId::Object);
    Ok(ids)
}

/// Runs the plant process of `args`.
pub fn run(args: &PlantArgs) -> Result<()> {
    let wait = seconds("wait-seconds", args.wait_seconds)?;
    let scenario = load_scenario(&args.scenario)?;
    let plant = Plant::new(&scenario).context("the plant's model")?;
    let arms = plant.problem().arm_count();
    let ids = subsystems(arms)?;
    let report_bytes = 64 * (4 * arms + 8) + 4096;
    let link = PlantLink::create(&args.run, &ids, report_bytes, Duration::from_millis(200))
        .with_context(|| format!("creating the plant's services of run {}", args.run))?;
    let mut driver = Driver {
        link,
        plant,
        ids,
        intervals: scenario.horizon.intervals,
        applied: Vec::new(),
        wait,
    };
    let pace = args
        .pace_period
        .map(|p| seconds("pace-period", p).map(|d| (p, d)))
        .transpose()?;
    let (outcome, paced) = match pace {
        None => (driver.serve(&scenario, args.steps), None),
        Some((period, pace)) => match driver.serve_paced(&scenario, args.steps, period, pace) {
            Ok(p) => (Ok(()), Some(p)),
            Err(e) => (Err(e), None),
        },
    };
    let error = outcome.as_ref().err().map(|e| format!("{e:#}"));
    let mut record = PlantRecord::of(&driver.plant, std::mem::take(&mut driver.applied), error);
    record.paced = paced;
    let json = serde_json::to_string(&record).context("encoding the plant's record")?;
    std::fs::write(&args.record, json)
        .with_context(|| format!("cannot write {}", args.record.display()))?;
    info!(steps = record.steps_applied, cost = record.closed_loop_cost, path = %args.record.display(), "wrote the plant's record");
    outcome
}

/// The plant and its services.
struct Driver {
    link: PlantLink,
    plant: Plant,
    ids: Vec<SubsystemId>,
    intervals: usize,
    applied: Vec<Vec<[f64; 2]>>,
    wait: Duration,
}

impl Driver {
    /// The next command; a signal or the coordinator's silence or death ends the plant.
    fn command(&mut self, what: &str) -> Result<ToPlant> {
        match self.link.wait_command(Instant::now() + self.wait, what) {
            Ok(PlantEvent::Command(c)) => Ok(c),
            Ok(PlantEvent::TerminationRequested) => bail!("stopped by a signal ({what})"),
            Err(ProtocolError::Link(LinkError::CoordinatorDied)) => {
                bail!("the coordinator died ({what})")
            }
            Err(e) => Err(e).with_context(|| format!("waiting for {what}")),
        }
    }

    /// The coordinator's `Start`: the nonce, or `None` for a `Stop` before it.
    fn start(&mut self) -> Result<Option<u64>> {
        match self.command("the coordinator's start")? {
            ToPlant::Start { nonce } => Ok(Some(nonce)),
            ToPlant::Stop { reason } => {
                info!(%reason, "stopped before the loop started");
                Ok(None)
            }
            other => bail!("expected Start, got {other:?}"),
        }
    }

    /// Paced by the wall clock (period `period`, `pace`): per step measure and publish at
    /// its time, take the plans the arms hand over until its deadline, apply as
    /// `select_plan` says; then wait for `Stop`.
    fn serve_paced(
        &mut self,
        scenario: &Scenario,
        steps: usize,
        period: f64,
        pace: Duration,
    ) -> Result<PacedPlantRecord> {
        let Some(nonce) = self.start()? else {
            return Ok(PacedPlantRecord {
                period,
                steps: Vec::new(),
                arrivals: Vec::new(),
            });
        };
        info!(scenario = %scenario.name, steps, period, "plant started, paced by the wall clock");
        let start = Instant::now();
        let paced = PacedPlant {
            scenario,
            period,
            pace,
            start,
        };
        let mut link = PacedProcess {
            link: &mut self.link,
            ids: &self.ids,
            nonce,
            len: 2 * self.intervals,
            start,
            partial: BTreeMap::new(),
            ready: VecDeque::new(),
            stopped: false,
        };
        let (paced_steps, plans) = paced.run(&mut self.plant, steps, &mut link)?;
        let stopped = link.stopped;
        self.applied = paced_steps
            .iter()
            .map(|s| s.applied_torques.clone())
            .collect();
        if !stopped {
            match self.command("the coordinator's stop")? {
                ToPlant::Stop { reason } => info!(%reason, "stopped after the last step"),
                other => bail!("after the last step: expected Stop, got {other:?}"),
            }
        }
        Ok(PacedPlantRecord {
            period,
            steps: paced_steps,
            arrivals: plans
                .iter()
                .map(|p| PlanArrival {
                    step: p.step,
                    arrival: p.arrival_seconds,
                })
                .collect(),
        })
    }

    /// Start, then per step: measure, publish, wait for `Advance`, apply; until `Stop`.
    fn serve(&mut self, scenario: &Scenario, steps: usize) -> Result<()> {
        let Some(nonce) = self.start()? else {
            return Ok(());
        };
        info!(scenario = %scenario.name, steps, "plant started");
        for k in 0..steps {
            let measured = self.measure(nonce, k)?;
            loop {
                match self.command(&format!("the plans of step {k}"))? {
                    ToPlant::Advance { step } if step == k as u64 => break,
                    ToPlant::Republish { subsystem } => {
                        self.republish(nonce, k, &measured, SubsystemId::from_code(subsystem))?
                    }
                    ToPlant::Stop { reason } => {
                        info!(%reason, step = k, "stopped");
                        return Ok(());
                    }
                    other => bail!("step {k}: expected Advance, got {other:?}"),
                }
            }
            if let Err(e) = self.advance(nonce, k) {
                let failed = FromPlant::Failed {
                    step: k as u64,
                    reason: format!("{e:#}"),
                };
                if let Err(send) = self.link.report(&failed) {
                    warn!(error = %send, "could not report the failure");
                }
                return Err(e);
            }
        }
        match self.command("the coordinator's stop")? {
            ToPlant::Stop { reason } => {
                info!(%reason, "stopped after the last step");
                Ok(())
            }
            other => bail!("after the last step: expected Stop, got {other:?}"),
        }
    }

    /// Publishes to `id` its part of `state`, the measurement of step `k`.
    fn publish(&self, nonce: u64, k: usize, state: &SystemState, id: SubsystemId) -> Result<()> {
        publish(&self.link, nonce, k, state, id)
    }

    /// Publishes step `k`'s measurement `state` to `id` again (a replacement node).
    fn republish(&self, nonce: u64, k: usize, state: &SystemState, id: SubsystemId) -> Result<()> {
        if !self.ids.contains(&id) {
            bail!("step {k}: a measurement asked for {id}, not a subsystem of this loop");
        }
        info!(subsystem = %id, step = k, "measurement published again");
        self.publish(nonce, k, state, id)
    }

    /// Measures `x(t_k)`, publishes each subsystem's part, then reports the whole.
    fn measure(&self, nonce: u64, k: usize) -> Result<SystemState> {
        let state = self.plant.measure();
        hand_out(&self.link, &self.ids, nonce, k, &state)?;
        Ok(state)
    }

    /// Applies the first interval of every arm's plan of step `k`.
    fn advance(&mut self, nonce: u64, k: usize) -> Result<()> {
        let mut applied = Vec::with_capacity(self.ids.len() - 1);
        for id in &self.ids[..self.ids.len() - 1] {
            let plan = self
                .link
                .take_plan(*id, nonce, k as u64, 2 * self.intervals)
                .with_context(|| format!("the plan of {id} for step {k}"))?;
            let Some(plan) = plan else {
                bail!("{id} handed over no plan for step {k}");
            };
            applied.push([plan[0], plan[1]]);
        }
        self.plant
            .advance(&applied)
            .with_context(|| format!("advancing step {k}"))?;
        self.applied.push(applied);
        Ok(())
    }
}

/// Publishes to `id` its part of `state`, the measurement of step `k`.
fn publish(
    link: &PlantLink,
    nonce: u64,
    k: usize,
    state: &SystemState,
    id: SubsystemId,
) -> Result<()> {
    let arm = match id {
        SubsystemId::Arm(i) => Some(i.get() as usize - 1),
        SubsystemId::Object => None,
    };
    link.publish_measurement(id, nonce, k as u64, &measurement_of(state, arm))
        .with_context(|| format!("publishing the measurement of step {k} to {id}"))
}

/// Publishes every subsystem its part of the measurement `state` of step `k`, then
/// reports the whole to the coordinator.
fn hand_out(
    link: &PlantLink,
    ids: &[SubsystemId],
    nonce: u64,
    k: usize,
    state: &SystemState,
) -> Result<()> {
    for id in ids {
        publish(link, nonce, k, state, *id)?;
    }
    link.report(&FromPlant::Measured {
        step: k as u64,
        state: pack_state(state),
    })
    .with_context(|| format!("reporting the measurement of step {k}"))
}

/// A paced plant's link to the loop over processes: measurements out to the nodes and
/// the coordinator, the arms' plans in (a plan of a step is whole once every arm's has
/// arrived; its arrival is the last one's).
struct PacedProcess<'a> {
    link: &'a mut PlantLink,
    ids: &'a [SubsystemId],
    nonce: u64,
    len: usize,
    start: Instant,
    /// Per step, the arms' plans so far.
    partial: BTreeMap<u64, Vec<Option<Vec<f64>>>>,
    /// Whole plans not yet handed out.
    ready: VecDeque<PlanRecord>,
    /// The coordinator said `Stop`: no plan comes any more.
    stopped: bool,
}

impl PacedProcess<'_> {
    /// Files an arm's plan; a step whose plans are all in becomes ready.
    fn file(&mut self, plan: ArmPlan) {
        let arms = self.ids.len() - 1;
        let Some(a) = self.ids.iter().position(|id| *id == plan.arm) else {
            return;
        };
        let slots = self
            .partial
            .entry(plan.step)
            .or_insert_with(|| vec![None; arms]);
        slots[a] = Some(plan.torques);
        if slots.iter().all(Option::is_some) {
            let slots = self.partial.remove(&plan.step).unwrap_or_default();
            let torques = slots.into_iter().flatten().flatten().collect();
            // The plant knows a plan's step, arrival and torques; its solve's figures are
            // the coordinator's (loop.json), joined by `LoopRecord::paced_with_plant`.
            self.ready.push_back(PlanRecord {
                step: plan.step as usize,
                arrival_seconds: self.start.elapsed().as_secs_f64(),
                solve_seconds: 0.0,
                iterations: 0,
                rounds: 0,
                status: SolveStatus::Converged,
                step_cost: 0.0,
                torques,
            });
        }
    }
}

impl PacedLink for PacedProcess<'_> {
    fn measured(&mut self, k: usize, state: &SystemState) -> crate::Result<()> {
        hand_out(self.link, self.ids, self.nonce, k, state).map_err(|e| crate::Error::Transport {
            party: crate::Party::Plant,
            reason: format!("{e:#}"),
        })
    }

    fn next_plan(&mut self, deadline: Instant) -> crate::Result<Option<PlanRecord>> {
        let link_error = |e: ProtocolError| crate::Error::Transport {
            party: crate::Party::Coordinator,
            reason: format!("waiting for the plans: {e}"),
        };
        loop {
            if let Some(p) = self.ready.pop_front() {
                return Ok(Some(p));
            }
            if self.stopped || Instant::now() >= deadline {
                return Ok(None);
            }
            let plans = self
                .link
                .wait_plans(self.nonce, self.len, deadline)
                .map_err(link_error)?;
            for plan in plans {
                self.file(plan);
            }
            while let Some(command) = self.link.take_command() {
                match command {
                    ToPlant::Stop { reason } => {
                        info!(%reason, "stopped while paced");
                        self.stopped = true;
                    }
                    other => warn!(command = ?other, "a paced plant ignores it"),
                }
            }
        }
    }
}
