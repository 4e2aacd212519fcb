//! Shared helpers of the core tests: a deterministic random source and scenario
//! helpers.
#![allow(dead_code)]

use subsystem_node::local::add_k_times;
use subsystem_node::local::{LocalKind, Subsystem};
use subsystem_node::model::Problem;
use subsystem_node::ocp::Ocp;
use subsystem_node::scenario::{builtin, parse_scenario, Scenario};
use subsystem_node::sweep::Cluster;
use subsystem_node::Error;

/// SplitMix64: deterministic, seedable, good enough for test inputs.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [-1, 1).
    pub fn sym(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
    pub fn index(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

pub fn scenario(name: &str) -> Scenario {
    builtin(name).expect("built-in scenario")
}

pub fn problem(name: &str) -> Problem {
    Problem::new(&scenario(name))
}

/// The initial guess of the scenario, repeated over the intervals, with a random
/// perturbation of size `noise`.
pub fn torques(problem: &Problem, rng: &mut Rng, noise: f64) -> Vec<f64> {
    let guess = problem.scenario.initial_guess();
    let mut tau = Vec::new();
    for g in &guess {
        for _ in 0..problem.intervals {
            tau.push(g[0] + noise * rng.sym());
            tau.push(g[1] + noise * rng.sym());
        }
    }
    tau
}

/// Relative distance `|a - b| / max(|a|, |b|, floor)` in max-norm.
pub fn rel_err(a: &[f64], b: &[f64], floor: f64) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().chain(b.iter()).fold(floor, |m, x| m.max(x.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

/// Consistent predictions of the coupled model at the initial guess, for `subsystem`.
pub fn predictions(p: &Problem, subsystem: Subsystem, kind: LocalKind) -> (Vec<f64>, Vec<f64>) {
    let guess: Vec<f64> = p
        .scenario
        .initial_guess()
        .iter()
        .flat_map(|g| (0..p.intervals).flat_map(move |_| *g))
        .collect();
    let mut c = Ocp::new(p, Cluster::coupled(p));
    c.gradient(&guess);
    let sw = c.sweep();
    let na = p.arm_count();
    let seq = 2 * p.samples();
    let beta: Vec<Vec<f64>> = (0..na)
        .map(|a| sw.input_sensitivity(a).iter().map(|v| -v).collect())
        .collect();
    match (subsystem, kind) {
        (Subsystem::Arm(i), LocalKind::ObjectAware) => {
            let kbar = subsystem_node::local::stiffness_without(p, Some(i));
            let det = kbar[0][0] * kbar[1][1] - kbar[0][1] * kbar[1][0];
            let inv = [
                [kbar[1][1] / det, -kbar[0][1] / det],
                [-kbar[1][0] / det, kbar[0][0] / det],
            ];
            let mut zb = vec![0.0; seq];
            let mut bs = vec![0.0; seq];
            for j in (0..na).filter(|&j| j != i) {
                let k = p.arms[j].stiffness;
                let z = sw.arm_positions(j);
                for n in 0..p.samples() {
                    let f = [
                        k[0][0] * z[2 * n] + k[0][1] * z[2 * n + 1],
                        k[1][0] * z[2 * n] + k[1][1] * z[2 * n + 1],
                    ];
                    zb[2 * n] += inv[0][0] * f[0] + inv[0][1] * f[1];
                    zb[2 * n + 1] += inv[1][0] * f[0] + inv[1][1] * f[1];
                }
                for (b, v) in bs.iter_mut().zip(&beta[j]) {
                    *b += v;
                }
            }
            (zb, bs)
        }
        (Subsystem::Arm(i), LocalKind::PriceOnly) => {
            let k = p.arms[i].stiffness;
            let mut beta_o = vec![0.0; sw.anchor_sensitivity().len()];
            add_k_times(&k, sw.anchor_sensitivity(), &mut beta_o, -1.0);
            (sw.object_positions().to_vec(), beta_o)
        }
        (Subsystem::Object, _) => {
            let mut a = vec![0.0; seq];
            for j in 0..na {
                let k = p.arms[j].stiffness;
                let z = sw.arm_positions(j);
                for n in 0..p.samples() {
                    a[2 * n] += k[0][0] * z[2 * n] + k[0][1] * z[2 * n + 1];
                    a[2 * n + 1] += k[1][0] * z[2 * n] + k[1][1] * z[2 * n + 1];
                }
            }
            (
                a,
                (0..seq).map(|i| beta.iter().map(|b| b[i]).sum()).collect(),
            )
        }
    }
}

/// What a mutated scenario text must produce.
pub enum Want {
    /// `Error::Scenario` naming exactly this field.
    Field(&'static str),
    /// `Error::ScenarioParse` whose message mentions this text.
    Parse(&'static str),
}

/// Parses every `(label, text, want)` mutation of `base` and fails with the list of the
/// cases that did not produce what they want.
pub fn check_mutations(base: &str, cases: &[(&str, String, Want)]) {
    let mut failures = Vec::new();
    for (label, text, want) in cases {
        assert_ne!(text, base, "{label}: the mutation changed nothing");
        let result = parse_scenario(text);
        let ok = match (want, &result) {
            (Want::Field(field), Err(Error::Scenario { field: got, .. })) => got == field,
            (Want::Parse(needle), Err(Error::ScenarioParse(message))) => message.contains(needle),
            _ => false,
        };
        if !ok {
            let wanted = match want {
                Want::Field(f) => format!("Scenario error on `{f}`"),
                Want::Parse(p) => format!("parse error mentioning `{p}`"),
            };
            failures.push(format!("{label}: want {wanted}, got {result:?}"));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}
