//! The site file (issue 17): `examples/*.toml` are accepted by every
//! program that reads them, `examples/g1.toml` runs the demo exactly as its
//! flag defaults do, a flag overrides one key, and a bad file exits
//! non-zero naming file, line and key.

use hirad_tests::{bin, output_text};
use std::path::PathBuf;
use std::process::Command;

fn example(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../examples")
        .join(name)
}

fn json_report(args: &[&str]) -> serde_json::Value {
    let (ok, text) = output_text(Command::new(bin("agv-sim")).args(args));
    assert!(ok, "agv-sim {args:?} failed:\n{text}");
    let last = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON report in:\n{text}"));
    serde_json::from_str(last).unwrap()
}

#[test]
fn every_example_is_accepted_by_every_program_that_reads_it() {
    for name in ["g1.toml", "g2.toml", "movingai.toml", "lifelong.toml"] {
        let file = example(name);
        let f = file.to_str().unwrap();
        // `--help` after the file: the file is read and checked with each
        // program's own parsers, then clap prints help and exits 0.
        for (program, sub) in [
            ("agv-sim", &["demo"][..]),
            ("agv-sim", &["control"]),
            ("agv-sim", &["drive"]),
            ("agv-sim", &["eval"]),
            ("hirad", &["operator"]),
            ("agv-driver", &[]),
            ("hirad", &["run"]),
        ] {
            let (ok, text) = output_text(
                Command::new(bin(program))
                    .args(sub)
                    .args(["--config", f, "--help"]),
            );
            assert!(ok, "{program} {sub:?} refused {name}:\n{text}");
        }
    }
}

#[test]
fn g1_example_runs_as_the_demo_defaults() {
    let g1 = example("g1.toml");
    let with = json_report(&[
        "demo",
        "--config",
        g1.to_str().unwrap(),
        "--steps",
        "300",
        "--json",
    ]);
    let without = json_report(&["demo", "--steps", "300", "--json"]);
    for key in ["map", "agents", "drivers", "clock", "steps", "options"] {
        assert_eq!(with[key], without[key], "{key}");
    }
    assert_eq!(with["steps"], 300, "the flag overrode run.steps = 3000");
    assert_eq!(with["collisions_all_runs"], 0);
    // Same options, same deterministic lockstep run: same tasks, within a
    // task or two for when a guidance field came in a step later on a
    // loaded machine.
    let (a, b) = (
        with["tasks_completed"].as_u64().unwrap(),
        without["tasks_completed"].as_u64().unwrap(),
    );
    assert!(a > 0 && a.abs_diff(b) <= 2, "tasks {a} vs {b}");
}

#[test]
fn movingai_example_brings_every_agv_to_its_goal() {
    let f = example("movingai.toml");
    let r = json_report(&["demo", "--config", f.to_str().unwrap(), "--json"]);
    assert_eq!(r["agents"], 24);
    assert_eq!(r["tasks_completed"], 24, "{r}");
    assert_eq!(r["collisions_all_runs"], 0);
    assert!(
        r["map"]
            .as_str()
            .unwrap()
            .ends_with("examples/maps/aisles.map"),
        "map taken from the config's folder: {}",
        r["map"]
    );
}

