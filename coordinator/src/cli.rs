//! The coordination settings as command-line arguments, shared by the `coordinator`
//! and `launch` binaries so that the two cannot drift (clap derive; the doc comments are
//! the help text). The methods, their help and the settings each one uses come from
//! the registry of coordination methods: a new method needs no change here.

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use clap::Args;

use crate::coordination::{Continuation, CoordinationOptions, Method, MethodSettings, Setting};

/// Coordination settings.
#[derive(Debug, Clone, Args)]
pub struct CoordinationArgs {
    /// Coordination method.
    #[arg(long, default_value = Method::default().name(), value_parser = methods())]
    pub method: Method,
    #[arg(long, help = used_by(Setting::Depth, "Anderson history depth"))]
    pub depth: Option<usize>,
    #[arg(long, help = used_by(Setting::Krylov, "Largest Krylov subspace per Newton–Krylov iteration"))]
    pub krylov: Option<usize>,
    #[arg(long, help = used_by(Setting::Omega, "Damping omega of the fixed-point map (default 1/n); for `paper`, replaces the printed `P^T e` rule by the fixed point `w <- w + omega e`"))]
    pub omega: Option<f64>,
    /// Stopping tolerance on NSSE and step.
    #[arg(long, default_value_t = 1e-12)]
    pub tolerance: f64,
    /// Outer iteration budget.
    #[arg(long, default_value_t = 500)]
    pub max_iterations: usize,
    /// Wall-clock budget of the coordination (s).
    #[arg(long, default_value_t = 600.0)]
    pub max_seconds: f64,
    /// Start from the coordinator's coupled sweep instead of the subsystems' exchanges
    /// (the benchmark's floor).
    #[arg(long, hide = true)]
    pub coupled_start: bool,
    /// Solve the plain problem from the first iteration, without the proximal
    /// continuation. By default the methods that use one first take up to eight outer
    /// iterations on problems with every arm's objective extended by
    /// weight/2 |tau_i - c_i|^2 (centred at the iteration before's answer, the weight
    /// halved each time, ending early once every plain local problem is convex), so
    /// that the hierarchical solve follows one path of minimisers, the one a centralised
    /// solve follows, and reaches the same local minimum where the problem has several
    /// (ring-40 .. ring-64).
    #[arg(long, conflicts_with_all = ["continuation_weight", "continuation_factor", "continuation_stages"])]
    pub no_continuation: bool,
    #[arg(long, help = used_by(Setting::Continuation, &format!("First proximal weight of the continuation (cost per (N m)^2; default {}); it should exceed the largest negative curvature of the problem along the path (ring-64: 0.15)", Continuation::default().first_weight)))]
    pub continuation_weight: Option<f64>,
    #[arg(long, help = used_by(Setting::Continuation, &format!("Ratio of each proximal weight of the continuation to the one before (default {})", Continuation::default().factor)))]
    pub continuation_factor: Option<f64>,
    #[arg(long, help = used_by(Setting::Continuation, &format!("Largest number of proximal stages (outer iterations) of the continuation (default {})", Continuation::default().stages)))]
    pub continuation_stages: Option<u32>,
}

/// `--method`'s values: the registered methods, each with its help.
fn methods() -> impl TypedValueParser<Value = Method> {
    PossibleValuesParser::new(Method::all().map(|m| PossibleValue::new(m.name()).help(m.help())))
        .try_map(|name| Method::named(&name))
}

/// `what`, and the methods that use `setting`.
fn used_by(setting: Setting, what: &str) -> String {
    let methods: Vec<&str> = Method::all()
        .filter(|m| m.uses(setting))
        .map(|m| m.name())
        .collect();
    format!("{what} [used by: {}]", methods.join(", "))
}

impl CoordinationArgs {
    /// The options these arguments select (not yet validated: settings given to a method
    /// that does not use them are refused by [`CoordinationOptions::validate`]).
    pub fn options(&self) -> CoordinationOptions {
        let method = self.method.with_settings(MethodSettings {
            depth: self.depth,
            krylov: self.krylov,
            omega: self.omega,
        });
        let given = [
            self.continuation_weight.is_some(),
            self.continuation_factor.is_some(),
            self.continuation_stages.is_some(),
        ];
        let defaults = Continuation::default();
        let continuation = (!self.no_continuation
            && (method.uses(Setting::Continuation) || given.contains(&true)))
        .then(|| Continuation {
            first_weight: self.continuation_weight.unwrap_or(defaults.first_weight),
            factor: self.continuation_factor.unwrap_or(defaults.factor),
            stages: self.continuation_stages.unwrap_or(defaults.stages),
        });
        CoordinationOptions {
            method,
            tolerance: self.tolerance,
            max_iterations: self.max_iterations,
            max_seconds: self.max_seconds,
            coupled_start: self.coupled_start,
            continuation,
            ..CoordinationOptions::for_method(method)
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::Error;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        coordination: CoordinationArgs,
    }

    fn options(args: &[&str]) -> CoordinationOptions {
        let cli = Cli::try_parse_from(std::iter::once("test").chain(args.iter().copied()));
        cli.unwrap().coordination.options()
    }

    fn refused(args: &[&str]) -> (String, String) {
        match options(args).validate() {
            Err(Error::Setting { field, reason }) => (field, reason),
            other => panic!("{args:?}: {other:?}"),
        }
    }

    #[test]
    fn the_defaults_are_the_default_options() {
        assert_eq!(options(&[]), CoordinationOptions::default());
        for method in Method::all() {
            assert_eq!(
                options(&["--method", method.name()]),
                CoordinationOptions::for_method(method)
            );
        }
        let paper = options(&["--method", "paper", "--omega", "1"]);
        paper.validate().unwrap();
        assert_eq!(paper.method.command_line(), "paper --omega 1");
        let plain = options(&["--no-continuation"]);
        assert_eq!(plain.continuation, None);
        let c = options(&["--continuation-stages", "3"])
            .continuation
            .unwrap();
        assert_eq!((c.stages, c.factor), (3, Continuation::default().factor));
    }

    #[test]
    fn options_a_method_ignores_are_refused_with_the_method_named() {
        let (field, reason) = refused(&["--omega", "0.5"]);
        assert_eq!(field, "omega");
        assert!(
            reason.contains("the method newton-krylov does not use it"),
            "{reason}"
        );
        let (field, reason) = refused(&["--method", "relaxation", "--depth", "4"]);
        assert_eq!(field, "depth");
        assert!(
            reason.contains("the method relaxation does not use it"),
            "{reason}"
        );
        let (field, reason) = refused(&["--method", "anderson", "--krylov", "20"]);
        assert_eq!(field, "krylov");
        assert!(
            reason.contains("the method anderson does not use it"),
            "{reason}"
        );
        let (field, reason) = refused(&["--method", "gradient", "--continuation-weight", "0.3"]);
        assert_eq!(field, "continuation");
        assert!(
            reason.contains("the method gradient does not use it"),
            "{reason}"
        );
        // Turning the continuation off while setting it is a contradiction clap refuses.
        let both = ["test", "--no-continuation", "--continuation-factor", "0.3"];
        let e = Cli::try_parse_from(both).unwrap_err().to_string();
        assert!(e.contains("--continuation-factor"), "{e}");
    }
}
