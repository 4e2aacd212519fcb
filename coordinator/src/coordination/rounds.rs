//! The round trips of a run. Every request a method makes goes through [`Rounds`], which
//! builds it from `w`, numbers it, times it and checks the answers; methods see `w` and
//! `F(w)` (or their derivatives), never a transport.

use std::time::Instant;

use subsystem_node::local::{LocalKind, Response, Stage};
use subsystem_node::model::Problem;
use subsystem_node::solver::SolveStatus;

use super::layout::{transposed, Layout, RequestBuilder};
use super::record::RoundTime;
use crate::error::{Error, Party, Result};
use crate::transport::{Request, RequestKind, Transport};

/// The transport of a run with its round counter and the time of every round trip.
pub(crate) struct Rounds<'a> {
    problem: &'a Problem,
    layout: Layout,
    builder: RequestBuilder,
    timed: Timed<'a>,
    /// The `w` of the last solve round: tangent and adjoint rounds linearise every
    /// subsystem at its last solution, so they are only valid there.
    solved_at: Vec<f64>,
}

/// The transport, counted and timed.
struct Timed<'a> {
    transport: &'a mut dyn Transport,
    /// Round trips that were answered.
    count: usize,
    /// Every round trip, a failed one too.
    times: Vec<RoundTime>,
}

impl Timed<'_> {
    /// One round trip of `requests` as round `count + 1`: exchanges, times, counts,
    /// checks.
    fn round(&mut self, requests: &[Request<'_>], seq: usize) -> Result<Vec<Response>> {
        let t = Instant::now();
        let out = self.transport.exchange(self.count as u64 + 1, requests);
        let seconds = t.elapsed().as_secs_f64();
        self.times.push(RoundTime {
            kind: requests.first().map(|r| r.kind).unwrap_or_default(),
            seconds,
            local_seconds: out.as_ref().map_or(0.0, |responses| {
                responses.iter().fold(0.0, |m, r| m.max(r.report.seconds))
            }),
            local_cpu_seconds: out.as_ref().map_or(0.0, |responses| {
                responses
                    .iter()
                    .fold(0.0, |m, r| m.max(r.report.cpu_seconds))
            }),
        });
        let responses = out?;
        self.count += 1;
        check_responses(&responses, requests, self.count as u64, seq)?;
        Ok(responses)
    }
}

impl<'a> Rounds<'a> {
    /// No round made yet, at continuation stage 0.
    pub(crate) fn new(
        problem: &'a Problem,
        layout: Layout,
        transport: &'a mut dyn Transport,
    ) -> Self {
        Self {
            problem,
            builder: RequestBuilder::new(&layout),
            layout,
            timed: Timed {
                transport,
                count: 0,
                times: Vec::new(),
            },
            solved_at: Vec::new(),
        }
    }

    /// The layout of `w`.
    pub(crate) fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Round trips answered so far.
    pub(crate) fn count(&self) -> usize {
        self.timed.count
    }

    /// The continuation stage the requests carry.
    pub(crate) fn stage(&self) -> Stage {
        self.builder.stage
    }

    /// Sets the continuation stage of the requests from now on.
    pub(crate) fn set_stage(&mut self, stage: Stage) {
        self.builder.stage = stage;
    }

    /// Every round trip made, timed, in order.
    pub(crate) fn into_times(self) -> Vec<RoundTime> {
        self.timed.times
    }

    /// A simulation round at `w` (torques held; the start's exchanges).
    pub(crate) fn simulate(&mut self, w: &[f64]) -> Result<Vec<Response>> {
        self.builder.build(self.problem, &self.layout, w);
        let requests = self
            .builder
            .requests(self.layout.arms, RequestKind::Simulate);
        self.timed.round(&requests, self.layout.seq)
    }

    /// A solve round at `w`: every subsystem's predictions, its answers `F(w)`.
    pub(crate) fn solve(&mut self, w: &[f64]) -> Result<Vec<Response>> {
        self.solved_at.clear();
        self.builder.build(self.problem, &self.layout, w);
        let requests = self.builder.requests(self.layout.arms, RequestKind::Solve);
        let responses = self.timed.round(&requests, self.layout.seq)?;
        self.solved_at.extend_from_slice(w);
        Ok(responses)
    }

    /// An error unless the subsystems last solved at `w` (derivative rounds linearise
    /// there).
    pub(crate) fn check_solved_at(&self, w: &[f64]) -> Result<()> {
        if self.solved_at == w {
            Ok(())
        } else {
            Err(Error::Invariant(
                "derivative rounds asked at a point the subsystems did not last solve at".into(),
            ))
        }
    }

