//! Progress of `launch run`: one line per coordination iteration (iteration, `NSSE_z`,
//! `NSSE_beta`, `J`, the iteration's wall time) on stderr, where the log lines go too.
//! Each line is written whole under the stderr lock, so it never garbles a log line.
//!
//! Both transports report the same event: the coordination loop emits
//! `info!(iteration, nsse_z, nsse_beta, step, cost, seconds, "coordination iteration")`
//! (target `coordinator::coordination`).
//!
//! - In-process, [`layer`] catches the event in `launch`'s own subscriber.
//! - Over iceoryx2 the coordinator is another process: [`coordinator_log`] raises its
//!   log level for that one target, and [`consumed`], asked about every child's output
//!   line before it is relayed, turns the coordinator's iteration lines into progress
//!   lines.
//!
//! Progress is on with `--progress always`, or with `auto` (the default) when stderr is a
//! terminal; never with `--quiet`.

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};

use clap::ValueEnum;
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::filter::filter_fn;
use tracing_subscriber::layer::{Context, Layer};

/// The target and message of the coordination loop's per-iteration event.
const TARGET: &str = "coordinator::coordination";
const MESSAGE: &str = "coordination iteration";

static ENABLED: AtomicBool = AtomicBool::new(false);

/// When to print progress lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ProgressArg {
    /// When stderr is a terminal.
    Auto,
    /// Always (also into a pipe or a file).
    Always,
    /// Never.
    Never,
}

/// Turns progress on or off for this process (before the run starts).
pub fn configure(mode: ProgressArg, quiet: bool) {
    let on = !quiet
        && match mode {
            ProgressArg::Auto => std::io::stderr().is_terminal(),
            ProgressArg::Always => true,
            ProgressArg::Never => false,
        };
    ENABLED.store(on, Ordering::Relaxed);
}

fn enabled() -> bool {
    ENABLED.load(Ordering::Relaxed)
}

/// The figures of one coordination iteration, as the loop reports them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Iteration {
    /// Outer iteration, from 1.
    pub iteration: u64,
    /// `NSSE_z`.
    pub nsse_z: f64,
    /// `NSSE_beta` (`None` when prices are not predicted: reported as NaN).
    pub nsse_beta: Option<f64>,
    /// `J` on the coupled model.
    pub cost: f64,
    /// Wall time of the iteration (s).
    pub seconds: f64,
    /// The proximal weight of its continuation stage (0: the plain problem).
    pub proximal_weight: f64,
}

impl Iteration {
    /// The progress line.
    pub fn line(&self) -> String {
        format!(
            "iteration {:>4}  NSSE_z {:.3e}  NSSE_beta {}  J {:.9}  round {:.3} s",
            self.iteration,
            self.nsse_z,
            self.nsse_beta
                .map(|b| format!("{b:.3e}"))
                .unwrap_or_else(|| "-".into()),
            self.cost,
            self.seconds
        ) + &if self.proximal_weight > 0.0 {
            format!("  (proximal stage, weight {})", self.proximal_weight)
        } else {
            String::new()
        }
    }

    /// Parses the fields of a formatted `coordination iteration` log line (tracing's
    /// `key=value` text after the message); `None` if it is not one.
    pub fn parse_log_line(line: &str) -> Option<Self> {
        let at = line.find(MESSAGE)?;
        let mut it = Iteration {
            iteration: 0,
            nsse_z: f64::NAN,
            nsse_beta: None,
            cost: f64::NAN,
            seconds: f64::NAN,
            proximal_weight: 0.0,
        };
        let mut seen = 0;
        for token in line[at + MESSAGE.len()..].split_whitespace() {
            let Some((key, value)) = token.split_once('=') else {
                continue;
            };
            match key {
                "iteration" => {
                    it.iteration = value.parse().ok()?;
                    seen += 1;
                }
                "nsse_z" => {
                    it.nsse_z = value.parse().ok()?;
                    seen += 1;
                }
                "nsse_beta" => {
                    it.nsse_beta = value.parse::<f64>().ok().filter(|b| !b.is_nan());
                }
                "cost" => {
                    it.cost = value.parse().ok()?;
                    seen += 1;
                }
                "seconds" => {
                    it.seconds = value.parse().ok()?;
                    seen += 1;
                }
                "proximal_weight" => {
                    it.proximal_weight = value.parse().unwrap_or(0.0);
                }
                _ => {}
            }
        }
        (seen == 4).then_some(it)
    }
}

