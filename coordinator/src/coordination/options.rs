//! What a coordination run is asked to do: the method and its settings, budgets,
//! tolerances and the proximal continuation, checked before any work.

use serde::{Deserialize, Serialize};
use subsystem_node::local::Stage;

use super::method::{Method, Setting};
use crate::error::{Error, Result};

/// Budgets and tolerances of a coordination run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoordinationOptions {
    /// The method.
    pub method: Method,
    /// Converged when `NSSE_z`, `NSSE_beta` and `step` are all at most this.
    pub tolerance: f64,
    /// Outer iteration budget.
    pub max_iterations: usize,
    /// Wall-clock budget (s).
    pub max_seconds: f64,
    /// Stalled when the best error has not improved for this many iterations.
    pub stall_iterations: usize,
    /// Take the start from the coordinator's coupled sweep at the guess instead of the
    /// subsystems' exchanges (for the benchmark's floor, whose trivial nodes would
    /// make the exchanges settle at a fixed point at once).
    #[serde(default)]
    pub coupled_start: bool,
    /// The proximal continuation (`None`: solve the plain problem from the start).
    #[serde(default)]
    pub continuation: Option<Continuation>,
}

/// The proximal continuation: the first `stages` outer iterations solve, each, the
/// problem with every arm's local objective extended by `weight/2 |tau_i - c_i|^2`, `c_i`
/// the arm's torques of the iteration before (the start's torques for the first), with
/// the weights `first_weight * factor^k`, `k = 0 .. stages - 1`; then the plain problem
/// to the run's tolerance. The term is separable over the arms, so the hierarchical
/// fixed point of a stage is the centralised minimiser of the same proximal problem,
/// which is unique where the weight exceeds the problem's negative curvature; taking
/// the weight down slowly keeps the iterates on that path of minimisers instead of
/// each level's own globalisation's path (ARCHITECTURE.md has what it measured). A
/// stage whose local solves did not all converge is repeated. The stages end early,
/// after a stage at whose answer every arm's local Hessian without the term has its
/// smallest eigenvalue above the stage's weight: every plain local problem is then
/// convex there by more than the term made it, so the term has nothing left to guard
/// (measured: requiring only convexity, > 0, sent ring-40 to another minimum; half the
/// weight made it crawl, 79 iterations). Between stages only the predictions carry over
/// (and what a method keeps, such as a trust radius): the map changes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Continuation {
    /// Weight of the first stage (cost per (N m)^2).
    pub first_weight: f64,
    /// Ratio of each stage's weight to the one before, in (0, 1).
    pub factor: f64,
    /// Proximal stages (outer iterations) before the plain problem.
    pub stages: u32,
}

impl Default for Continuation {
    /// Measured (ARCHITECTURE.md): the first weight three times the largest negative
    /// curvature met at the guess of any built-in scenario (0.15, ring-64), halved
    /// each stage (a quarter each time was too fast on ring-40), at most eight stages.
    fn default() -> Self {
        Self {
            first_weight: 0.5,
            factor: 0.5,
            stages: 8,
        }
    }
}

impl Continuation {
    /// The weight of proximal stage `k` (from 0).
    pub fn weight(&self, k: u32) -> f64 {
        self.first_weight * self.factor.powi(k as i32)
    }

    /// The stage after `stage` (stage `k + 1` has the weight `weight(k)`): the next of the
    /// schedule, or the plain problem (weight 0) once the stages are spent or the arms
    /// are `convex` at the answer of this one (every plain local problem convex by more
    /// than its weight).
    pub fn next(&self, stage: Stage, convex: bool) -> Stage {
        let next = stage.index;
        Stage {
            index: next + 1,
            weight: if next < self.stages && !convex {
                self.weight(next)
            } else {
                0.0
            },
        }
    }
}

impl Default for CoordinationOptions {
    /// [`CoordinationOptions::for_method`] of the default method.
    fn default() -> Self {
        Self::for_method(Method::default())
    }
}

