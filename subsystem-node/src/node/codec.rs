//! The round codec: how a round's requests and answers of `crate::local` travel on the wire
//! of `protocol`, written once for both ends (the node's [`super::server`] and the
//! coordinator's iceoryx2 transport).
//!
//! Layout (see `docs/processes.md`): a request is two sequences of `samples` two-vectors
//! (the `first` and `second` inputs of [`LocalProblem`](crate::local::LocalProblem)); a
//! response is positions, prices and, for an arm, a third sequence whose first `2N`
//! numbers are its feed-forward torques (zero-padded).

use protocol::ipc::NodeSpec;
use protocol::{ResponseHeader, Shape, SolveStatus as WireStatus, SolveSummary, SubsystemId};

use crate::local::{Response, Subsystem};
use crate::model::Problem;
use crate::solver::{SolveReport, SolveStatus};

/// The wire id of a core subsystem (`Arm(0)` is `arm-1`).
pub fn wire_id(s: Subsystem) -> SubsystemId {
    match s {
        Subsystem::Arm(i) => {
            SubsystemId::arm(u32::try_from(i + 1).unwrap_or(u32::MAX)).expect("i + 1 >= 1")
        }
        Subsystem::Object => SubsystemId::Object,
    }
}

/// The core subsystem of a wire id in a problem with `arms` arms; `None` for an arm the
/// problem does not have.
pub fn core_id(id: SubsystemId, arms: usize) -> Option<Subsystem> {
    match id {
        SubsystemId::Object => Some(Subsystem::Object),
        SubsystemId::Arm(i) if (i.get() as usize) <= arms => {
            Some(Subsystem::Arm(i.get() as usize - 1))
        }
        SubsystemId::Arm(_) => None,
    }
}

/// Sequences in a response: an arm's positions, prices and torques; the object's positions
/// and prices.
pub fn response_sequences(id: SubsystemId) -> u32 {
    match id {
        SubsystemId::Arm(_) => 3,
        SubsystemId::Object => 2,
    }
}

/// Every request carries two sequences.
pub const REQUEST_SEQUENCES: u32 = 2;

/// The services every subsystem of `problem` needs: arms first, then the object.
pub fn node_specs(problem: &Problem) -> Vec<NodeSpec> {
    let samples = u32::try_from(problem.samples()).unwrap_or(u32::MAX);
    (0..problem.arm_count())
        .map(Subsystem::Arm)
        .chain([Subsystem::Object])
        .map(|s| {
            let subsystem = wire_id(s);
            NodeSpec {
                subsystem,
                prediction: Shape::new(REQUEST_SEQUENCES, samples),
                response: Shape::new(response_sequences(subsystem), samples),
            }
        })
        .collect()
}

/// A request's payload: `first` then `second`, into `out` (cleared first).
pub fn write_request(out: &mut Vec<f64>, first: &[f64], second: &[f64]) {
    out.clear();
    out.extend_from_slice(first);
    out.extend_from_slice(second);
}

/// The two sequences of a request's payload of `samples` two-vectors each.
pub fn split_request(data: &[f64], samples: usize) -> (&[f64], &[f64]) {
    data.split_at(2 * samples)
}

/// Writes an answer into a response payload of `samples` two-vectors per sequence:
/// positions, prices, then the torques (if any) zero-padded to a third sequence.
pub fn write_response(
    payload: &mut [f64],
    samples: usize,
    positions: &[f64],
    price: &[f64],
    torques: &[f64],
) {
    let seq = 2 * samples;
    payload.fill(0.0);
    payload[..seq].copy_from_slice(positions);
    payload[seq..2 * seq].copy_from_slice(price);
    payload[2 * seq..2 * seq + torques.len()].copy_from_slice(torques);
}

/// The wire status of a solver status.
pub fn wire_status(status: SolveStatus) -> WireStatus {
    match status {
        SolveStatus::Converged => WireStatus::Converged,
        SolveStatus::MaxIterations => WireStatus::MaxIterations,
        SolveStatus::MaxTime => WireStatus::MaxTime,
        SolveStatus::Stalled => WireStatus::Stalled,
        SolveStatus::Diverged => WireStatus::Failed,
    }
}

/// The solver status of a wire status (a failed solve reads as diverged: the
/// coordination loop reports it with the subsystem and the round).
pub fn core_status(status: WireStatus) -> SolveStatus {
    match status {
        WireStatus::Converged => SolveStatus::Converged,
        WireStatus::MaxIterations => SolveStatus::MaxIterations,
        WireStatus::MaxTime => SolveStatus::MaxTime,
        WireStatus::Stalled => SolveStatus::Stalled,
        WireStatus::Failed => SolveStatus::Diverged,
    }
}