#[test]
fn a_sites_own_map_and_stations_run_lifelong_tasks() {
    let f = example("lifelong.toml");
    let r = json_report(&[
        "demo",
        "--config",
        f.to_str().unwrap(),
        "--steps",
        "600",
        "--json",
    ]);
    assert!(r["tasks_completed"].as_u64().unwrap() > 0, "{r}");
    assert_eq!(r["collisions_all_runs"], 0);
    assert_eq!(r["tasks_lost"], 0);
    // A bad station line is named with its file and line, by every program.
    let dir = std::env::temp_dir().join(format!("hirad-stations-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let st = dir.join("bad.stations");
    std::fs::write(&st, "pickup 5 2\npickup 3 3\ndropoff 0 1\n").unwrap();
    let map = example("maps/aisles.map");
    for (program, sub) in [
        ("agv-sim", &["demo"][..]),
        ("agv-driver", &["--driver", "0"]),
    ] {
        let out = Command::new(bin(program))
            .args(sub)
            .args([
                "--map",
                map.to_str().unwrap(),
                "--stations",
                st.to_str().unwrap(),
            ])
            .args(["--agents", "4", "--drivers", "1"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "{program} accepted a station on a shelf"
        );
        assert!(
            err.contains(&format!(
                "{}:2: station (3, 3) is an obstacle",
                st.display()
            )),
            "{program}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_files_exit_non_zero_naming_file_line_and_key() {
    let dir = std::env::temp_dir().join(format!("hirad-site-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Keys of the controller's options are checked by the programs that
    // have them; the others (a driver) leave them to those.
    let cases = [
        (
            "[fleet]\nagents = 10\nagnets = 3\n",
            ":3: unknown key `fleet.agnets`",
            true,
        ),
        (
            "[fleet]\n\nagents = 0\n",
            ":3: `fleet.agents` must be > 0",
            true,
        ),
        (
            "[site]\nmap = \"random:x\"\n",
            ":2: `site.map` invalid value 'random:x'",
            true,
        ),
        ("[fleet\n", ":1: ", true),
        (
            "[run]\nclock = \"walll:3\"\n",
            ":2: `run.clock` invalid value 'walll:3'",
            false,
        ),
        (
            "[web]\naddr = \"localhost\"\n",
            ":2: `web.addr` invalid value 'localhost'",
            false,
        ),
        (
            "[controller]\npolicy = \"smart\"\n",
            ":2: `controller.policy` invalid value 'smart'",
            false,
        ),
    ];
    for (i, (text, want, drivers_too)) in cases.iter().enumerate() {
        let file = dir.join(format!("bad{i}.toml"));
        std::fs::write(&file, text).unwrap();
        let f = file.to_str().unwrap();
        let programs: &[(&str, &[&str])] = if *drivers_too {
            &[
                ("agv-sim", &["demo"]),
                ("hirad", &["run"]),
                ("agv-driver", &["--driver", "0"]),
            ]
        } else {
            &[("agv-sim", &["demo"]), ("hirad", &["run"])]
        };
        for &(program, sub) in programs {
            let out = Command::new(bin(program))
                .args(sub)
                .args(["--config", f])
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(!out.status.success(), "{program} accepted {text:?}");
            assert!(
                err.contains(&format!("{f}{want}")),
                "{program} {text:?}: {err}"
            );
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn demo_records_a_replay_the_viewer_reads() {
    use agv_sim::replay::{Replay, event_kind};
    let dir = std::env::temp_dir().join(format!("hirad-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("demo.replay");
    let f = file.to_str().unwrap();
    let r = json_report(&[
        "demo", "--agents", "40", "--steps", "300", "--record", f, "--json",
    ]);
    let rec = &r["record"];
    assert_eq!(rec["file"], f, "{r}");
    let replay = Replay::read(&file).unwrap();
    assert_eq!(replay.header.agents, 40);
    let dropped = rec["dropped_frames"].as_u64().unwrap();
    assert_eq!(
        replay.frames.len() as u64 + dropped,
        300,
        "one frame per step"
    );
    assert_eq!(rec["frames"].as_u64(), Some(replay.frames.len() as u64));
    let done = replay
        .events
        .iter()
        .filter(|e| e.kind == event_kind::TASK_DONE)
        .count() as u64;
    assert!(done > 0, "tasks were completed");
    assert_eq!(
        done,
        r["tasks_completed"].as_u64().unwrap(),
        "every completion recorded"
    );
    let (ok, text) = output_text(Command::new(bin("agv-sim")).args(["view", f]));
    assert!(ok, "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn log_lines_are_json_when_asked_and_name_their_source() {
    let out = Command::new(bin("agv-sim"))
        .args([
            "--log-format",
            "json",
            "demo",
            "--agents",
            "20",
            "--drivers",
            "2",
            "--steps",
            "60",
        ])
        .env("RUST_LOG", "info")
        .output()
        .unwrap();
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let logs: Vec<serde_json::Value> = err
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    // Every driver logs its end of run through the children's subscriber.
    let ends = logs
        .iter()
        .filter(|j| j["target"] == "agv_driver::driver" && j["level"] == "INFO")
        .filter(|j| {
            j["fields"]["message"]
                .as_str()
                .unwrap_or("")
                .contains("EndOfRun")
        })
        .count();
    assert_eq!(ends, 2, "{err}");
}
