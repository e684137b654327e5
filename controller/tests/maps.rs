//! Map sources end to end (paper, section "Experiments": random maps and
//! Warehouse Layout-A; plus the MovingAI benchmark files in ../shared/maps).
//!
//! Tests on `tests/data` always run; the shared MovingAI benchmarks are
//! checked when that directory is present.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use hr_model::map::{
    CoarseMap, MapError, MapSpec, StartGoal, WarehouseSize, load_map, load_scenario, random_map,
    random_start_goals, warehouse_a,
};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data");
const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/maps/movingai");

fn data(name: &str) -> PathBuf {
    Path::new(DATA).join(name)
}

/// Line and message of a parse error, checking it names `name`.
fn parse_error(result: Result<impl std::fmt::Debug, MapError>, name: &str) -> (usize, String) {
    match result {
        Err(MapError::Parse { file, line, what }) => {
            assert!(file.ends_with(name), "error names {file}, not {name}");
            (line, what)
        }
        other => panic!("{name}: expected a parse error, got {other:?}"),
    }
}

/// Distinct starts, distinct goals, all free and on the map.
fn assert_tasks_valid(map: &CoarseMap, tasks: &[StartGoal]) {
    let starts: HashSet<_> = tasks.iter().map(|t| t.start).collect();
    let goals: HashSet<_> = tasks.iter().map(|t| t.goal).collect();
    assert_eq!(starts.len(), tasks.len(), "{}: starts repeat", map.name());
    assert_eq!(goals.len(), tasks.len(), "{}: goals repeat", map.name());
    for t in tasks {
        assert!((t.start as usize) < map.len() && (t.goal as usize) < map.len());
        assert!(!map.is_blocked(t.start) && !map.is_blocked(t.goal));
    }
}

#[test]
fn small_map_and_scenario_load() {
    let map = load_map(&data("small.map")).unwrap();
    assert_eq!((map.width(), map.height(), map.name()), (6, 4, "small"));
    assert_eq!(map.free_count(), 19);
    let tasks = load_scenario(&data("small.scen"), &map).unwrap();
    let at = |x, y| map.id(y, x).unwrap();
    let expect = [
        StartGoal {
            start: at(0, 0),
            goal: at(5, 3),
        },
        StartGoal {
            start: at(4, 1),
            goal: at(0, 3),
        },
        StartGoal {
            start: at(3, 2),
            goal: at(1, 0),
        },
    ];
    assert_eq!(tasks, expect);
}

#[test]
fn malformed_maps_report_file_and_line() {
    let (line, what) = parse_error(load_map(&data("short-row.map")), "short-row.map");
    assert_eq!(
        (line, what.as_str()),
        (6, "row has 5 characters, expected width 6")
    );
    let (line, what) = parse_error(load_map(&data("missing-row.map")), "missing-row.map");
    assert_eq!((line, what.as_str()), (8, "expected 4 map rows, found 3"));
    let (line, what) = parse_error(load_map(&data("no-height.map")), "no-height.map");
    assert_eq!(
        (line, what.as_str()),
        (3, "`map` line comes before the `height` line")
    );
}

#[test]
fn malformed_scenarios_report_file_and_line() {
    let map = load_map(&data("small.map")).unwrap();
    let scen = |name| parse_error(load_scenario(&data(name), &map), name);
    let (line, what) = scen("duplicate-goal.scen");
    assert_eq!(
        (line, what.as_str()),
        (3, "goal (5, 3) is also the goal on line 2")
    );
    let (line, what) = scen("start-on-obstacle.scen");
    assert_eq!((line, what.as_str()), (3, "start (1, 1) is on an obstacle"));
    let (line, what) = scen("spaces.scen");
    assert_eq!(line, 2);
    assert!(what.contains("9 tab-separated fields"), "{what}");
    let missing = load_scenario(&data("absent.scen"), &map).unwrap_err();
    assert!(matches!(missing, MapError::Io { .. }), "{missing}");
}

#[test]
fn error_display_is_file_colon_line() {
    let err = load_map(&data("short-row.map")).unwrap_err().to_string();
    assert!(
        err.ends_with("short-row.map:6: row has 5 characters, expected width 6"),
        "{err}"
    );
}

