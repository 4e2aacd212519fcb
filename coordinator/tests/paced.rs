//! The closed loop paced by the wall clock (docs/model.md "Receding horizon", "Real
//! time"), with a controller whose plans are known numbers and whose solve time is set:
//! without misses the paced loop is the lockstep loop, bit for bit; with every solve
//! longer than the period, every step misses and applies the most recent plan that
//! arrived, shifted to its interval, or the guess before any did. Deadlines are tens of
//! milliseconds; a slow machine only makes solves later, so the missing case stays a
//! miss.

use std::time::Duration;

use coordinator::centralized::initial_guess;
use coordinator::closed_loop::{
    run_closed_loop, ClosedLoopOptions, Controller, StepInput, StepPlan,
};
use coordinator::paced::{run_paced_loop, PacedResult};
use coordinator::Error;
use subsystem_node::receding::{select_plan, AppliedPlan, PlanArrival};
use subsystem_node::scenario::{builtin, Scenario};
use subsystem_node::solver::SolveStatus;

/// Plans the guess plus a small offset that names the step and the interval, after
/// sleeping `delay`.
struct Known {
    delay: Duration,
}

/// The offset of plan `step`'s interval `j` for joint `c` of arm `a`.
fn offset(step: usize, a: usize, j: usize, c: usize) -> f64 {
    1e-3 * (step as f64 + 0.1 * j as f64) * if (a + c).is_multiple_of(2) { 1.0 } else { -1.0 }
}

impl Controller for Known {
    fn name(&self) -> String {
        "known".into()
    }

    fn solve_step(&mut self, input: &StepInput<'_>) -> coordinator::Result<StepPlan> {
        std::thread::sleep(self.delay);
        let n = input.problem.intervals;
        let mut torques = initial_guess(input.problem);
        for (i, v) in torques.iter_mut().enumerate() {
            let (a, j, c) = (i / (2 * n), (i % (2 * n)) / 2, i % 2);
            *v += offset(input.step, a, j, c);
        }
        Ok(StepPlan {
            torques,
            status: SolveStatus::Converged,
            iterations: 1,
            rounds: 0,
            cost: 1.0,
        })
    }
}

fn scenario() -> Scenario {
    builtin("dual-arm-push").expect("built-in")
}

fn options(steps: usize) -> ClosedLoopOptions {
    ClosedLoopOptions {
        steps,
        iterations_per_step: None,
        compare_centralized: false,
    }
}

fn paced(steps: usize, period: f64, delay_ms: u64) -> PacedResult {
    let mut known = Known {
        delay: Duration::from_millis(delay_ms),
    };
    run_paced_loop(&scenario(), &mut known, &options(steps), period).expect("paced loop")
}

#[test]
fn without_misses_the_paced_loop_is_the_lockstep_loop() {
    let r = paced(6, 0.05, 0);
    assert_eq!(r.misses, 0, "{:?}", r.steps);
    let lockstep = run_closed_loop(
        &scenario(),
        &mut Known {
            delay: Duration::ZERO,
        },
        &options(6),
    )
    .expect("lockstep loop");
    for (p, l) in r.steps.iter().zip(&lockstep.steps) {
        assert_eq!(
            p.applied_plan,
            AppliedPlan::Plan {
                step: p.k,
                interval: 0
            }
        );
        assert_eq!(p.applied_torques, l.applied_torques, "step {}", p.k);
    }
    assert_eq!(r.trajectory, lockstep.trajectory);
    assert_eq!(r.closed_loop_cost, lockstep.closed_loop_cost);
    assert_eq!(r.plans.len(), 6);
}

#[test]
fn a_late_plan_is_not_applied_and_the_most_recent_one_is_shifted() {
    // Every solve takes 2.5 periods: no plan is in time, so every step misses.
    let (steps, period) = (12, 0.03);
    let r = paced(steps, period, 75);
    assert_eq!(r.misses, steps, "{:?}", r.steps);
    assert_eq!(r.steps[0].applied_plan, AppliedPlan::Guess);
    let guess = initial_guess(&subsystem_node::model::Problem::new(&scenario()));
    let n = scenario().horizon.intervals;
    let arrivals: Vec<PlanArrival> = r
        .plans
        .iter()
        .map(|p| PlanArrival {
            step: p.step,
            arrival: p.arrival_seconds,
        })
        .collect();
    let mut shifted = 0;
    for s in &r.steps {
        assert!(s.missed);
        assert_eq!(
            s.applied_plan,
            select_plan(s.k, period, n, &arrivals).applied
        );
        for (a, applied) in s.applied_torques.iter().enumerate() {
            let expected = match s.applied_plan {
                AppliedPlan::Guess => [guess[2 * a * n], guess[2 * a * n + 1]],
                AppliedPlan::Plan { step, interval } => {
                    assert!(step < s.k && interval == (s.k - step).min(n - 1), "{s:?}");
                    shifted += 1;
                    let base = 2 * a * n + 2 * interval;
                    [
                        guess[base] + offset(step, a, interval, 0),
                        guess[base + 1] + offset(step, a, interval, 1),
                    ]
                }
            };
            assert_eq!(*applied, expected, "step {}", s.k);
        }
    }
    assert!(
        shifted > 0,
        "no plan arrived in {steps} steps: {:?}",
        r.plans
    );
    // The controller planned the newest measurement, not every one.
    assert!(
        r.plans.windows(2).all(|w| w[1].step >= w[0].step + 2),
        "{:?}",
        r.plans
    );
}

#[test]
fn a_period_that_is_not_positive_is_refused() {
    for period in [0.0, -0.1, f64::NAN] {
        let mut known = Known {
            delay: Duration::ZERO,
        };
        match run_paced_loop(&scenario(), &mut known, &options(2), period) {
            Err(Error::Setting { field, reason }) => {
                assert_eq!(field, "period");
                assert!(reason.contains("positive number of seconds"), "{reason}");
            }
            other => panic!("{period}: {other:?}"),
        }
    }
}