/// The summary of a solve (or a start exchange).
pub fn solve_summary(r: &Response) -> SolveSummary {
    SolveSummary {
        local_cost: r.cost,
        iterations: u32::try_from(r.report.iterations).unwrap_or(u32::MAX),
        status: wire_status(r.report.status),
        gradient_norm: r.report.gradient_norm,
        solve_seconds: r.report.seconds,
        cpu_seconds: r.report.cpu_seconds,
        min_curvature: r.min_curvature,
    }
}

/// The summary of a round that computed without solving (a derivative round, or a
/// benchmarking node's instant answer): converged, zero cost, its two clocks.
pub fn computed_summary(solve_seconds: f64, cpu_seconds: f64) -> SolveSummary {
    SolveSummary {
        local_cost: 0.0,
        iterations: 0,
        status: WireStatus::Converged,
        gradient_norm: 0.0,
        solve_seconds,
        cpu_seconds,
        min_curvature: None,
    }
}

/// The summary of a round whose computation failed (sent so that the coordinator learns
/// it at once instead of at its round deadline).
pub fn failed_summary() -> SolveSummary {
    SolveSummary {
        local_cost: f64::NAN,
        gradient_norm: f64::NAN,
        status: WireStatus::Failed,
        ..computed_summary(0.0, 0.0)
    }
}

/// The core [`Response`] of a checked response (header and payload of `samples`
/// two-vectors per sequence; an arm's first `2 * intervals` numbers of its third sequence
/// are its torques). The header's status must be valid (the decoder checked it).
pub fn read_response(
    id: SubsystemId,
    header: &ResponseHeader,
    status: WireStatus,
    payload: &[f64],
    samples: usize,
    intervals: usize,
) -> Response {
    let seq = 2 * samples;
    let torques = match id {
        SubsystemId::Arm(_) => payload[2 * seq..2 * seq + 2 * intervals].to_vec(),
        SubsystemId::Object => Vec::new(),
    };
    Response {
        positions: payload[..seq].to_vec(),
        price: payload[seq..2 * seq].to_vec(),
        torques,
        min_curvature: (!header.min_curvature.is_nan()).then_some(header.min_curvature),
        cost: header.local_cost,
        // Not on the wire; the coordination loop does not use it.
        objective: header.local_cost,
        report: SolveReport {
            status: core_status(status),
            iterations: header.iterations as usize,
            cost: header.local_cost,
            gradient_norm: header.gradient_norm,
            last_step: f64::NAN,
            decrement: f64::NAN,
            evaluations: 0,
            seconds: header.solve_seconds,
            cpu_seconds: header.cpu_seconds,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_map_both_ways() {
        for s in [Subsystem::Arm(0), Subsystem::Arm(6), Subsystem::Object] {
            assert_eq!(core_id(wire_id(s), 7), Some(s));
        }
        assert_eq!(core_id(wire_id(Subsystem::Arm(7)), 7), None);
    }

    #[test]
    fn statuses_map_both_ways() {
        for s in [
            SolveStatus::Converged,
            SolveStatus::MaxIterations,
            SolveStatus::MaxTime,
            SolveStatus::Stalled,
            SolveStatus::Diverged,
        ] {
            assert_eq!(core_status(wire_status(s)), s);
        }
    }

    #[test]
    fn a_response_reads_back_as_written() {
        let samples = 5;
        let positions: Vec<f64> = (0..10).map(f64::from).collect();
        let price: Vec<f64> = (10..20).map(f64::from).collect();
        let torques = [0.5, -0.5, 1.5, 2.5];
        let mut payload = vec![f64::NAN; 3 * 2 * samples];
        write_response(&mut payload, samples, &positions, &price, &torques);
        let header = ResponseHeader {
            local_cost: 3.0,
            iterations: 4,
            min_curvature: f64::NAN,
            ..ResponseHeader::default()
        };
        let id = wire_id(Subsystem::Arm(1));
        let r = read_response(id, &header, WireStatus::Stalled, &payload, samples, 2);
        assert_eq!(r.positions, positions);
        assert_eq!(r.price, price);
        assert_eq!(r.torques, torques);
        assert_eq!(r.min_curvature, None);
        assert_eq!(r.report.status, SolveStatus::Stalled);
        assert_eq!(payload[2 * 2 * samples + 4..], [0.0; 6]);
    }
}
