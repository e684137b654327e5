//! The live view and the metrics of a running demo (issue 17):
//! `agv-sim demo --clock wall:100 --web ADDR --metrics ADDR`.
//! - Metrics: two scrapes show every metric name, and the counters move.
//! - Browser: headless Chromium opens the page, clicks "Pause all", sees
//!   every AGV stop, clicks "Resume all", sees them move again. The page
//!   reports what it drew in `data-moving` / `data-step` of the map canvas.
//!
//! Without Chromium the browser part skips with a message, except in CI.

use headless_chrome::{Browser, LaunchOptions, Tab};
use hirad_tests::{Lines, Proc, bin, unique_prefix};
use std::net::TcpListener;
use std::time::{Duration, Instant};

/// Guard against a hung run (not a timing assertion).
const GUARD: Duration = Duration::from_secs(120);

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free local port")
}

/// POST -> status and JSON body (statuses like 409 are answers, not errors).
fn post(url: &str) -> (u16, serde_json::Value) {
    let mut r = ureq::post(url)
        .config()
        .http_status_as_error(false)
        .build()
        .send_empty()
        .unwrap_or_else(|e| panic!("POST {url}: {e}"));
    let body = r.body_mut().read_to_string().expect("a body");
    let j = serde_json::from_str(&body).unwrap_or_else(|e| panic!("{e}: {body}"));
    (r.status().as_u16(), j)
}

fn get(url: &str) -> Option<String> {
    let mut r = ureq::get(url).call().ok()?;
    r.body_mut().read_to_string().ok()
}

/// Value of the sample `name` (exact name with labels) in a scrape.
fn sample(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
}

