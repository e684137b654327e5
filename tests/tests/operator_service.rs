//! Operator controls over the iceoryx2 control service, end to end: a real
//! controller (`hirad run`), real drivers (`agv-sim drive`), requests sent
//! with the real command line (`hirad operator ...`), and the effect
//! observed on the drivers' state frames by a diagnostic subscriber.

use hirad_tests::{Proc, Run, bin, leftovers, output_text, run_args, unique_prefix};
use shm_types::AgvState;
use shm_types::link::{LinkConfig, ObserverPorts};
use std::process::Command;
use std::time::{Duration, Instant};

const MAP: &str = "random:20:0.1";
const AGENTS: usize = 16;
const DRIVERS: u32 = 2;

/// The newest state of every AGV and the newest step seen.
struct Observer {
    ports: ObserverPorts,
    states: Vec<AgvState>,
    step: u64,
}

impl Observer {
    fn new(prefix: &str) -> Observer {
        let cfg = LinkConfig::builder(AGENTS, DRIVERS)
            .prefix(prefix)
            .build()
            .unwrap();
        Observer {
            ports: ObserverPorts::open(&cfg, "hirad-test-observer").unwrap(),
            states: vec![AgvState::default(); AGENTS],
            step: 0,
        }
    }
    /// Drains every driver's frames, returning once all drivers reached
    /// `step` (or panicking after `timeout`).
    fn until(&mut self, step: u64, timeout: Duration) {
        let until = Instant::now() + timeout;
        let mut seen = [0u64; DRIVERS as usize];
        loop {
            for (d, sub) in self.ports.states.iter().enumerate() {
                while let Ok(Some(s)) = sub.receive() {
                    let h = *s.user_header();
                    if h.step >= seen[d] {
                        seen[d] = h.step;
                        for st in s.payload() {
                            self.states[st.agv_id as usize] = *st;
                        }
                    }
                }
            }
            self.step = *seen.iter().min().unwrap();
            if self.step >= step {
                return;
            }
            assert!(Instant::now() < until, "no frames of step {step}");
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    fn moving(&self) -> usize {
        self.states.iter().filter(|s| s.velocity > 0).count()
    }
}

/// Runs `hirad operator --prefix P ARGS..`; returns (success, stdout+stderr).
fn operator(prefix: &str, args: &[&str]) -> (bool, String) {
    output_text(
        Command::new(bin("hirad"))
            .args(["operator", "--prefix", prefix, "--timeout", "10"])
            .args(args),
    )
}

fn effective_step(reply: &str) -> u64 {
    reply
        .rsplit("HR-step ")
        .next()
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or_else(|| panic!("no effective step in {reply:?}"))
}

#[test]
fn operator_requests_pause_and_resume_a_running_fleet() {
    let prefix = unique_prefix("oper");
    let mut args = vec!["run".to_string()];
    args.extend(run_args(&prefix, MAP, AGENTS, DRIVERS, 5));
    // A 40 ms wall clock: slow enough to act on a running fleet.
    args.extend(["--clock", "wall:40", "--steps", "20000", "--json"].map(String::from));
    let mut ctl = Proc::start("controller", &bin("hirad"), &args, true);
    let run = Run::new(&prefix, MAP, AGENTS, DRIVERS, 5);
    let mut drivers: Vec<Proc> = (0..DRIVERS).map(|d| run.driver(d, &[])).collect();
    let mut obs = Observer::new(&prefix);
    obs.until(5, Duration::from_secs(60));
    assert!(obs.moving() > 0, "the fleet started moving");

    // Pause-all: within a braking distance every AGV stands, and stays.
    let (ok, reply) = operator(&prefix, &["pause-all"]);
    assert!(ok, "pause-all accepted: {reply}");
    let e = effective_step(&reply);
    obs.until(e + 12, Duration::from_secs(60));
    let frozen = obs.states.clone();
    assert_eq!(
        obs.moving(),
        0,
        "every AGV stopped after pause-all: {frozen:?}"
    );
    assert!(
        frozen.iter().all(|s| s.at_grid_center()),
        "paused AGVs stand on grid centers"
    );
    obs.until(e + 40, Duration::from_secs(60));
    for (a, b) in frozen.iter().zip(&obs.states) {
        assert_eq!(
            (a.x_cells, a.y_cells),
            (b.x_cells, b.y_cells),
            "AGV {} moved while paused",
            a.agv_id
        );
    }

    // A bad request names what is wrong and changes nothing.
    let (ok, reply) = operator(&prefix, &["pause", "999"]);
    assert!(!ok, "an unknown AGV is refused");
    assert!(reply.contains("no such AGV"), "{reply}");
    let (ok, reply) = operator(&prefix, &["block", "100000"]);
    assert!(!ok && reply.contains("no such grid"), "{reply}");

    // Resume-all: the run goes on and every AGV reaches its goal.
    let (ok, reply) = operator(&prefix, &["resume-all"]);
    assert!(ok, "resume-all accepted: {reply}");
    let status = ctl
        .wait_for(Duration::from_secs(240))
        .expect("controller finishes after resume");
    assert!(status.success(), "controller failed: {status}");
    let mut out = String::new();
    use std::io::Read;
    ctl.child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let json = out.lines().rfind(|l| l.starts_with('{')).expect("a report");
    let r: serde_json::Value = serde_json::from_str(json).unwrap();
    assert!(
        r["all_arrived_at"].as_u64().is_some(),
        "every AGV arrived after resume: {r}"
    );
    for d in &mut drivers {
        d.wait_for(Duration::from_secs(20));
    }
    drop(obs);
    drop(drivers);
    agv_sim::demo::remove_run_files(&prefix);
    assert!(leftovers(&prefix).is_empty());
}

#[test]
fn operator_without_a_controller_says_so() {
    let prefix = unique_prefix("nooper");
    let (ok, reply) = operator(&prefix, &["pause-all"]);
    assert!(!ok);
    assert!(reply.contains("no controller reachable"), "{reply}");
    agv_sim::demo::remove_run_files(&prefix);
}
