//! VDA 5050 vehicles through a real broker: `agv-sim control` (wall
//! clock), `agv-sim vda5050-adapter` and `agv-sim vda5050-vehicles`
//! processes, with Debian's `mosquitto` (started here on a free
//! 127.0.0.1 port; `.ci/run` installs it; without it the test skips with a
//! message, except in CI). 100 vehicles on warehouse-a:g1, and during the
//! run: a vehicle is SIGKILLed (its last will fires, its AGV is held, the
//! others go on), hostile messages arrive (each refused, named and
//! counted), the broker restarts, the adapter restarts, and the operator
//! pauses, resumes and takes an AGV out of service (instant actions). The
//! controller's safety monitor checks every HR-step: 0 collisions, and no
//! task is lost. A second test runs the demo on its embedded broker, as on
//! a fresh clone. Needs the binaries: `cargo build --release --workspace --bins`.

use hirad_tests::{Lines, Proc, Run, bin, u, unique_prefix};
use rumqttc::{Client, MqttOptions, QoS};
use serde_json::{Value, json};
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::time::{Duration, Instant};

const MAP: &str = "warehouse-a:g1";
const AGENTS: usize = 100;
const SEED: u64 = 1;
const STEPS: u64 = 500;
/// The AGV whose vehicle process is killed.
const KILLED: u32 = 7;
/// The AGV that reports a node it was never released to.
const ROGUE: u32 = 5;

/// `mosquitto` on a free port, stopped on drop.
struct Mosquitto {
    port: u16,
    dir: PathBuf,
    proc: Option<Proc>,
}

impl Mosquitto {
    fn start(test: &str) -> Option<Mosquitto> {
        let exe = ["/usr/sbin/mosquitto", "/usr/bin/mosquitto"]
            .into_iter()
            .map(PathBuf::from)
            .find(|p| p.is_file());
        let Some(exe) = exe else {
            assert!(
                std::env::var_os("CI").is_none(),
                "mosquitto is required in CI (apt-get install -y mosquitto)"
            );
            eprintln!("SKIP {test}: mosquitto not found (apt-get install -y mosquitto)");
            return None;
        };
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let dir =
            std::env::temp_dir().join(format!("hirad-mosquitto-{}-{port}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Run as root, mosquitto drops to its own user: let it write its
        // retained messages and log here.
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o777)).unwrap();
        let conf = dir.join("mosquitto.conf");
        std::fs::write(
            &conf,
            format!(
                "listener {port} 127.0.0.1\nallow_anonymous true\npersistence true\npersistence_location {0}/\nmax_queued_messages 100000\nlog_dest file {0}/mosquitto.log\n",
                dir.display()
            ),
        )
        .unwrap();
        let mut m = Mosquitto {
            port,
            dir,
            proc: None,
        };
        m.proc = Some(m.spawn(&exe));
        Some(m)
    }

    fn spawn(&self, exe: &PathBuf) -> Proc {
        let args = vec![
            "-c".to_string(),
            self.dir.join("mosquitto.conf").display().to_string(),
        ];
        let p = Proc::start("mosquitto", exe, &args, false);
        let until = Instant::now() + Duration::from_secs(10);
        while TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(Instant::now() < until, "mosquitto listens on {}", self.port);
            std::thread::sleep(Duration::from_millis(20));
        }
        p
    }

    /// Stops (SIGTERM: it saves the retained messages) and starts again
    /// on the same port.
    fn restart(&mut self) {
        let exe = PathBuf::from(
            ["/usr/sbin/mosquitto", "/usr/bin/mosquitto"]
                .into_iter()
                .find(|p| std::path::Path::new(p).is_file())
                .unwrap(),
        );
        if let Some(mut p) = self.proc.take() {
            sigterm(&p);
            p.wait_for(Duration::from_secs(10));
        }
        self.proc = Some(self.spawn(&exe));
    }

    fn addr(&self) -> String {
        format!("127.0.0.1:{}", self.port)
    }
}

impl Drop for Mosquitto {
    fn drop(&mut self) {
        self.proc.take();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// `agv-sim <sub> <args>` with stdout read.
fn piped(name: &str, args: Vec<String>) -> (Proc, Lines) {
    let mut p = Proc::start(name, &bin("agv-sim"), &args, true);
    let lines = Lines::new(p.child.stdout.take().expect("piped stdout"));
    (p, lines)
}

fn vda_args(broker: &str, manufacturer: &str) -> Vec<String> {
    strings(&[
        "--broker",
        broker,
        "--manufacturer",
        manufacturer,
        "--step-ms",
        "100",
    ])
}

fn fleet_args() -> Vec<String> {
    strings(&[
        "--map",
        MAP,
        "--agents",
        &AGENTS.to_string(),
        "--seed",
        &SEED.to_string(),
    ])
}

fn adapter(prefix: &str, broker: &str, m: &str) -> (Proc, Lines) {
    let mut a = strings(&[
        "vda5050-adapter",
        "--prefix",
        prefix,
        "--drivers",
        "1",
        "--json",
    ]);
    a.extend(fleet_args());
    a.extend(vda_args(broker, m));
    piped("adapter", a)
}

fn vehicles(broker: &str, m: &str, first: u32, count: u32) -> (Proc, Lines) {
    let mut a = strings(&[
        "vda5050-vehicles",
        "--json",
        "--first",
        &first.to_string(),
        "--count",
        &count.to_string(),
    ]);
    a.extend(fleet_args());
    a.extend(vda_args(broker, m));
    piped(&format!("vehicles {first}+{count}"), a)
}

fn sigterm(p: &Proc) {
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &p.pid().to_string()])
        .status();
}

