//! The replay viewer rendered by a real browser (issue 7): records a short
//! in-process episode, writes the viewer page, opens it in headless Chromium
//! and checks that the JS ran (AGV count and drawn-AGV marker in the DOM) and
//! that the screenshot shows the map with AGVs in their velocity-mode colors.
//!
//! Without Chromium the test skips with a message, except in CI (`CI` set),
//! where a missing browser is a failure.

use agv_sim::replay::{Replay, ReplaySink};
use agv_sim::runner::{Episode, EpisodeLimits};
use agv_sim::scenario;
use agv_sim::viewer::write_viewer;
use controller::dvc::Controller;
use controller::policy::GreedyGuidancePolicy;
use hr_model::map::spec::MapSpec;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const AGENTS: usize = 8;
/// Velocity-mode colors of the viewer (IDLE, MVX, MVV, MVZ, MXX, BRAKE).
const MODE_COLORS: [[u8; 3]; 6] = [
    [0x8c, 0x8c, 0x8c],
    [0x1f, 0x77, 0xb4],
    [0x2c, 0xa0, 0x2c],
    [0xff, 0x7f, 0x0e],
    [0x94, 0x67, 0xbd],
    [0xd6, 0x27, 0x28],
];
/// Guard against a hung browser (not a timing assertion).
const BROWSER_GUARD: Duration = Duration::from_secs(180);

fn work_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("hirad-viewer-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs a short random-world episode with a recorder attached.
fn record_episode(path: &Path) -> u64 {
    let spec: MapSpec = "random:16:0.1".parse().unwrap();
    let mut sc = scenario::build(&spec, None, AGENTS, 3, 0).unwrap();
    let ctl = Controller::builder(sc.map.clone(), AGENTS)
        .policy(Box::new(GreedyGuidancePolicy::new()))
        .build()
        .unwrap();
    let mut sink = ReplaySink::create_offline(path, &sc.map, AGENTS).unwrap();
    let one_shot = sc.workload.is_one_shot();
    let episode = Episode::new(ctl, &sc.starts, sc.workload.source(), one_shot).unwrap();
    let limits = EpisodeLimits {
        max_steps: 400,
        endurance_steps: 400,
    };
    let report = episode.with_recorder(&mut sink).run(limits).unwrap();
    let summary = sink.finish().unwrap();
    assert_eq!(
        summary.frames,
        report.steps + 1,
        "initial frame + one per step"
    );
    summary.frames
}

/// Runs headless Chromium on `url` with extra args; returns stdout.
fn run_browser(browser: &Path, profile: &Path, extra: &[String], url: &str) -> String {
    let mut cmd = Command::new(browser);
    cmd.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        "--window-size=1280,900",
        "--virtual-time-budget=5000",
    ])
    .arg(format!("--user-data-dir={}", profile.display()))
    .args(extra)
    .arg(url)
    .stdout(Stdio::piped())
    .stderr(Stdio::null());
    let child = cmd.spawn().expect("start chromium");
    let out = wait_guarded(child);
    assert!(out.status.success(), "chromium failed: {:?}", out.status);
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn wait_guarded(mut child: std::process::Child) -> std::process::Output {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > BROWSER_GUARD {
            child.kill().ok();
            panic!("chromium did not exit within {BROWSER_GUARD:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    child.wait_with_output().unwrap()
}

/// Text content of the element with `id` in a dumped DOM.
fn element_text<'a>(dom: &'a str, id: &str) -> Option<&'a str> {
    let at = dom.find(&format!("id=\"{id}\""))?;
    let rest = &dom[at..];
    let open = rest.find('>')? + 1;
    let close = rest[open..].find('<')?;
    Some(rest[open..open + close].trim())
}

/// RGB pixels of a PNG.
fn decode_png(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut dec = png::Decoder::new(file);
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let px = buf[..info.buffer_size()]
        .chunks_exact(channels)
        .map(|c| {
            if channels >= 3 {
                [c[0], c[1], c[2]]
            } else {
                [c[0]; 3]
            }
        })
        .collect();
    (info.width, info.height, px)
}

fn near(a: [u8; 3], b: [u8; 3]) -> bool {
    a.iter().zip(b).all(|(&x, y)| x.abs_diff(y) <= 6)
}

#[test]
fn viewer_plays_a_recorded_episode_in_chromium() {
    let dir = work_dir();
    let replay = dir.join("run.replay");
    let frames = record_episode(&replay);
    let r = Replay::read(&replay).unwrap();
    assert_eq!(r.frames.len() as u64, frames);
    assert_eq!(r.header.agents as usize, AGENTS);
    let html = dir.join("run.html");
    let s = write_viewer(&replay, &html, None, 28_000_000).unwrap();
    assert_eq!((s.stride, s.shown as u64), (1, frames));
    let Some(browser) = hirad_tests::chromium("viewer_browser") else {
        return;
    };
    let url = format!("file://{}#step=20", html.display());
    let dom = run_browser(
        &browser,
        &dir.join("profile-dom"),
        &["--dump-dom".into()],
        &url,
    );
    assert_eq!(
        element_text(&dom, "agv-count"),
        Some(AGENTS.to_string().as_str()),
        "{dom:.2000}"
    );
    assert_eq!(element_text(&dom, "step"), Some("20"));
    assert!(
        dom.contains(&format!("data-drawn=\"{AGENTS}\"")),
        "AGVs drawn"
    );
    let shot = dir.join("shot.png");
    let arg = format!("--screenshot={}", shot.display());
    run_browser(&browser, &dir.join("profile-shot"), &[arg], &url);
    check_screenshot(&shot);
    std::fs::remove_dir_all(&dir).ok();
}

/// Not blank, obstacles drawn, and AGV squares in mode colors: every AGV
/// square is ~30 x 30 px at this map size, legend swatches only 12 x 12.
fn check_screenshot(path: &Path) {
    let (w, h, px) = decode_png(path);
    assert_eq!((w, h), (1280, 900));
    let mut colors: Vec<[u8; 3]> = px.clone();
    colors.sort_unstable();
    colors.dedup();
    assert!(
        colors.len() > 20,
        "screenshot looks blank: {} colors",
        colors.len()
    );
    let obstacle = px.iter().filter(|&&p| near(p, [0x3a, 0x3a, 0x3a])).count();
    assert!(obstacle > 1000, "obstacles not drawn ({obstacle} px)");
    let agv_px: usize = MODE_COLORS
        .iter()
        .map(|&c| px.iter().filter(|&&p| near(p, c)).count())
        .sum();
    let legend_px = 6 * 12 * 12;
    assert!(
        agv_px > legend_px + AGENTS * 300,
        "AGV colors cover only {agv_px} px"
    );
}
