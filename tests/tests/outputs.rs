//! What a person gets from a run: the files beside `result.json` (CSV, SVG, PNG), the
//! closing summary, the progress lines, `--quiet`, and `launch compare`. Most runs are
//! in-process (fast); one goes over iceoryx2 as separate processes.

mod util;

use std::io::Read;
use std::path::Path;
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use util::{bin, logged_run, temp_dir};

const LONG: Duration = Duration::from_secs(120);
const FIGURES: [&str; 4] = ["angles", "torques", "convergence", "load"];

/// What a finished `launch` printed, stdout and stderr apart.
#[derive(Debug)]
struct Output {
    status: ExitStatus,
    stdout: String,
    stderr: String,
}

/// Runs `launch args` to its end, killed at `timeout` (a test failure).
fn launch(args: &[&str], envs: &[(&str, &str)], timeout: Duration) -> Output {
    let mut c = Command::new(bin("launch"));
    c.args(args)
        .env_remove("RUST_LOG")
        .envs(envs.iter().copied())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = c.spawn().expect("spawn launch");
    let drain = |mut pipe: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = pipe.read_to_string(&mut s);
            s
        })
    };
    let out = drain(Box::new(child.stdout.take().expect("stdout")));
    let err = drain(Box::new(child.stderr.take().expect("stderr")));
    let deadline = Instant::now() + timeout;
    let status = loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            break s;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("launch {args:?} still running after {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    // The pipes close when the child (and any grandchild holding them) exits.
    Output {
        status,
        stdout: out.join().expect("stdout reader"),
        stderr: err.join().expect("stderr reader"),
    }
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()))
}

/// Parses a CSV file (no quoting in ours): header and rows, every row as wide as the
/// header.
fn csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = read(path);
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap_or_else(|| panic!("{} is empty", path.display()))
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(
            r.len(),
            header.len(),
            "{} row {} has {} cells, the header {}",
            path.display(),
            i + 1,
            r.len(),
            header.len()
        );
    }
    (header, rows)
}

fn column(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
}

fn num(cell: &str) -> f64 {
    cell.parse()
        .unwrap_or_else(|e| panic!("cell {cell:?} is not a number: {e}"))
}

fn check_svg(path: &Path) {
    let text = read(path);
    let doc = roxmltree::Document::parse(&text)
        .unwrap_or_else(|e| panic!("{} is not XML: {e}", path.display()));
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg", "{}", path.display());
    assert_eq!(root.attribute("width"), Some("800"), "{}", path.display());
    assert!(
        root.descendants().any(|n| n.has_tag_name("text")),
        "{} has labels",
        path.display()
    );
}

fn check_png(path: &Path) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{} does not decode: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .unwrap_or_else(|e| panic!("{} does not decode: {e}", path.display()));
    assert_eq!(info.width, 800, "{}", path.display());
    assert!(info.height >= 400, "{}", path.display());
    // Not blank: some pixels are far from white.
    let dark = buf
        .chunks(info.line_size / info.width as usize)
        .filter(|p| p.iter().take(3).any(|&c| c < 128))
        .count();
    assert!(
        dark > 1000,
        "{} looks blank ({dark} dark pixels)",
        path.display()
    );
}

