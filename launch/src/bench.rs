//! `launch bench`: round cost against its floors and scaling over `ring-n`, measured
//! side by side in one run by spawning `launch run` (this executable) and reading each
//! run's `result.json`; and the closed loop ([`mpc`], `launch mpc`). Writes `bench.json`
//! and `bench.md`. Across two simulated hosts: [`multi_host`].

mod mpc;
mod multi_host;

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

use anyhow::{bail, Context, Result};
use clap::Args;
use serde::Serialize;
use serde_json::Value;

use crate::common::write_output;

/// Arguments of `launch bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// A reduced set (ring-2, ring-4, ring-8) that finishes in well under a minute.
    #[arg(long)]
    pub quick: bool,
    /// Output folder for bench.json, bench.md and every run's files.
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// Only the section across two simulated hosts (needs root; `multi_host.json`).
    #[arg(long)]
    pub multi_host_only: bool,
}

/// Round cost on `dual-arm`.
#[derive(Debug, Serialize)]
struct RoundCost {
    /// Median / p90 time of an Anderson round (one exchange per iteration), iceoryx2 (s).
    iceoryx2_median: f64,
    iceoryx2_p90: f64,
    /// The same rounds in-process (threads) (s).
    in_process_median: f64,
    in_process_p90: f64,
    /// Median slowest local solve of a round over iceoryx2 (s): the round's compute.
    local_compute_median: f64,
    /// Median round with nodes that answer at once (s): the same processes, message
    /// sizes and coordinator update (anderson), so transport, wake-ups and the
    /// coordinator's own work per round.
    floor_median: f64,
    /// `(iceoryx2 round - in-process round) / iceoryx2 round`.
    overhead_ratio: f64,
    /// `(iceoryx2 round - local compute) / floor round`: the median over the iceoryx2
    /// iterations of each one's time less its slowest local solve, over the floor's
    /// median.
    floor_ratio: f64,
    /// The same three figures for the exchange alone (the round trip, without the
    /// coordinator's update between rounds): medians of the iterations' `round_seconds`
    /// (one round each), iceoryx2, in-process and floor (s).
    iceoryx2_exchange_median: f64,
    in_process_exchange_median: f64,
    floor_exchange_median: f64,
    /// `(iceoryx2 exchange - in-process exchange) / iceoryx2 exchange`.
    exchange_overhead_ratio: f64,
    /// `(iceoryx2 exchange - local compute) / floor exchange`, paired per iteration as
    /// `floor_ratio`.
    exchange_floor_ratio: f64,
    /// The round trip less its slowest local solve, paired per iteration: iceoryx2 and
    /// in-process medians (s), and the in-process slowest local solve's median (s).
    exchange_non_compute_median: f64,
    in_process_exchange_non_compute_median: f64,
    in_process_compute_median: f64,
    /// What the transport itself adds: `(iceoryx2 - in-process)` non-compute exchange
    /// over the iceoryx2 round (the rest of `overhead_ratio` is the local solves running
    /// slower as processes than as threads).
    transport_overhead_ratio: f64,
    /// The default method on `dual-arm` as processes, [`DEFAULT_RUNS`] runs: median,
    /// fastest and slowest coordination wall time to the full stopping test (s); the
    /// other figures are the median run's.
    default_seconds: f64,
    default_seconds_min: f64,
    default_seconds_max: f64,
    /// Median and fastest wall time to the first solve round with `NSSE_z` and
    /// `NSSE_beta` at most the tolerance (the error test alone, before the step test; s).
    default_seconds_to_error: f64,
    default_seconds_to_error_min: f64,
    default_iterations: u64,
    /// Its round trips and their median time (s).
    default_rounds: u64,
    default_median_round_seconds: f64,
    default_relative_gap: f64,
    /// Where the median run's time to the error test went (its `error_met_split`): the
    /// round trips, the slowest subsystem's computation within them (summed over the
    /// rounds; wall, and the largest CPU time), the coordinator's own work (s), and the
    /// same round trips at the floor: their count times `floor_exchange_median` (s).
    default_error_rounds: u64,
    default_error_round_seconds: f64,
    default_error_local_seconds: f64,
    default_error_local_cpu_seconds: f64,
    default_error_coordinator_seconds: f64,
    default_error_floor_seconds: f64,
}

