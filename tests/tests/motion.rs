//! `motion.html` in a real browser: headless Chromium (Debian's `chromium` package) loads
//! the page a run wrote and dumps its DOM, once as loaded and once after playing
//! (`motion.html#play` presses the page's own play button; Chromium's virtual time runs
//! the animation for a fixed budget). The drawing has one group per arm per answer, and
//! playing moves the time, the frame and every arm.
//!
//! Without Chromium the tests print `SKIPPED` and pass, unless `ARMADA_REQUIRE_ALL=1`.

mod util;

use std::io::Read;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use armada_tests::{find_program, prerequisite};
use util::{bin, Fixture};

const LONG: Duration = Duration::from_secs(180);
/// Chromium's virtual time for the played page: 3 s at the page's default speed of
/// 0.25 shows `t` = 0.75 s of the 1 s horizon.
const PLAY_MS: u32 = 3000;

fn chromium() -> Option<PathBuf> {
    let found = find_program(&["chromium", "chromium-browser"], &["/usr/bin/chromium"]);
    prerequisite(
        "Chromium (for the browser test of motion.html)",
        found.is_some(),
        "apt-get install -y --no-install-recommends chromium",
    )
    .then(|| found.expect("found"))
}

/// `launch args --out out --quiet`, to its end.
fn solve(fx: &mut Fixture, args: &[&str], out: &Path) {
    let mut c = Command::new(bin("launch"));
    c.args(args).arg("--out").arg(out).arg("--quiet");
    let i = fx.spawn("launch", c);
    let status = fx
        .proc(i)
        .wait_timeout(LONG)
        .unwrap_or_else(|| panic!("launch {args:?} still running after {LONG:?}"));
    assert!(status.success(), "launch {args:?}: {status}");
}

