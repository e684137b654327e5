//! Operator controls take effect within one HR-step and keep the safety
//! invariant: pause one AGV, pause the fleet, block a maintenance grid, take
//! an AGV out of service.

use agv_sim::runner::Episode;
use agv_sim::scenario;
use controller::dvc::{Controller, OperatorError};
use hr_model::map::spec::MapSpec;
use shm_types::MAX_VELOCITY;

fn episode_parts(agents: usize) -> (scenario::Scenario, Controller) {
    let spec: MapSpec = "random:30:0.1".parse().unwrap();
    let sc = scenario::build(&spec, None, agents, 4, 0).unwrap();
    let ctl = Controller::builder(sc.map.clone(), agents).build().unwrap();
    (sc, ctl)
}

/// Braking never accelerates, so the slowest stop is crawling at 1 cell per
/// HR-step to the next center: at most a grid plus the final zero step.
const BRAKE_STEPS: usize = 10 + 1;

#[test]
fn a_paused_agv_stops_on_a_center_and_holds_while_others_move() {
    let (mut sc, ctl) = episode_parts(40);
    let starts = sc.starts.clone();
    let mut ep = Episode::new(ctl, &starts, sc.workload.source(), true).unwrap();
    // Find an AGV in motion.
    let agv = loop {
        ep.step().unwrap();
        if let Some(i) = ep.states().iter().position(|s| s.velocity >= 2) {
            break i;
        }
    };
    ep.controller_mut().set_paused(agv as u32, true).unwrap();
    let before = ep.states()[agv].velocity;
    ep.step().unwrap();
    assert!(
        ep.states()[agv].velocity <= before,
        "braking starts at the next step"
    );
    for _ in 0..BRAKE_STEPS {
        ep.step().unwrap();
    }
    let held = ep.states()[agv];
    assert_eq!(held.velocity, 0);
    assert!(held.at_grid_center());
    let mut others_moved = false;
    for _ in 0..100 {
        ep.step().unwrap();
        assert_eq!(
            (ep.states()[agv].x_cells, ep.states()[agv].y_cells),
            (held.x_cells, held.y_cells)
        );
        others_moved |= ep.states().iter().any(|s| s.velocity > 0);
    }
    assert!(others_moved, "the rest of the fleet keeps moving");
    ep.controller_mut().set_paused(agv as u32, false).unwrap();
    let report = ep.run(Default::default()).unwrap();
    assert_eq!(report.safety.collisions, 0);
    assert_eq!(report.safety.kinematic_violations, 0);
}

#[test]
fn pause_all_stops_the_fleet_and_resume_finishes_it() {
    let (mut sc, ctl) = episode_parts(40);
    let starts = sc.starts.clone();
    let mut ep = Episode::new(ctl, &starts, sc.workload.source(), true).unwrap();
    for _ in 0..30 {
        ep.step().unwrap();
    }
    ep.controller_mut().set_pause_all(true);
    for _ in 0..BRAKE_STEPS {
        let before: Vec<u8> = ep.states().iter().map(|s| s.velocity).collect();
        ep.step().unwrap();
        for (s, v) in ep.states().iter().zip(before) {
            assert!(
                s.velocity <= v.min(MAX_VELOCITY),
                "AGV {} sped up while paused",
                s.agv_id
            );
        }
    }
    assert!(
        ep.states()
            .iter()
            .all(|s| s.velocity == 0 && s.at_grid_center())
    );
    ep.controller_mut().set_pause_all(false);
    let report = ep.run(Default::default()).unwrap();
    assert!(
        report.finished,
        "every AGV arrives after resuming: {report:?}"
    );
    assert_eq!(
        report.safety.collisions + report.safety.kinematic_violations,
        0
    );
}

#[test]
fn a_blocked_maintenance_grid_is_not_entered() {
    let (mut sc, ctl) = episode_parts(30);
    let map = sc.map.clone();
    let starts = sc.starts.clone();
    let mut ep = Episode::new(ctl, &starts, sc.workload.source(), true).unwrap();
    for _ in 0..20 {
        ep.step().unwrap();
    }
    // Block every free grid of a 3 x 3 block no AGV is near.
    let mut blocked = Vec::new();
    'search: for r in 0..map.height() as i32 - 3 {
        for c in 0..map.width() as i32 - 3 {
            let grids: Vec<u32> = (0..9)
                .filter_map(|k| map.id(r + k / 3, c + k % 3))
                .collect();
            let clear = grids.iter().all(|&g| {
                let (x, y) = map.hr().center_of(g);
                ep.states()
                    .iter()
                    .all(|s| (s.x_cells - x).abs() + (s.y_cells - y).abs() > 40)
            });
            if clear {
                blocked = grids.into_iter().filter(|&g| !map.is_blocked(g)).collect();
                break 'search;
            }
        }
    }
    assert!(!blocked.is_empty());
    for &g in &blocked {
        ep.controller_mut().set_grid_blocked(g, true).unwrap();
    }
    for _ in 0..600 {
        ep.step().unwrap();
        for s in ep.states() {
            let inside = blocked.iter().any(|&g| {
                let (x, y) = map.hr().center_of(g);
                (s.x_cells - x).abs() < 10 && (s.y_cells - y).abs() < 10
            });
            assert!(!inside, "AGV {} entered a maintenance grid", s.agv_id);
        }
    }
    assert!(matches!(
        ep.controller_mut().set_grid_blocked(u32::MAX, true),
        Err(OperatorError::UnknownGrid(_))
    ));
}

#[test]
fn out_of_service_holds_and_clears_the_goal() {
    let (mut sc, ctl) = episode_parts(20);
    let starts = sc.starts.clone();
    let mut ep = Episode::new(ctl, &starts, sc.workload.source(), true).unwrap();
    ep.step().unwrap();
    ep.controller_mut().set_out_of_service(3, true).unwrap();
    assert_eq!(ep.controller().goal(3), None);
    assert!(ep.controller().is_operator_held(3));
    assert_eq!(
        ep.controller_mut().set_out_of_service(99, true),
        Err(OperatorError::UnknownAgv(99))
    );
}