/// The picture of the robot in `dir`: `motion.svg` parses, with six instants, each with
/// one group per answer (`labels`, in order) holding one group per arm (links through
/// base, elbow and end effector, a spring, two joints) and the load; `motion.png` decodes;
/// `motion.html` holds its drawing and script inline and refers to nothing outside itself.
fn check_motion(dir: &Path, labels: &[&str], arms: usize) {
    let path = dir.join("motion.svg");
    check_svg(&path);
    let text = read(&path);
    let doc = roxmltree::Document::parse(&text).expect("motion.svg is XML");
    let group =
        |n: &roxmltree::Node, c: &str| n.has_tag_name("g") && n.attribute("class") == Some(c);
    let panels: Vec<_> = doc.descendants().filter(|n| group(n, "panel")).collect();
    assert_eq!(panels.len(), 6, "six instants");
    for panel in &panels {
        let answers: Vec<_> = panel.children().filter(|n| group(n, "answer")).collect();
        let got: Vec<_> = answers
            .iter()
            .map(|a| a.attribute("data-label").unwrap_or(""))
            .collect();
        assert_eq!(
            got,
            labels,
            "the answers drawn at t = {:?}",
            panel.attribute("data-time")
        );
        for a in &answers {
            let drawn: Vec<_> = a.children().filter(|n| group(n, "arm")).collect();
            assert_eq!(
                drawn.len(),
                arms,
                "{:?}: one group per arm",
                a.attribute("data-label")
            );
            for arm in drawn {
                let has = |class: &str| {
                    arm.children()
                        .filter(|n| n.attribute("class") == Some(class))
                        .count()
                };
                assert_eq!(
                    (has("links"), has("spring"), has("elbow"), has("hand")),
                    (1, 1, 1, 1)
                );
                let links = arm
                    .children()
                    .find(|n| n.attribute("class") == Some("links"))
                    .expect("links");
                assert_eq!(
                    links.attribute("points").map(|p| p.split(' ').count()),
                    Some(3)
                );
            }
            assert_eq!(
                a.children()
                    .filter(|n| n.attribute("class") == Some("load"))
                    .count(),
                1
            );
        }
    }
    check_png(&dir.join("motion.png"));
    let html = read(&dir.join("motion.html"));
    for needle in ["http://", "https://", "src=", "<link", "url(", "@import"] {
        assert!(
            !html.contains(needle),
            "motion.html refers outside itself: {needle:?}"
        );
    }
    assert!(html.contains("<svg id=\"motion\"") && html.contains("<script>"));
    assert_eq!(
        html.matches("class=\"arm\"").count(),
        arms * (labels.len() + 1),
        "every answer's arms and the pose at t = 0"
    );
}