fn emit(it: &Iteration) {
    // Never panic on a closed stderr.
    let _ = writeln!(std::io::stderr().lock(), "{}", it.line());
}

/// The `RUST_LOG` for the coordinator process: `base`, plus the per-iteration events
/// when progress is on and the user did not set `RUST_LOG` (theirs is passed unchanged).
pub fn coordinator_log(base: &str) -> String {
    if enabled() && std::env::var_os("RUST_LOG").is_none() {
        format!("{base},{TARGET}=info")
    } else {
        base.to_owned()
    }
}

/// Whether output line `line` of child `name` was shown as a progress line, so that the
/// caller need not relay it: with progress on, the coordinator's iteration lines become
/// progress lines (and are relayed as they were too when the user asked for them with
/// `RUST_LOG`).
pub fn consumed(name: &str, line: &str) -> bool {
    if !(enabled() && name == "coordinator") {
        return false;
    }
    match Iteration::parse_log_line(line.trim_end_matches(['\n', '\r'])) {
        Some(it) => {
            emit(&it);
            std::env::var_os("RUST_LOG").is_none()
        }
        None => false,
    }
}

/// The layer of `launch`'s subscriber that prints in-process iterations.
pub fn layer<S: Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>>() -> impl Layer<S>
{
    ProgressLayer.with_filter(filter_fn(|m| {
        m.is_event() && m.target() == TARGET && *m.level() == Level::INFO
    }))
}

#[derive(Debug)]
struct ProgressLayer;

impl<S: Subscriber> Layer<S> for ProgressLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        if !enabled() {
            return;
        }
        let mut v = Fields::default();
        event.record(&mut v);
        if v.message != MESSAGE {
            return;
        }
        if let (Some(iteration), Some(nsse_z), Some(cost), Some(seconds)) =
            (v.iteration, v.nsse_z, v.cost, v.seconds)
        {
            emit(&Iteration {
                iteration,
                nsse_z,
                nsse_beta: v.nsse_beta.filter(|b| !b.is_nan()),
                cost,
                seconds,
                proximal_weight: v.proximal_weight.unwrap_or(0.0),
            });
        }
    }
}

#[derive(Debug, Default)]
struct Fields {
    message: String,
    iteration: Option<u64>,
    nsse_z: Option<f64>,
    nsse_beta: Option<f64>,
    cost: Option<f64>,
    seconds: Option<f64>,
    proximal_weight: Option<f64>,
}

impl Visit for Fields {
    fn record_f64(&mut self, field: &Field, value: f64) {
        match field.name() {
            "nsse_z" => self.nsse_z = Some(value),
            "nsse_beta" => self.nsse_beta = Some(value),
            "cost" => self.cost = Some(value),
            "seconds" => self.seconds = Some(value),
            "proximal_weight" => self.proximal_weight = Some(value),
            _ => {}
        }
    }

    fn record_u64(&mut self, field: &Field, value: u64) {
        if field.name() == "iteration" {
            self.iteration = Some(value);
        }
    }

    fn record_i64(&mut self, field: &Field, value: i64) {
        if field.name() == "iteration" {
            self.iteration = u64::try_from(value).ok();
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.message = format!("{value:?}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_coordinator_log_line() {
        let line = "2026-01-01T00:00:00.000000Z  INFO coordinator::coordination: coordination iteration iteration=7 nsse_z=1.5e-9 nsse_beta=NaN step=0.1 cost=124.5 seconds=0.031";
        let it = Iteration::parse_log_line(line).expect("parses");
        assert_eq!(it.proximal_weight, 0.0);
        assert!(!it.line().contains("proximal"));
        let staged =
            Iteration::parse_log_line(&format!("{line} proximal_weight=0.25")).expect("parses");
        assert_eq!(staged.proximal_weight, 0.25);
        assert!(staged.line().ends_with("(proximal stage, weight 0.25)"));
        assert_eq!(it.iteration, 7);
        assert_eq!(it.nsse_z, 1.5e-9);
        assert_eq!(it.nsse_beta, None);
        assert_eq!(it.cost, 124.5);
        assert_eq!(it.seconds, 0.031);
        assert!(Iteration::parse_log_line("INFO coordinator: all nodes registered").is_none());
    }
}