#[test]
fn shared_movingai_benchmarks() {
    if !Path::new(SHARED).is_dir() {
        eprintln!("skipping shared_movingai_benchmarks: {SHARED} is absent");
        return;
    }
    let cases = [
        ("warehouse-10-20-10-2-1", 161, 63, 1000),
        ("room-64-64-8", 64, 64, 1000),
        ("random-32-32-20", 32, 32, 409),
    ];
    for (name, width, height, agents) in cases {
        let path = Path::new(SHARED).join(format!("{name}.map"));
        if !path.exists() {
            eprintln!("skipping {name}: not in {SHARED}");
            continue;
        }
        let map = load_map(&path).unwrap();
        assert_eq!(
            (map.width(), map.height(), map.name()),
            (width, height, name)
        );
        for k in 1..=3 {
            let scen = Path::new(SHARED).join(format!("{name}-random-{k}.scen"));
            if !scen.exists() {
                continue;
            }
            let tasks = load_scenario(&scen, &map).unwrap();
            assert_eq!(tasks.len(), agents, "{}", scen.display());
            assert_tasks_valid(&map, &tasks);
        }
    }
}

#[test]
fn scenario_for_another_map_is_rejected() {
    let map = load_map(&data("small.map")).unwrap();
    let other = CoarseMap::new_free("other", 7, 4).unwrap();
    let (line, what) = parse_error(load_scenario(&data("small.scen"), &other), "small.scen");
    assert_eq!(line, 2);
    assert_eq!(what, "scenario is for a 6 x 4 map, but the map is 7 x 4");
    assert!(load_scenario(&data("small.scen"), &map).is_ok());
}

#[test]
fn paper_random_worlds_hold_their_fleets() {
    // World sizes and the largest feasible fleet of each (paper, "Random Map").
    for (size, fleet) in [(40, 128), (80, 512), (160, 2048)] {
        for seed in 0..3 {
            let map = random_map(size, 0.2, seed).unwrap();
            let tasks = random_start_goals(&map, fleet, seed + 100).unwrap();
            assert_eq!(tasks.len(), fleet);
            assert_tasks_valid(&map, &tasks);
            let labels = map.components();
            for t in &tasks {
                assert_ne!(t.start, t.goal);
                assert_eq!(labels[t.start as usize], labels[t.goal as usize]);
            }
            assert_eq!(tasks, random_start_goals(&map, fleet, seed + 100).unwrap());
        }
    }
}

#[test]
fn warehouse_layouts_match_the_paper() {
    for (size, rows, cols) in [(WarehouseSize::G1, 16, 214), (WarehouseSize::G2, 32, 428)] {
        let w = warehouse_a(size);
        assert_eq!(
            (w.map.height(), w.map.width(), w.map.free_count()),
            (rows, cols, (rows * cols) as usize)
        );
        assert_eq!((w.pickups.len(), w.dropoffs.len()), (100, 100));
        let all: HashSet<_> = w.pickups.iter().chain(&w.dropoffs).collect();
        assert_eq!(all.len(), 200);
        assert!(w.pickups.iter().all(|&g| w.map.row_col(g).0 == 0));
        assert!(
            w.dropoffs
                .iter()
                .all(|&g| w.map.row_col(g).0 == rows as i32 - 1)
        );
    }
}

#[test]
fn map_spec_loads_every_source() {
    let file: MapSpec = data("small.map").to_str().unwrap().parse().unwrap();
    assert_eq!(
        file.build(0).unwrap(),
        load_map(&data("small.map")).unwrap()
    );
    let random: MapSpec = "random:40:0.1".parse().unwrap();
    assert_eq!(random.build(9).unwrap(), random_map(40, 0.1, 9).unwrap());
    let g2: MapSpec = "warehouse-a:g2".parse().unwrap();
    assert_eq!(g2.build(0).unwrap(), warehouse_a(WarehouseSize::G2).map);
    let broken: MapSpec = data("short-row.map").to_str().unwrap().parse().unwrap();
    assert!(matches!(
        broken.build(0),
        Err(MapError::Parse { line: 6, .. })
    ));
}