/// Every output of a hierarchical run in `dir` exists and parses, and agrees with
/// `result.json`.
fn check_outputs(dir: &Path) -> Value {
    let r = util::result(dir);
    for f in FIGURES {
        check_svg(&dir.join(format!("{f}.svg")));
        check_png(&dir.join(format!("{f}.png")));
    }
    let arms = r["arm_angles"].as_array().expect("arm_angles").len();
    let method = format!("hierarchical ({})", r["method"].as_str().expect("method"));
    check_motion(dir, &[&method, "centralised"], arms);
    let grid = r["object_positions"].as_array().expect("positions").len();
    let nf = r["motor_torques"][0]
        .as_array()
        .expect("motor torques")
        .len();
    assert_eq!(grid, nf + 1, "grid j = 0 .. Nf");
    for name in ["trajectory.csv", "centralized_trajectory.csv"] {
        let (header, rows) = csv(&dir.join(name));
        assert_eq!(rows.len(), nf + 1, "{name}: one row per grid point");
        assert_eq!(header.len(), 1 + 8 * arms + 6, "{name}: columns {header:?}");
        assert_eq!(header[0], "time_s");
        // The last grid point has no torque.
        let tau = column(&header, "arm1_motor_tau1_Nm");
        assert!(rows[nf][tau].is_empty() && !rows[nf - 1][tau].is_empty());
    }
    // The recomputed trajectory is the run's.
    let (header, rows) = csv(&dir.join("trajectory.csv"));
    for a in 0..arms {
        for k in 0..2 {
            let c = column(&header, &format!("arm{}_q{}_rad", a + 1, k + 1));
            let m = column(&header, &format!("arm{}_motor_tau{}_Nm", a + 1, k + 1));
            for j in [0, nf / 2, nf] {
                let q = r["arm_angles"][a][j][k].as_f64().expect("angle");
                assert!((num(&rows[j][c]) - q).abs() <= 1e-12 * (1.0 + q.abs()));
            }
            let t = r["motor_torques"][a][nf - 1][k].as_f64().expect("torque");
            assert!((num(&rows[nf - 1][m]) - t).abs() <= 1e-12 * (1.0 + t.abs()));
        }
    }
    let x = column(&header, "object_y_m");
    let y = r["object_positions"][nf][1].as_f64().expect("y");
    assert!((num(&rows[nf][x]) - y).abs() <= 1e-12);
    // history.csv: one row per iteration, equal to result.json's history.
    let (header, rows) = csv(&dir.join("history.csv"));
    let history = r["history"].as_array().expect("history");
    assert_eq!(rows.len(), history.len());
    let (z, cost) = (column(&header, "nsse_z"), column(&header, "cost"));
    // serde_json's default float parser may be one ulp off the shortest text.
    let same = |a: f64, b: f64| (a - b).abs() <= 4.0 * f64::EPSILON * a.abs().max(b.abs());
    let elapsed = column(&header, "elapsed_seconds");
    let mut last = 0.0;
    for (row, h) in rows.iter().zip(history) {
        assert!(same(num(&row[z]), h["nsse_z"].as_f64().expect("nsse_z")));
        assert!(same(num(&row[cost]), h["cost"].as_f64().expect("cost")));
        // The time since the start grows from row to row and stays within the run's.
        let t = num(&row[elapsed]);
        assert!(same(t, h["elapsed_seconds"].as_f64().expect("elapsed")));
        assert!(t >= last, "elapsed_seconds {t} after {last}");
        last = t;
    }
    assert!(
        last <= r["coordination_seconds"]
            .as_f64()
            .expect("coordination_seconds")
    );
    // The iterations' round trips are every round but the start's (simulate) ones.
    let rounds: f64 = history
        .iter()
        .map(|h| h["round_seconds"].as_f64().expect("round_seconds"))
        .sum();
    let total = |kind: &str| {
        r["round_times"][kind]["total_seconds"]
            .as_f64()
            .unwrap_or(0.0)
    };
    assert!(
        (rounds - (total("all") - total("simulate"))).abs() <= 1e-9,
        "round_seconds sum {rounds} against {} - {}",
        total("all"),
        total("simulate")
    );
    // error_met_seconds: when the first iteration's NSSE figures met the tolerance.
    let met = history
        .iter()
        .find(|h| {
            h["nsse_z"].as_f64().is_some_and(|v| v <= 1e-12)
                && h["nsse_beta"].as_f64().is_none_or(|v| v <= 1e-12)
        })
        .and_then(|h| h["elapsed_seconds"].as_f64());
    assert_eq!(r["error_met_seconds"].as_f64(), met);
    // The split of the coordination's wall time: round trips, within them every round's
    // slowest subsystem's computation (timed by the node, tangent rounds too), and the
    // coordinator's own work.
    let split = &r["time_split"];
    let f = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    // Sums of the same terms in other orders.
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs());
    assert_eq!(split["rounds"].as_u64(), r["rounds"].as_u64());
    assert!(close(f(split, "round_seconds"), total("all")));
    assert!(f(split, "local_seconds") > 0.0 && f(split, "local_seconds") < total("all"));
    // The subsystems' CPU time of the same computations (the node's thread clock).
    assert!(
        f(split, "local_cpu_seconds") > 0.0
            && f(split, "local_cpu_seconds") <= 1.05 * f(split, "local_seconds") + 2e-3
    );
    assert!(
        (f(split, "round_seconds") + f(split, "coordinator_seconds")
            - r["coordination_seconds"]
                .as_f64()
                .expect("coordination_seconds"))
        .abs()
            <= 1e-9
    );
    let local = |kind: &str| {
        r["round_times"][kind]["local_total_seconds"]
            .as_f64()
            .unwrap_or(0.0)
    };
    assert!(local("solve") > 0.0);
    if r["round_times"]["tangent"].is_object() {
        assert!(
            local("tangent") > 0.0,
            "tangent rounds timed by the subsystems"
        );
    }
    assert!(close(local("all"), f(split, "local_seconds")));
    match met {
        Some(t) => assert!(f(&r["error_met_split"], "round_seconds") < t),
        None => assert!(r["error_met_split"].is_null()),
    }
    r
}

/// The value after `label` on the summary line that starts with it.
fn summary_field<'a>(stdout: &'a str, label: &str) -> &'a str {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix(label))
        .unwrap_or_else(|| panic!("no summary line {label:?} in\n{stdout}"))
        .trim()
}

fn first_number(text: &str) -> f64 {
    let token = text.split_whitespace().next().expect("a number");
    num(token.trim_end_matches([',', ')']))
}

