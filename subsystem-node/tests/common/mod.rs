//! Shared helpers of the core tests: a deterministic random source and scenario
//! helpers.
#![allow(dead_code)]

use subsystem_node::model::Problem;
use subsystem_node::scenario::{builtin, parse_scenario, Scenario};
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