/// One scenario of the scaling table.
#[derive(Debug, Serialize)]
struct Scaling {
    scenario: String,
    converged: bool,
    iterations: u64,
    rounds: u64,
    /// Coordination wall time (s).
    seconds: f64,
    /// Median outer-iteration time (s).
    median_iteration_seconds: f64,
    /// Median of every round trip's time (start, solve and tangent rounds alike, s).
    median_round_seconds: f64,
    /// Sum over the rounds of the largest CPU time of a subsystem's computation, plus
    /// the coordinator's own work between rounds (s): the wall time with one core per
    /// process and an instant transport.
    critical_path_seconds: f64,
    coordinator_peak_rss_kb: Option<u64>,
    node_peak_rss_kb: Option<u64>,
    centralized_seconds: f64,
    centralized_cost: f64,
    cost: f64,
    relative_gap: f64,
    /// Hierarchical coordination time over the centralised solve time.
    time_ratio: f64,
}

#[derive(Debug, Serialize)]
struct Bench {
    machine: String,
    quick: bool,
    round_cost: RoundCost,
    scaling: Vec<Scaling>,
    mpc: mpc::MpcBench,
    multi_host: multi_host::MultiHost,
}

fn launch_run(out: &Path, case: &str, args: &[&str]) -> Result<Value> {
    let exe = std::env::current_exe().context("finding the launch executable")?;
    let dir = out.join(case);
    let status = Command::new(exe)
        .arg("run")
        .args(args)
        .args(["--quiet", "--progress", "never", "--out"])
        .arg(&dir)
        .status()
        .with_context(|| format!("running launch run {}", args.join(" ")))?;
    if !matches!(status.code(), Some(0) | Some(3)) {
        bail!("launch run {} failed: {status}", args.join(" "));
    }
    let path = dir.join("result.json");
    read_json(&path)
}