/// The summary on stdout says what result.json says, to the digits it prints.
fn check_summary(stdout: &str, r: &Value, dir: &Path) {
    assert_eq!(summary_field(stdout, "scenario"), r["scenario"]);
    assert_eq!(summary_field(stdout, "method"), r["method"]);
    let status = summary_field(stdout, "status");
    let expected = format!(
        "{} after {} iterations ({} rounds): {}",
        r["status"].as_str().expect("status"),
        r["iterations"],
        r["rounds"],
        r["reason"].as_str().expect("reason")
    );
    assert_eq!(status, expected);
    let close = |printed: f64, actual: f64, digits: f64| {
        assert!(
            (printed - actual).abs() <= 0.51 * 10f64.powf(-digits) * actual.abs().max(1.0),
            "summary {printed} vs result.json {actual}"
        );
    };
    let j = r["cost"].as_f64().expect("cost");
    close(
        first_number(summary_field(stdout, "J hierarchical")),
        j,
        12.0,
    );
    let central = summary_field(stdout, "J centralised");
    close(
        first_number(central),
        r["centralized_cost"].as_f64().expect("centralised cost"),
        12.0,
    );
    let gap = first_number(central.split("relative gap").nth(1).expect("gap"));
    let actual_gap = r["relative_gap"].as_f64().expect("gap");
    assert!((gap - actual_gap).abs() <= 5e-4 * actual_gap.abs() + 1e-300);
    let dtau = first_number(summary_field(stdout, "max |dtau|"));
    let actual = r["max_torque_difference"].as_f64().expect("dtau");
    assert!((dtau - actual).abs() <= 5e-4 * actual.abs() + 1e-300);
    let wall = first_number(summary_field(stdout, "wall time"));
    close(wall, r["wall_seconds"].as_f64().expect("wall"), 3.0);
    // Where the files are, every one named.
    let wrote = summary_field(stdout, "wrote");
    assert_eq!(Path::new(wrote.trim_end_matches('/')), dir);
    for f in [
        "result.json",
        "trajectory.csv",
        "history.csv",
        "motion.svg",
        "motion.png",
        "motion.html",
    ]
    .into_iter()
    .map(String::from)
    .chain(
        FIGURES
            .iter()
            .flat_map(|f| [format!("{f}.svg"), format!("{f}.png")]),
    ) {
        assert!(stdout.contains(&f), "summary names {f}:\n{stdout}");
    }
}

/// The progress lines on stderr: one per iteration, with the history's figures.
fn progress_lines(stderr: &str) -> Vec<&str> {
    stderr
        .lines()
        .filter(|l| l.starts_with("iteration ") && l.contains("NSSE_z"))
        .collect()
}

fn check_progress(stderr: &str, r: &Value) {
    let lines = progress_lines(stderr);
    let history = r["history"].as_array().expect("history");
    assert_eq!(
        lines.len(),
        history.len(),
        "one progress line per iteration:\n{stderr}"
    );
    for (line, h) in lines.iter().zip(history) {
        let it = first_number(line.trim_start_matches("iteration "));
        assert_eq!(it, h["iteration"].as_f64().expect("iteration"));
        let cost = first_number(line.split(" J ").nth(1).expect("J"));
        let actual = h["cost"].as_f64().expect("cost");
        assert!((cost - actual).abs() <= 1e-8 * actual.abs());
    }
}