/// A headless Chromium in its own process group, killed (the whole group) on drop.
struct Browser {
    child: Child,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-KILL", "--", &format!("-{}", self.child.id())])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The DOM of `page` (with `#fragment` if not empty) after `budget_ms` of virtual time,
/// as Chromium serialises it. A fresh profile in `profile`; no network.
fn dump_dom(
    chromium: &Path,
    page: &Path,
    fragment: &str,
    budget_ms: u32,
    profile: &Path,
) -> String {
    let mut url = format!("file://{}", page.display());
    if !fragment.is_empty() {
        url = format!("{url}#{fragment}");
    }
    let mut c = Command::new(chromium);
    c.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-extensions",
    ])
    .arg(format!("--user-data-dir={}", profile.display()))
    .arg(format!("--virtual-time-budget={budget_ms}"))
    .arg("--dump-dom")
    .arg(&url)
    .stdin(Stdio::null())
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    c.process_group(0);
    let mut browser = Browser {
        child: c.spawn().expect("spawn chromium"),
    };
    let drain = |mut pipe: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = pipe.read_to_string(&mut s);
            s
        })
    };
    let out = drain(Box::new(browser.child.stdout.take().expect("stdout")));
    let err = drain(Box::new(browser.child.stderr.take().expect("stderr")));
    let deadline = Instant::now() + Duration::from_secs(90);
    let status = loop {
        if let Some(s) = browser.child.try_wait().expect("try_wait") {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "chromium still running after 90 s on {url}"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    // Its helper processes hold the pipes open until they end with the group.
    drop(browser);
    let (dom, log) = (
        out.join().expect("stdout reader"),
        err.join().expect("stderr reader"),
    );
    assert!(status.success(), "chromium on {url}: {status}\n{log}");
    assert!(!dom.is_empty(), "chromium dumped nothing for {url}\n{log}");
    dom
}

/// What the page shows: its frame, time, the time text and, per answer, the points of
/// every arm's links (base, elbow, end effector).
#[derive(Debug)]
struct Drawn {
    frame: u64,
    time: f64,
    clock: String,
    playing: Option<String>,
    answers: Vec<(String, Vec<String>)>,
}

fn drawn(dom: &str) -> Drawn {
    let start = dom
        .find("<svg id=\"motion\"")
        .unwrap_or_else(|| panic!("no drawing in\n{dom}"));
    let end = start + dom[start..].find("</svg>").expect("the drawing's end") + "</svg>".len();
    let doc = roxmltree::Document::parse(&dom[start..end])
        .unwrap_or_else(|e| panic!("the drawing is not XML: {e}\n{}", &dom[start..end]));
    let svg = doc.root_element();
    let class =
        |n: &roxmltree::Node, c: &str| n.has_tag_name("g") && n.attribute("class") == Some(c);
    let answers = svg
        .descendants()
        .filter(|n| class(n, "answer"))
        .map(|a| {
            let arms = a
                .children()
                .filter(|n| class(n, "arm"))
                .map(|arm| {
                    arm.children()
                        .find(|n| n.attribute("class") == Some("links"))
                        .and_then(|l| l.attribute("points"))
                        .expect("an arm's links")
                        .to_string()
                })
                .collect();
            (a.attribute("data-label").expect("label").to_string(), arms)
        })
        .collect();
    let clock = dom
        .split_once("id=\"time\">")
        .and_then(|(_, rest)| rest.split_once('<'))
        .map(|(text, _)| text.to_string())
        .expect("the time text");
    Drawn {
        frame: svg
            .attribute("data-frame")
            .expect("data-frame")
            .parse()
            .expect("frame"),
        time: svg
            .attribute("data-time")
            .expect("data-time")
            .parse()
            .expect("time"),
        clock,
        playing: svg.attribute("data-playing").map(str::to_string),
        answers,
    }
}

/// Loads `dir/motion.html` as is and played; checks the answers (labels) and their arms,
/// and that playing advanced the time, the frame and every arm.
fn check_page(chromium: &Path, fx: &mut Fixture, dir: &Path, labels: &[&str], arms: usize) {
    let page = dir.join("motion.html");
    let still = drawn(&dump_dom(
        chromium,
        &page,
        "",
        500,
        &fx.temp_dir("chromium-still"),
    ));
    let played = drawn(&dump_dom(
        chromium,
        &page,
        "play",
        PLAY_MS,
        &fx.temp_dir("chromium-play"),
    ));
    for d in [&still, &played] {
        let got: Vec<&str> = d.answers.iter().map(|a| a.0.as_str()).collect();
        assert_eq!(got, labels, "the answers drawn");
        for (label, drawn_arms) in &d.answers {
            assert_eq!(drawn_arms.len(), arms, "{label}: arms drawn");
        }
    }
    assert_eq!(still.frame, 0, "{still:?}");
    assert_eq!(still.time, 0.0);
    assert_eq!(still.clock, "t = 0.000 s");
    assert_eq!(still.playing, None, "not playing without #play");
    assert!(played.frame > 0, "playing advanced the frame: {played:?}");
    assert_eq!(played.playing.as_deref(), Some("true"), "{played:?}");
    assert!(
        played.time > 0.2 && played.time <= 1.0,
        "after {PLAY_MS} ms of virtual time at speed 0.25: {played:?}"
    );
    assert_eq!(played.clock, format!("t = {:.3} s", played.time));
    for ((label, before), (_, after)) in still.answers.iter().zip(&played.answers) {
        for (a, (b, p)) in before.iter().zip(after).enumerate() {
            assert_ne!(b, p, "{label}: arm {} moved", a + 1);
            let base = |points: &str| points.split(' ').next().map(str::to_string);
            assert_eq!(base(b), base(p), "{label}: arm {}'s base stays", a + 1);
        }
    }
}

#[test]
fn dual_arm_page_draws_both_answers_and_plays_in_chromium() {
    let Some(chromium) = chromium() else { return };
    let mut fx = Fixture::new();
    let dir = fx.temp_dir("motion-dual");
    solve(
        &mut fx,
        &["run", "dual-arm", "--transport", "in-process"],
        &dir,
    );
    check_page(
        &chromium,
        &mut fx,
        &dir,
        &["hierarchical (newton-krylov)", "centralised"],
        2,
    );
}

#[test]
fn ring_4_centralised_page_draws_four_arms_and_plays_in_chromium() {
    let Some(chromium) = chromium() else { return };
    let mut fx = Fixture::new();
    let dir = fx.temp_dir("motion-ring4");
    solve(&mut fx, &["centralized", "ring-4"], &dir);
    check_page(&chromium, &mut fx, &dir, &["centralised"], 4);
}