/// The JSON file a run wrote.
fn read_json(path: &Path) -> Result<Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// A number of a run's JSON, NaN where it is missing.
fn number(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn column(r: &Value, key: &str) -> Vec<f64> {
    r["history"]
        .as_array()
        .map(|h| h.iter().filter_map(|x| x[key].as_f64()).collect())
        .unwrap_or_default()
}

fn quantile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn peak(r: &Value, coordinator: bool) -> Option<u64> {
    r["processes"]
        .as_array()?
        .iter()
        .filter(|p| (p["name"] == "coordinator") == coordinator)
        .filter_map(|p| p["peak_rss_kb"].as_u64())
        .max()
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    format!("{cores} cores, {cpu}")
}

/// Runs the benchmark.
pub fn run(args: BenchArgs, quiet: bool) -> Result<ExitCode> {
    let out = &args.out;
    crate::common::prepare_output_dir(out)?;
    let say = |m: &str| {
        if !quiet {
            eprintln!("bench: {m}");
        }
    };
    if args.multi_host_only {
        let m = multi_host::run(out, &say)?;
        write_output(out, "multi_host.json", &serde_json::to_string_pretty(&m)?)?;
        if !quiet {
            print!("{}", multi_host::markdown(&m));
        }
        return Ok(ExitCode::SUCCESS);
    }
    // The two transports alternate, ROUND_RUNS runs each, and every round of a
    // transport's runs is pooled: the machine's load drifts over seconds, and back-to-back
    // single runs measured overhead ratios of +0.25 and -0.29 on the same build.
    let (mut ipc, mut inproc) = (Vec::new(), Vec::new());
    for k in 1..=ROUND_RUNS {
        say(&format!(
            "dual-arm rounds (anderson: one exchange per iteration), iceoryx2, run {k} of {ROUND_RUNS}"
        ));
        ipc.push(launch_run(
            out,
            &format!("rounds-iceoryx2-{k}"),
            &["dual-arm", "--method", "anderson"],
        )?);
        say(&format!("the same in-process, run {k} of {ROUND_RUNS}"));
        inproc.push(launch_run(
            out,
            &format!("rounds-in-process-{k}"),
            &[
                "dual-arm",
                "--method",
                "anderson",
                "--transport",
                "in-process",
            ],
        )?);
    }
    let pooled = |runs: &[Value], key: &str| -> Vec<f64> {
        runs.iter().flat_map(|r| column(r, key)).collect()
    };
    // The same processes, message sizes and coordinator update (anderson) as the
    // measured rounds; only the local computation is trivial (the nodes answer zeros at
    // once; the start comes from the coordinator's coupled sweep, since exchanges with
    // such nodes settle at once at a fixed point).
    say("the floor: the same rounds with nodes that answer at once");
    let floor = launch_run(
        out,
        "rounds-floor",
        &[
            "dual-arm",
            "--method",
            "anderson",
            "--max-iterations",
            "200",
            "--tolerance",
            "1e-300",
            "--trivial-nodes",
            "--coupled-start",
        ],
    )?;
    // The default run five times: a single run of ~0.1 s catches the machine's stalls
    // (80-250 ms pauses were seen in about one run in four, in-process as well).
    let mut defaults = Vec::new();
    for k in 1..=DEFAULT_RUNS {
        say(&format!(
            "dual-arm with the default method as processes, run {k} of {DEFAULT_RUNS}"
        ));
        defaults.push(launch_run(
            out,
            &format!("dual-arm-default-{k}"),
            &["dual-arm"],
        )?);
    }
    let seconds_of = |r: &Value| r["coordination_seconds"].as_f64().unwrap_or(f64::NAN);
    let error_seconds_of = |r: &Value| r["error_met_seconds"].as_f64().unwrap_or(f64::NAN);
    let all_seconds: Vec<f64> = defaults.iter().map(seconds_of).collect();
    let all_error_seconds: Vec<f64> = defaults.iter().map(error_seconds_of).collect();
    // The figures of the run whose coordination time is the median.
    let mut order: Vec<usize> = (0..defaults.len()).collect();
    order.sort_by(|a, b| all_seconds[*a].total_cmp(&all_seconds[*b]));
    let default = &defaults[order[order.len() / 2]];
    let error_split = &default["error_met_split"];
    let split_seconds = |key: &str| error_split[key].as_f64().unwrap_or(f64::NAN);
    let error_rounds = error_split["rounds"].as_u64().unwrap_or(0);
    let (im, ip) = (
        quantile(pooled(&ipc, "seconds"), 0.5),
        quantile(pooled(&ipc, "seconds"), 0.9),
    );
    let (pm, pp) = (
        quantile(pooled(&inproc, "seconds"), 0.5),
        quantile(pooled(&inproc, "seconds"), 0.9),
    );
    let compute = quantile(pooled(&ipc, "slowest_local_seconds"), 0.5);
    let fm = quantile(column(&floor, "seconds"), 0.5);
    // An anderson iteration is one round trip: `round_seconds` is the exchange alone.
    let (ie, pe) = (
        quantile(pooled(&ipc, "round_seconds"), 0.5),
        quantile(pooled(&inproc, "round_seconds"), 0.5),
    );
    let fe = quantile(column(&floor, "round_seconds"), 0.5);
    // The non-compute part of each iceoryx2 iteration and exchange, paired with that
    // iteration's slowest local solve (medians of the differences: the difference of two
    // medians of different samples can even come out negative).
    let paired_in = |runs: &[Value], key: &str| -> f64 {
        let v: Vec<f64> = runs
            .iter()
            .flat_map(|r| {
                let (t, c) = (column(r, key), column(r, "slowest_local_seconds"));
                t.into_iter().zip(c).map(|(a, b)| a - b).collect::<Vec<_>>()
            })
            .collect();
        quantile(v, 0.5)
    };
    let (non_compute, exchange_non_compute) =
        (paired_in(&ipc, "seconds"), paired_in(&ipc, "round_seconds"));
    let in_process_exchange_non_compute = paired_in(&inproc, "round_seconds");
    let in_process_compute = quantile(pooled(&inproc, "slowest_local_seconds"), 0.5);
    let round_cost = RoundCost {
        iceoryx2_median: im,
        iceoryx2_p90: ip,
        in_process_median: pm,
        in_process_p90: pp,
        local_compute_median: compute,
        floor_median: fm,
        overhead_ratio: (im - pm) / im,
        floor_ratio: non_compute / fm,
        iceoryx2_exchange_median: ie,
        in_process_exchange_median: pe,
        floor_exchange_median: fe,
        exchange_overhead_ratio: (ie - pe) / ie,
        exchange_floor_ratio: exchange_non_compute / fe,
        exchange_non_compute_median: exchange_non_compute,
        in_process_exchange_non_compute_median: in_process_exchange_non_compute,
        in_process_compute_median: in_process_compute,
        transport_overhead_ratio: (exchange_non_compute - in_process_exchange_non_compute) / im,
        // The coordination's wall time, the start exchanges included.
        default_seconds: quantile(all_seconds.clone(), 0.5),
        default_seconds_min: quantile(all_seconds.clone(), 0.0),
        default_seconds_max: quantile(all_seconds, 1.0),
        default_seconds_to_error: quantile(all_error_seconds.clone(), 0.5),
        default_seconds_to_error_min: quantile(all_error_seconds, 0.0),
        default_iterations: default["iterations"].as_u64().unwrap_or(0),
        default_rounds: default["rounds"].as_u64().unwrap_or(0),
        default_median_round_seconds: default["round_times"]["all"]["median_seconds"]
            .as_f64()
            .unwrap_or(f64::NAN),
        default_relative_gap: default["relative_gap"].as_f64().unwrap_or(f64::NAN),
        default_error_rounds: error_rounds,
        default_error_round_seconds: split_seconds("round_seconds"),
        default_error_local_seconds: split_seconds("local_seconds"),
        default_error_local_cpu_seconds: split_seconds("local_cpu_seconds"),
        default_error_coordinator_seconds: split_seconds("coordinator_seconds"),
        default_error_floor_seconds: error_rounds as f64 * fe,
    };
    let sizes: &[usize] = if args.quick {
        &[2, 4, 8]
    } else {
        &[2, 4, 8, 16, 32, 64]
    };
    let mut scaling = Vec::new();
    for &n in sizes {
        let name = format!("ring-{n}");
        say(&format!("{name} as {} processes", n + 2));
        let r = launch_run(out, &name, &[&name])?;
        let seconds = r["coordination_seconds"].as_f64().unwrap_or(f64::NAN);
        let central_seconds = r["centralized"]["seconds"].as_f64().unwrap_or(f64::NAN);
        scaling.push(Scaling {
            scenario: name,
            converged: r["converged"].as_bool().unwrap_or(false),
            iterations: r["iterations"].as_u64().unwrap_or(0),
            rounds: r["rounds"].as_u64().unwrap_or(0),
            seconds,
            median_iteration_seconds: quantile(column(&r, "seconds"), 0.5),
            median_round_seconds: r["round_times"]["all"]["median_seconds"]
                .as_f64()
                .unwrap_or(f64::NAN),
            critical_path_seconds: ["local_cpu_seconds", "coordinator_seconds"]
                .iter()
                .map(|k| r["time_split"][k].as_f64().unwrap_or(f64::NAN))
                .sum(),
            coordinator_peak_rss_kb: peak(&r, true),
            node_peak_rss_kb: peak(&r, false),
            centralized_seconds: central_seconds,
            centralized_cost: r["centralized_cost"].as_f64().unwrap_or(f64::NAN),
            cost: r["cost"].as_f64().unwrap_or(f64::NAN),
            relative_gap: r["relative_gap"].as_f64().unwrap_or(f64::NAN),
            time_ratio: seconds / central_seconds,
        });
    }
    let mpc = mpc::run(out, args.quick, &say)?;
    let multi_host = multi_host::run(out, &say)?;
    let bench = Bench {
        machine: machine(),
        quick: args.quick,
        round_cost,
        scaling,
        mpc,
        multi_host,
    };
    let md = markdown(&bench);
    write_output(out, "bench.json", &serde_json::to_string_pretty(&bench)?)?;
    let path = write_output(out, "bench.md", &md)?;
    if !quiet {
        print!("{md}");
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs of the default method on `dual-arm` as processes.
const DEFAULT_RUNS: usize = 5;

/// Alternating runs of each transport whose rounds are pooled for the round cost (three
/// runs each gave overhead ratios of 0.013, 0.054 and 0.090 in three bench runs of one
/// build; six average over more of the drift, for a few seconds more).
const ROUND_RUNS: usize = 6;

fn kb(v: Option<u64>) -> String {
    v.map(|k| format!("{:.1} MB", k as f64 / 1024.0))
        .unwrap_or_else(|| "-".into())
}

fn markdown(b: &Bench) -> String {
    let r = &b.round_cost;
    let ms = |s: f64| format!("{:.3} ms", s * 1e3);
    let mut s = format!(
        "Machine: {}\n\n| dual-arm round | median | p90 |\n|---|---|---|\n| iceoryx2 (4 processes) | {} | {} |\n| in-process (threads) | {} | {} |\n| slowest local solve of a round | {} | |\n| floor (nodes answer at once) | {} | |\n\noverhead_ratio = {:.3}, floor_ratio = {:.2} (per round: the exchange and the coordinator's update after it).\n\nThe exchange alone (median round trip of an iteration): iceoryx2 {}, in-process {}, floor {}; exchange overhead_ratio = {:.3}, exchange floor_ratio = {:.2}. Paired per iteration, the exchange less its slowest local solve: iceoryx2 {}, in-process {}; the slowest local solve itself: iceoryx2 {}, in-process {}; transport_overhead_ratio = {:.3} (what iceoryx2 adds over threads, per round).\n\nDefault method on dual-arm as processes, {} runs: {} of coordination at the median ({} .. {}), {} to NSSE <= 1e-12, the error test alone (fastest {}); the median run: {} iterations, {} rounds (median {}), relative J gap {:.1e}. Its time to NSSE <= 1e-12: {} round trips, {} (of which the slowest subsystem's computation, summed over the rounds, {}; its CPU time {}), and {} of the coordinator's own work; the same round trips at the floor exchange: {}.\n\n",
        b.machine,
        ms(r.iceoryx2_median),
        ms(r.iceoryx2_p90),
        ms(r.in_process_median),
        ms(r.in_process_p90),
        ms(r.local_compute_median),
        ms(r.floor_median),
        r.overhead_ratio,
        r.floor_ratio,
        ms(r.iceoryx2_exchange_median),
        ms(r.in_process_exchange_median),
        ms(r.floor_exchange_median),
        r.exchange_overhead_ratio,
        r.exchange_floor_ratio,
        ms(r.exchange_non_compute_median),
        ms(r.in_process_exchange_non_compute_median),
        ms(r.local_compute_median),
        ms(r.in_process_compute_median),
        r.transport_overhead_ratio,
        DEFAULT_RUNS,
        ms(r.default_seconds),
        ms(r.default_seconds_min),
        ms(r.default_seconds_max),
        ms(r.default_seconds_to_error),
        ms(r.default_seconds_to_error_min),
        r.default_iterations,
        r.default_rounds,
        ms(r.default_median_round_seconds),
        r.default_relative_gap,
        r.default_error_rounds,
        ms(r.default_error_round_seconds),
        ms(r.default_error_local_seconds),
        ms(r.default_error_local_cpu_seconds),
        ms(r.default_error_coordinator_seconds),
        ms(r.default_error_floor_seconds)
    );
    s.push_str("| scenario | converged | iterations | rounds | coordination (s) | median iteration (s) | median round (ms) | critical path (s) | coordinator peak | node peak | centralised (s) | centralised J | hierarchical J | relative gap | time ratio |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for x in &b.scaling {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {:.3} | {:.4} | {:.2} | {:.3} | {} | {} | {:.3} | {:.6} | {:.6} | {:.1e} | {:.2} |\n",
            x.scenario,
            x.converged,
            x.iterations,
            x.rounds,
            x.seconds,
            x.median_iteration_seconds,
            x.median_round_seconds * 1e3,
            x.critical_path_seconds,
            kb(x.coordinator_peak_rss_kb),
            kb(x.node_peak_rss_kb),
            x.centralized_seconds,
            x.centralized_cost,
            x.cost,
            x.relative_gap,
            x.time_ratio
        ));
    }
    s.push('\n');
    s.push_str(&mpc::markdown(&b.mpc));
    s.push_str(&multi_host::markdown(&b.multi_host));
    s
}