impl CoordinationOptions {
    /// The default budgets and tolerances with `method` and its default continuation.
    pub fn for_method(method: Method) -> Self {
        Self {
            method,
            tolerance: 1e-12,
            max_iterations: 500,
            max_seconds: 600.0,
            stall_iterations: 60,
            coupled_start: false,
            continuation: method.default_continuation(),
        }
    }
}

impl CoordinationOptions {
    /// Checks the settings; errors name the setting.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(Error::Setting {
                field: field.into(),
                reason: reason.into(),
            })
        };
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return bad("tolerance", "must be a positive number");
        }
        if self.max_iterations == 0 {
            return bad("max_iterations", "must be at least 1");
        }
        if !(self.max_seconds.is_finite() && self.max_seconds > 0.0) {
            // Infinity would be no deadline, and JSON (the coordinator's --options-json)
            // cannot carry it.
            return bad(
                "max_seconds",
                "must be a positive, finite number of seconds",
            );
        }
        if let Some(c) = self.continuation {
            if !(c.first_weight.is_finite() && c.first_weight > 0.0) {
                return bad("continuation_weight", "must be a positive number");
            }
            if !(c.factor > 0.0 && c.factor < 1.0) {
                return bad("continuation_factor", "must be in (0, 1)");
            }
            if c.stages == 0 || c.stages > 100 {
                return bad("continuation_stages", "must be between 1 and 100");
            }
        }
        self.check_method()
    }

    /// The method's settings: each one used by the method, and valid.
    fn check_method(&self) -> Result<()> {
        let method = &self.method;
        let s = &method.settings;
        for setting in Setting::ALL {
            let given = match setting {
                Setting::Depth => s.depth.is_some(),
                Setting::Krylov => s.krylov.is_some(),
                Setting::Omega => s.omega.is_some(),
                Setting::Continuation => self.continuation.is_some(),
            };
            if given && !method.uses(setting) {
                let used: Vec<_> = Setting::ALL
                    .into_iter()
                    .filter(|s| method.uses(*s))
                    .map(Setting::name)
                    .collect();
                return Err(Error::Setting {
                    field: setting.name().into(),
                    reason: format!(
                        "the method {} does not use it (it uses: {})",
                        method.name(),
                        if used.is_empty() {
                            "none".into()
                        } else {
                            used.join(", ")
                        }
                    ),
                });
            }
        }
        let bad = |field: &str, reason: &str| {
            Err(Error::Setting {
                field: field.into(),
                reason: reason.into(),
            })
        };
        if s.depth.is_some_and(|depth| depth == 0 || depth > 100) {
            return bad("depth", "must be between 1 and 100");
        }
        if s.krylov.is_some_and(|krylov| krylov == 0 || krylov > 500) {
            return bad("krylov", "must be between 1 and 500");
        }
        if s.omega
            .is_some_and(|w| !(w.is_finite() && w > 0.0 && w <= 2.0))
        {
            return bad("omega", "must be in (0, 2]");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::coordination::MethodSettings;

    /// `options` with `setting` given (to a valid value).
    fn with(mut options: CoordinationOptions, setting: Setting) -> CoordinationOptions {
        let s = &mut options.method.settings;
        match setting {
            Setting::Depth => s.depth = Some(5),
            Setting::Krylov => s.krylov = Some(5),
            Setting::Omega => s.omega = Some(0.5),
            Setting::Continuation => options.continuation = Some(Continuation::default()),
        }
        options
    }

    #[test]
    fn a_setting_is_refused_with_the_method_named_where_the_method_does_not_use_it() {
        let mut refused = 0;
        for method in Method::all() {
            let plain = CoordinationOptions {
                continuation: None,
                ..CoordinationOptions::for_method(method)
            };
            plain.validate().unwrap();
            for setting in Setting::ALL {
                let options = with(plain, setting);
                match options.validate() {
                    Ok(()) => assert!(method.uses(setting), "{method:?} took {setting:?}"),
                    Err(Error::Setting { field, reason }) => {
                        assert!(!method.uses(setting), "{method:?}: {field}: {reason}");
                        assert_eq!(field, setting.name());
                        assert!(
                            reason.starts_with(&format!(
                                "the method {} does not use it",
                                method.name()
                            )),
                            "{reason}"
                        );
                        refused += 1;
                    }
                    Err(e) => panic!("{method:?} with {setting:?}: {e}"),
                }
            }
        }
        // Of the 24 pairs, the 9 that the registrations name are taken.
        assert_eq!(refused, 15);
    }

    #[test]
    fn settings_are_checked_for_their_range() {
        let anderson = Method::named("anderson").unwrap();
        for (settings, field) in [
            (
                MethodSettings {
                    depth: Some(0),
                    ..Default::default()
                },
                "depth",
            ),
            (
                MethodSettings {
                    depth: Some(101),
                    ..Default::default()
                },
                "depth",
            ),
            (
                MethodSettings {
                    omega: Some(0.0),
                    ..Default::default()
                },
                "omega",
            ),
            (
                MethodSettings {
                    omega: Some(f64::NAN),
                    ..Default::default()
                },
                "omega",
            ),
        ] {
            let options = CoordinationOptions::for_method(anderson.with_settings(settings));
            let e = options.validate().unwrap_err();
            assert!(
                matches!(&e, Error::Setting { field: f, .. } if f == field),
                "{e}"
            );
        }
        let newton = Method::named("newton").unwrap().with_krylov(0);
        let e = CoordinationOptions::for_method(newton)
            .validate()
            .unwrap_err();
        assert!(
            matches!(&e, Error::Setting { field, .. } if field == "krylov"),
            "{e}"
        );
    }

    /// The JSON that `launch` passes to the coordinator as `--options-json`, as cd15b88
    /// wrote it, still reads; today's reads back as it was written.
    #[test]
    fn options_json_reads_the_older_form_and_round_trips() {
        let old = r#"{"method":{"newton-krylov":{"krylov":40}},"tolerance":1e-12,
            "max_iterations":500,"max_seconds":600.0,"stall_iterations":60,
            "coupled_start":false,"continuation":{"first_weight":0.5,"factor":0.5,"stages":8}}"#;
        let options: CoordinationOptions = serde_json::from_str(old).unwrap();
        assert_eq!(
            options,
            CoordinationOptions::for_method(Method::default().with_krylov(40))
        );
        for (json, method) in [
            (r#""gradient""#, Method::named("gradient").unwrap()),
            (
                r#"{"anderson":{"depth":10,"omega":null}}"#,
                Method::named("anderson").unwrap().with_depth(10),
            ),
            (
                r#"{"paper":{"omega":1.0}}"#,
                Method::named("paper").unwrap().with_omega(1.0),
            ),
            (
                r#"{"relaxation":{"omega":null}}"#,
                Method::named("relaxation").unwrap(),
            ),
        ] {
            let read: Method = serde_json::from_str(json).unwrap();
            assert_eq!(read, method, "{json}");
        }
        for method in Method::all() {
            for method in [method, method.with_omega(0.5).with_depth(3)] {
                let options = CoordinationOptions::for_method(method);
                let json = serde_json::to_string(&options).unwrap();
                let back: CoordinationOptions = serde_json::from_str(&json).unwrap();
                assert_eq!(back, options, "{json}");
            }
        }
        for (json, needle) in [
            (r#""steepest""#, "no method `steepest`"),
            (r#"{"paper":{"omgea":1.0}}"#, "unknown field `omgea`"),
            (
                r#"{"paper":{},"gradient":{}}"#,
                "one method expected, got several",
            ),
            (r#"{}"#, "one method expected, got none"),
            (
                r#"{"anderson":{"depth":"ten"}}"#,
                "invalid type: string \"ten\", expected usize",
            ),
        ] {
            let e = serde_json::from_str::<Method>(json)
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle), "{json}: {e}");
        }
    }
}