    /// `(dF/dw) v` by one tangent round, at the last solve round's `w`.
    pub(crate) fn tangent(&mut self, v: &[f64]) -> Result<Vec<f64>> {
        let layout = &self.layout;
        self.builder.build(self.problem, layout, v);
        // Object-aware `w` holds no object prediction: only the arms answer tangents.
        let answering = if layout.kind == LocalKind::ObjectAware {
            layout.arms
        } else {
            layout.arms + 1
        };
        let mut requests = self.builder.requests(layout.arms, RequestKind::Tangent);
        requests.truncate(answering);
        let responses = self.timed.round(&requests, layout.seq)?;
        let mut out = vec![0.0; layout.len()];
        layout.response_vector(&responses, &mut out);
        Ok(out)
    }

    /// `(dF/dw)^T v` by one adjoint round to every subsystem (price-only `w` only), at the
    /// last solve round's `w`: each receives the weights `v` puts on what it reports and
    /// answers the weights on its two predicted sequences, which the transpose of the
    /// request map takes back onto `w`.
    pub(crate) fn adjoint(&mut self, v: &[f64]) -> Result<Vec<f64>> {
        let layout = &self.layout;
        if layout.kind != LocalKind::PriceOnly {
            return Err(Error::Setting {
                field: "method".into(),
                reason: "P^T e needs price-only local problems".into(),
            });
        }
        let requests = self.builder.adjoint_requests(layout, v);
        let responses = self.timed.round(&requests, layout.seq)?;
        Ok(transposed(self.problem, layout, &responses))
    }
}

/// Every request answered, once, with sequences of the right length and finite numbers.
fn check_responses(
    responses: &[Response],
    requests: &[Request<'_>],
    round: u64,
    seq: usize,
) -> Result<()> {
    if responses.len() != requests.len() {
        return Err(Error::Transport {
            party: Party::Every,
            reason: format!(
                "expected {} responses, got {}",
                requests.len(),
                responses.len()
            ),
        });
    }
    for (r, q) in responses.iter().zip(requests) {
        let who = q.subsystem;
        if r.positions.len() != seq || r.price.len() != seq {
            return Err(Error::Transport {
                party: who.into(),
                reason: "response with wrong sequence lengths".into(),
            });
        }
        for (what, v) in [
            ("positions", &r.positions),
            ("prices", &r.price),
            ("torques", &r.torques),
        ] {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(Error::NonFinite {
                    subsystem: who,
                    round,
                    what: what.into(),
                });
            }
        }
        if r.report.status == SolveStatus::Diverged {
            return Err(Error::NonFinite {
                subsystem: who,
                round,
                what: "local solve".into(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use subsystem_node::local::default_options;
    use subsystem_node::scenario::builtin;

    use super::*;
    use crate::centralized::initial_guess;
    use crate::coordination::linalg::sq;
    use crate::coordination::start;
    use crate::transport::InProcess;

    /// The assembled `(dF/dw)^T` (adjoint round + transposed request map) against the
    /// assembled `dF/dw` (tangent round + request map): `<J^T v, d> = <v, J d>` for the
    /// price-only layout, with and without prices.
    #[test]
    fn assembled_transpose_passes_the_dot_product_test() {
        for (name, prices) in [("dual-arm", true), ("ring-4", true), ("dual-arm", false)] {
            let problem = Problem::new(&builtin(name).unwrap());
            let layout = Layout::new(&problem, LocalKind::PriceOnly, prices);
            let mut transport = InProcess::new(
                &problem,
                LocalKind::PriceOnly,
                default_options(LocalKind::PriceOnly),
            )
            .unwrap();
            // Predictions of the coupled model at the guess (prices too when used).
            let w = start::coupled(&problem, &layout, &initial_guess(&problem)).unwrap();
            let mut rounds = Rounds::new(&problem, layout.clone(), &mut transport);
            rounds.solve(&w).unwrap();
            let mut seed = 0x9e3779b97f4a7c15u64;
            let mut random = |ranges: &[std::ops::Range<usize>]| {
                let mut v = vec![0.0; layout.len()];
                for r in ranges {
                    for x in &mut v[r.clone()] {
                        seed ^= seed << 13;
                        seed ^= seed >> 7;
                        seed ^= seed << 17;
                        *x = (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                    }
                }
                v
            };
            let mut ranges = layout.position_ranges();
            ranges.extend(layout.price_ranges());
            let (v, d) = (random(&ranges), random(&ranges));
            rounds.check_solved_at(&w).unwrap();
            let jtv = rounds.adjoint(&v).unwrap();
            let jd = rounds.tangent(&d).unwrap();
            let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
            let (lhs, rhs) = (dot(&jtv, &d), dot(&v, &jd));
            let scale = sq(&jtv).sqrt() * sq(&d).sqrt();
            let err = (lhs - rhs).abs() / scale;
            eprintln!(
                "{name} prices {prices}: <J^T v, d> {lhs:e}, <v, J d> {rhs:e}, relative {err:e}"
            );
            assert!(err <= 1e-10, "{name}: dot-product test failed, {err:e}");
            assert_eq!(rounds.count(), 3);
        }
    }
}