#[test]
fn in_process_run_writes_every_output_and_its_summary_matches() {
    let dir = temp_dir("outputs-inproc");
    let out = dir.to_str().expect("utf-8 path");
    let o = launch(
        &["run", "dual-arm", "--transport", "in-process", "--out", out],
        &[],
        LONG,
    );
    assert!(o.status.success(), "launch failed: {o:?}");
    let r = check_outputs(&dir);
    check_summary(&o.stdout, &r, &dir);
    // Not a terminal: no progress lines by default.
    assert!(progress_lines(&o.stderr).is_empty(), "{}", o.stderr);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn progress_prints_one_line_per_iteration() {
    let dir = temp_dir("outputs-progress");
    let out = dir.to_str().expect("utf-8 path");
    let o = launch(
        &[
            "run",
            "--method",
            "anderson",
            "--transport",
            "in-process",
            "--progress",
            "always",
            "--out",
            out,
        ],
        &[],
        LONG,
    );
    assert!(o.status.success(), "launch failed: {o:?}");
    let r = util::result(&dir);
    check_progress(&o.stderr, &r);
    assert!(
        progress_lines(&o.stdout).is_empty(),
        "progress stays off stdout"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn quiet_prints_nothing_and_still_writes_the_files() {
    let dir = temp_dir("outputs-quiet");
    let out = dir.to_str().expect("utf-8 path");
    let o = launch(
        &[
            "run",
            "--transport",
            "in-process",
            "--progress",
            "always",
            "--quiet",
            "--out",
            out,
        ],
        &[],
        LONG,
    );
    assert!(o.status.success(), "launch failed: {o:?}");
    assert_eq!(o.stdout, "", "--quiet prints nothing on stdout");
    assert_eq!(o.stderr, "", "--quiet prints nothing on stderr");
    check_outputs(&dir);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn iceoryx2_run_writes_every_output_with_progress() {
    let dir = temp_dir("outputs-ipc");
    let out = dir.to_str().expect("utf-8 path");
    // RUST_LOG=info: launch logs the run id (for the cleanup below) and the
    // coordinator's iteration lines reach launch both as log lines and as progress.
    let o = launch(
        &["run", "dual-arm", "--progress", "always", "--out", out],
        &[("RUST_LOG", "info")],
        LONG,
    );
    let run = logged_run(&o.stderr);
    if let Some(run) = &run {
        let _ = protocol::ipc::remove_run_leftovers(run);
    }
    assert!(o.status.success(), "launch failed: {o:?}");
    let r = check_outputs(&dir);
    check_summary(&o.stdout, &r, &dir);
    check_progress(&o.stderr, &r);
    assert_eq!(
        r["processes"].as_array().map(Vec::len),
        Some(4),
        "ran as processes"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn centralized_writes_its_trajectory_and_figures() {
    let dir = temp_dir("outputs-central");
    let out = dir.to_str().expect("utf-8 path");
    let o = launch(&["centralized", "dual-arm", "--out", out], &[], LONG);
    assert!(o.status.success(), "launch failed: {o:?}");
    let r = util::result(&dir);
    let nf = r["motor_torques"][0].as_array().expect("torques").len();
    let (_, rows) = csv(&dir.join("trajectory.csv"));
    assert_eq!(rows.len(), nf + 1);
    for f in ["angles", "torques", "load"] {
        check_svg(&dir.join(format!("{f}.svg")));
        check_png(&dir.join(format!("{f}.png")));
    }
    check_motion(&dir, &["centralised"], 2);
    // No coordination: no history, no convergence figure.
    assert!(!dir.join("convergence.png").exists());
    assert!(!dir.join("history.csv").exists());
    assert!(o.stdout.contains("trajectory.csv"), "{}", o.stdout);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn compare_lists_every_method() {
    let dir = temp_dir("outputs-compare");
    let out = dir.to_str().expect("utf-8 path");
    // A small budget keeps the slow baselines (paper, relaxation) short.
    let o = launch(
        &[
            "compare",
            "dual-arm",
            "--max-iterations",
            "20",
            "--out",
            out,
        ],
        &[],
        LONG,
    );
    assert!(o.status.success(), "launch compare failed: {o:?}");
    let methods = [
        "centralized",
        "anderson",
        "newton-krylov",
        "newton-krylov --no-continuation",
        "relaxation",
        "newton",
        "gradient",
        "paper",
        "paper --omega 1",
    ];
    let json: Value = serde_json::from_str(&read(&dir.join("compare.json"))).expect("JSON");
    let rows = json.as_array().expect("rows");
    let listed: Vec<&str> = rows
        .iter()
        .map(|r| r["method"].as_str().expect("method"))
        .collect();
    assert_eq!(listed, methods, "compare.json rows");
    let md = read(&dir.join("compare.md"));
    for text in [&md, &o.stdout] {
        for m in methods {
            assert!(
                text.lines()
                    .any(|l| l.starts_with("| dual-arm | ") && l.contains(&format!("| {m} |"))),
                "{m} missing from\n{text}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