/// A free grid of the map that no AGV starts on, and its center in metres
/// (1 m grids, north = -row).
fn unreleased_node() -> (String, f64, f64) {
    let placed = hr_model::placement::place(
        &MAP.parse::<hr_model::map::spec::MapSpec>().unwrap(),
        None,
        AGENTS,
        SEED,
    )
    .unwrap();
    let starts = placed.starts();
    let map = placed.map;
    let g = (0..map.width() * map.height())
        .rev()
        .find(|&g| !map.is_blocked(g) && !starts.contains(&g))
        .unwrap();
    let (row, col) = map.row_col(g);
    (g.to_string(), col as f64 + 0.5, -(row as f64 + 0.5))
}

/// Publishes each (serial, topic, payload) once from a client of the test.
fn publish_hostile(broker: &str, m: &str) {
    let (host, port) = broker.rsplit_once(':').unwrap();
    let mut o = MqttOptions::new(
        format!("hostile-{}", std::process::id()),
        host,
        port.parse().unwrap(),
    );
    o.set_keep_alive(Duration::from_secs(5));
    let (client, mut conn) = Client::new(o, 64);
    let t = std::thread::spawn(move || {
        for e in conn.iter().take(200) {
            if e.is_err() {
                break;
            }
        }
    });
    let state = |serial: &str, header_id: u32, version: &str, node: &str, x: f64, y: f64| {
        json!({
            "headerId": header_id, "timestamp": "2026-12-18T00:00:00.000000Z", "version": version,
            "manufacturer": m, "serialNumber": serial,
            "orderId": "", "orderUpdateId": 0, "lastNodeId": node, "lastNodeSequenceId": 0,
            "driving": false, "operatingMode": "AUTOMATIC", "nodeStates": [], "edgeStates": [],
            "agvPosition": {"x": x, "y": y, "theta": 0.0, "mapId": "m", "positionInitialized": true},
            "velocity": {"vx": 0.0}, "errors": [], "actionStates": [],
            "safetyState": {"eStop": "NONE", "fieldViolation": false}
        })
        .to_string()
    };
    let topic = |serial: &str| format!("uagv/v2/{m}/{serial}/state");
    let rogue = format!("agv-{ROGUE}");
    let (node, x, y) = unreleased_node();
    let msgs: Vec<(String, String)> = vec![
        (topic("agv-3"), "{not json".into()),
        (
            topic("agv-3"),
            state("agv-3", 1_000_000, "1.1.0", "0", 0.5, -0.5),
        ),
        (topic("agv-4"), state("agv-4", 0, "2.0.0", "0", 0.5, -0.5)),
        (
            topic("agv-9999"),
            state("agv-9999", 1, "2.0.0", "0", 0.5, -0.5),
        ),
        (
            topic("agv-6"),
            state("agv-6", 1_000_000, "2.0.0", "999999", 0.5, -0.5),
        ),
        // A node agv-5 was never released to.
        (
            topic(&rogue),
            state(&rogue, 1_000_001, "2.0.0", &node, x, y),
        ),
    ];
    for (t, p) in msgs {
        client
            .publish(t, QoS::AtLeastOnce, false, p.into_bytes())
            .unwrap();
    }
    std::thread::sleep(Duration::from_millis(500));
    let _ = client.disconnect();
    let _ = t.join();
}