fn until<T>(what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t0.elapsed() < GUARD, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn canvas(tab: &Tab, key: &str) -> Option<u64> {
    let js = format!("document.getElementById('map').dataset.{key} || ''");
    let v = tab.evaluate(&js, false).ok()?.value?;
    v.as_str()?.parse().ok()
}

fn click(tab: &Tab, id: &str) {
    tab.wait_for_element(&format!("#{id}"))
        .and_then(|e| e.click().map(|_| ()))
        .unwrap_or_else(|e| panic!("clicking #{id}: {e}"));
}

fn answer(tab: &Tab) -> String {
    tab.evaluate("document.getElementById('answer').textContent", false)
        .ok()
        .and_then(|r| r.value)
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

#[test]
fn live_page_pauses_and_resumes_the_fleet_and_metrics_move() {
    let (web, metrics) = (free_port(), free_port());
    let prefix = unique_prefix("live");
    let args: Vec<String> = [
        "demo",
        "--prefix",
        &prefix,
        "--map",
        "random:24:0.1",
        "--agents",
        "16",
        "--drivers",
        "2",
        "--clock",
        "wall:100",
        // 300 s of wall clock, so that the demo outlasts the checks on a
        // loaded machine (at 1,200 steps, with other runs sharing the 2
        // cores, one CI run gave up waiting for the paused fleet to stop:
        // 120 s passed); it is stopped at the end.
        "--steps",
        "3000",
        "--web",
        &format!("127.0.0.1:{web}"),
        "--metrics",
        &format!("127.0.0.1:{metrics}"),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut demo = Proc::start("demo", &bin("agv-sim"), &args, true);
    let _lines = Lines::new(demo.child.stdout.take().expect("piped stdout"));
    let base = format!("http://127.0.0.1:{web}");

    // Metrics: every name is there, and the counters move between scrapes.
    let url = format!("http://127.0.0.1:{metrics}/metrics");
    let first = until("a first scrape with steps", || {
        get(&url).filter(|t| sample(t, "hirad_steps_total").is_some_and(|n| n > 0.0))
    });
    for name in [
        "hirad_step_latency_seconds",
        "hirad_deadline_misses_total",
        "hirad_tasks_completed_total",
        "hirad_agvs",
        "hirad_driver_up",
        "hirad_frames_rejected",
        "hirad_inferences_total",
    ] {
        assert!(first.contains(name), "{name} missing from:\n{first}");
    }
    assert_eq!(sample(&first, "hirad_driver_up{driver=\"0\"}"), Some(1.0));
    let total_agvs: f64 = ["moving", "resting", "held", "fault"]
        .iter()
        .filter_map(|s| sample(&first, &format!("hirad_agvs{{state=\"{s}\"}}")))
        .sum();
    assert_eq!(total_agvs, 16.0, "{first}");
    let moved = |key: &str| {
        let was = sample(&first, key).unwrap_or_else(|| panic!("{key} in {first}"));
        until(key, || {
            let now = sample(&get(&url)?, key)?;
            (now > was).then_some(())
        });
    };
    moved("hirad_steps_total");
    moved("hirad_step_latency_seconds_count");
    moved("hirad_inferences_total");
    moved("hirad_tasks_completed_total");

    // Operator requests through the page's route: the controller's answer
    // or its refusal, never silence.
    let map: serde_json::Value =
        serde_json::from_str(&get(&format!("{base}/map.json")).unwrap()).unwrap();
    let obstacles: Vec<u64> = map["blocked"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|g| g.as_u64())
        .collect();
    let free = (0..).find(|g| !obstacles.contains(g)).unwrap();
    let (code, j) = post(&format!("{base}/operator?op=block&target={free}"));
    assert_eq!((code, &j["ok"]), (200, &serde_json::json!(true)), "{j}");
    let (code, j) = post(&format!("{base}/operator?op=unblock&target={free}"));
    assert_eq!(code, 200, "{j}");
    let (code, j) = post(&format!("{base}/operator?op=block&target={}", obstacles[0]));
    assert_eq!(
        (code, j["error"].as_str()),
        (409, Some("the grid is a static obstacle")),
        "{j}"
    );
    let (code, j) = post(&format!("{base}/operator?op=pause&target=16"));
    assert_eq!(
        (code, j["error"].as_str()),
        (409, Some("no such AGV in the fleet")),
        "{j}"
    );
    let (code, j) = post(&format!("{base}/operator?op=explode&target=1"));
    assert!(
        code == 400 && j["error"].as_str().unwrap().contains("pause_all"),
        "{j}"
    );

    // Browser: pause all, every AGV stops; resume all, they move again.
    let Some(chromium) = hirad_tests::chromium("live_view") else {
        stop(&mut demo);
        return;
    };
    let browser = Browser::new(
        LaunchOptions::default_builder()
            .path(Some(chromium))
            .headless(true)
            .sandbox(false)
            .idle_browser_timeout(GUARD)
            .build()
            .expect("launch options"),
    )
    .expect("start chromium");
    let tab = browser.new_tab().expect("a tab");
    tab.navigate_to(&base).expect("open the live page");
    tab.wait_until_navigated().expect("the live page loads");
    until("AGVs moving on the page", || {
        canvas(&tab, "moving").filter(|&n| n > 0)
    });
    click(&tab, "pause-all");
    until("the controller's answer to pause all", || {
        let a = answer(&tab);
        assert!(!a.contains("refused") && !a.contains("failed"), "{a}");
        a.contains("ok, effective from HR-step").then_some(())
    });
    // Paused AGVs brake to a grid center: a few steps later none moves,
    // and it stays so.
    let stopped_at = until("every AGV stopped", || {
        canvas(&tab, "moving")
            .filter(|&n| n == 0)
            .and_then(|_| canvas(&tab, "step"))
    });
    until("steps going on while paused", || {
        canvas(&tab, "step").filter(|&s| s >= stopped_at + 5)
    });
    assert_eq!(canvas(&tab, "moving"), Some(0), "an AGV moved while paused");
    click(&tab, "resume-all");
    until("AGVs moving again", || {
        canvas(&tab, "moving").filter(|&n| n > 0)
    });
    assert!(
        answer(&tab).starts_with("resume_all: ok"),
        "{}",
        answer(&tab)
    );
    drop(tab);
    drop(browser);
    stop(&mut demo);
}

/// SIGTERM: the demo stops every process it started and removes its files.
fn stop(demo: &mut Proc) {
    let sent = std::process::Command::new("kill")
        .args(["-TERM", &demo.pid().to_string()])
        .status()
        .is_ok_and(|s| s.success());
    if !sent {
        // No `kill` program here: SIGKILL (its children then end on their
        // own timeouts).
        demo.kill();
        return;
    }
    assert!(
        demo.wait_for(Duration::from_secs(20)).is_some(),
        "the demo did not end on SIGTERM"
    );
}