#[test]
fn vda5050_fleet_through_mosquitto_survives_kills_restarts_and_hostile_messages() {
    let Some(mut broker) = Mosquitto::start("vda5050_fleet_through_mosquitto") else {
        return;
    };
    let b = broker.addr();
    let m = format!("hirad-test-{}", std::process::id());
    let prefix = unique_prefix("vda");
    let run = Run::new(&prefix, MAP, AGENTS, 1, SEED);
    let (mut ctl, ctl_lines) = run.control(&[
        "--clock",
        "wall:100",
        "--no-following",
        "--steps",
        &STEPS.to_string(),
        "--progress-every",
        "10",
    ]);
    let (mut ad1, ad1_lines) = adapter(&prefix, &b, &m);
    let (mut va, va_lines) = vehicles(&b, &m, 0, KILLED);
    let (mut lone, _) = vehicles(&b, &m, KILLED, 1);
    let rest = AGENTS as u32 - KILLED - 1;
    let (mut vb, vb_lines) = vehicles(&b, &m, KILLED + 1, rest);
    let wait = Duration::from_secs(120);
    assert!(
        ctl_lines.until_progress(100, wait),
        "the run reaches step 100"
    );
    lone.kill();
    assert!(
        ctl_lines.until_progress(150, wait),
        "the run goes on after the kill"
    );
    publish_hostile(&b, &m);
    assert!(ctl_lines.until_progress(250, wait));
    broker.restart();
    assert!(
        ctl_lines.until_progress(350, wait),
        "the run goes on after the broker restart"
    );
    sigterm(&ad1);
    let r1 = hirad_tests::finish(&mut ad1, &ad1_lines, Duration::from_secs(30));
    let (mut ad2, ad2_lines) = adapter(&prefix, &b, &m);
    // The operator pauses and resumes one AGV and takes another out of
    // service: the vehicles get startPause, stopPause and cancelOrder.
    let cfg = shm_types::link::LinkArgs {
        prefix: prefix.clone(),
        drivers: 1,
    }
    .config(AGENTS)
    .unwrap();
    let op = shm_types::link::operator::OperatorClient::open(&cfg).expect("operator service");
    let ask = |code: u8, agv: u32| op.request(code, agv, Duration::from_secs(10)).unwrap();
    use shm_types::operator_op::{IN_SERVICE, OUT_OF_SERVICE, PAUSE, RESUME};
    assert!(ctl_lines.until_progress(400, wait));
    ask(PAUSE, 20);
    ask(OUT_OF_SERVICE, 21);
    assert!(ctl_lines.until_progress(430, wait));
    ask(RESUME, 20);
    ask(IN_SERVICE, 21);
    let r = hirad_tests::finish(&mut ctl, &ctl_lines, Duration::from_secs(180));
    let r2 = hirad_tests::finish(&mut ad2, &ad2_lines, Duration::from_secs(30));
    sigterm(&va);
    sigterm(&vb);
    let ra = hirad_tests::finish(&mut va, &va_lines, Duration::from_secs(30));
    let rb = hirad_tests::finish(&mut vb, &vb_lines, Duration::from_secs(30));
    drop(op);
    eprintln!("controller: {r}\nadapter 1: {r1}\nadapter 2: {r2}\nvehicles: {ra} {rb}");

    // Safe, and nothing lost, through every fault.
    assert_eq!(u(&r, "collisions"), 0, "{r}");
    let lost = u(&r, "tasks_issued") - u(&r, "tasks_completed") - u(&r, "tasks_in_progress");
    assert_eq!(lost, 0, "no task is lost: {r}");
    assert!(u(&r, "tasks_completed") > 0, "{r}");
    // The killed vehicle's last will held it; the hostile messages were
    // refused by kind; the broker restart cost a reconnect and a resend.
    let rej = |r: &Value, k: &str| r["rejected"][k].as_u64().unwrap_or(0);
    assert!(u(&r1, "vehicles_lost") >= 1, "{r1}");
    for k in [
        "malformed",
        "version",
        "header_went_back",
        "unknown_serial",
        "node_off_map",
        "never_released",
    ] {
        assert!(rej(&r1, k) >= 1, "{k} refused and counted: {r1}");
    }
    assert!(
        u(&r1, "reconnects") >= 1 && u(&r1, "orders_resent") >= 1,
        "{r1}"
    );
    // The new adapter took the vehicles over from their retained states.
    assert!(
        u(&r2, "states_received") > 0 && u(&r2, "order_updates_sent") > 0,
        "{r2}"
    );
    assert_eq!(r2["end"], "end_of_run");
    assert_eq!(
        u(&r2, "instant_actions_sent"),
        3,
        "pause, cancel, resume: {r2}"
    );
    // Back in service after its cancelOrder, the AGV gets a new order.
    assert!(u(&r2, "orders_sent") >= 1, "{r2}");
    assert!(
        u(&ra, "instant_actions") + u(&rb, "instant_actions") >= 3,
        "{ra} {rb}"
    );
    assert!(
        u(&ra, "reconnects") >= 1 && u(&rb, "reconnects") >= 1,
        "vehicles reconnect"
    );
    hirad_tests::assert_clean(&prefix);
}

#[test]
fn the_demo_runs_vda5050_vehicles_on_its_embedded_broker() {
    let prefix = unique_prefix("vdademo");
    let run = Run::new(&prefix, "warehouse-a:g1", 40, 1, 2);
    let (mut demo, lines) = run.demo(&["--vehicles", "vda5050", "--steps", "150", "--json"]);
    let r = hirad_tests::finish(&mut demo, &lines, Duration::from_secs(120));
    assert_eq!(r["link"], "vda5050", "{r}");
    assert_eq!(u(&r, "collisions"), 0, "{r}");
    assert_eq!(u(&r, "tasks_lost"), 0, "{r}");
    assert!(
        u(&r, "orders_sent") == 40 && u(&r, "order_updates_sent") > 0,
        "{r}"
    );
    assert!(u(&r, "states_received") > 0, "{r}");
    assert!(
        r["broker_state_latency_us"]["p99"].as_u64().is_some(),
        "{r}"
    );
    assert!(
        r["broker"]
            .as_str()
            .is_some_and(|b| b.starts_with("embedded 127.0.0.1:")),
        "{r}"
    );
    hirad_tests::assert_clean(&prefix);
}
