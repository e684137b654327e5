//! Tests of the safety monitor (agv_sim::monitor): planted collisions,
//! swaps and corner clips within one step, near misses, every kinematic
//! rule, obstacles and the map boundary, agreement of the bucketed pair
//! search with a brute-force check, and zero violations for correct
//! velocity-mode driving.

mod common;

use agv_driver::vehicle::rest_state;
use agv_sim::monitor::{SafetyMonitor, StepReport, ViolationKind};
use common::{Scripted, run_fleet};
use hr_model::map::{CoarseMap, Dir};
use hr_model::velocity_modes::ModeChoice;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::{AgvState, heading};

fn free_map() -> CoarseMap {
    CoarseMap::new_free("t", 10, 10).unwrap()
}

/// The HR-step `prev -> next` as a fresh monitor on the free map sees it.
fn check(prev: &[AgvState], next: &[AgvState]) -> StepReport {
    SafetyMonitor::new(&free_map(), prev.len()).check(prev, next)
}

fn agv(id: u32, x: i32, y: i32, h: u8, v: u8, step: u64) -> AgvState {
    AgvState {
        step,
        agv_id: id,
        x_cells: x,
        y_cells: y,
        heading: h,
        velocity: v,
        ..AgvState::default()
    }
}

/// Moves a state by (dx, dy) at velocity v, one step later.
fn moved(s: &AgvState, dx: i32, dy: i32, v: u8) -> AgvState {
    AgvState {
        step: s.step + 1,
        x_cells: s.x_cells + dx,
        y_cells: s.y_cells + dy,
        velocity: v,
        ..*s
    }
}

#[test]
fn planted_collision_nine_cells_apart() {
    let prev = [agv(1, 25, 25, 1, 0, 0), agv(2, 34, 25, 1, 0, 0)];
    let r = check(&prev, &prev);
    assert_eq!(r.counts.collisions, 1);
    let c = r.violations()[0];
    assert_eq!((c.kind, c.agv, c.other), (ViolationKind::Collision, 1, 2));
}

#[test]
fn exactly_one_grid_apart_is_a_near_miss_not_a_collision() {
    let prev = [
        agv(1, 25, 25, 1, 2, 0),
        agv(2, 35, 25, 1, 2, 0),
        agv(3, 25, 35, 1, 2, 0),
        agv(4, 35, 35, 1, 2, 0),
    ];
    let next: Vec<_> = prev.iter().map(|s| moved(s, 2, 0, 2)).collect();
    let r = check(&prev, &next);
    assert!(r.is_clean(), "{:?}", r.violations());
}

#[test]
fn swap_through_each_other_within_one_step_is_caught() {
    let prev = [agv(1, 25, 25, 1, 5, 0), agv(2, 35, 25, 3, 5, 0)];
    // Each jumps a whole grid: the end points are as far apart as the start.
    let next = [moved(&prev[0], 10, 0, 5), moved(&prev[1], -10, 0, 5)];
    let r = check(&prev, &next);
    assert_eq!(r.counts.collisions, 1);
    assert_eq!(r.recorded(ViolationKind::Collision), 1);
    assert!(r.counts.kinematic_violations >= 2, "10 cells at v = 5");
}

#[test]
fn corner_clip_at_legal_speed_is_caught_between_the_end_points() {
    // A cruises right on row 2, B cruises down column 1; both end points
    // are more than a grid apart, but at t = 0.6 the centers are sqrt(98).
    let prev = [
        agv(1, 19, 25, heading::RIGHT, 5, 0),
        agv(2, 15, 15, heading::DOWN, 5, 0),
    ];
    let next = [moved(&prev[0], 5, 0, 5), moved(&prev[1], 0, 5, 5)];
    let d2 = |a: &AgvState, b: &AgvState| {
        let (dx, dy) = (a.x_cells - b.x_cells, a.y_cells - b.y_cells);
        dx * dx + dy * dy
    };
    assert!(d2(&prev[0], &prev[1]) >= 100 && d2(&next[0], &next[1]) >= 100);
    let r = check(&prev, &next);
    assert_eq!(r.counts.collisions, 1);
    assert_eq!(r.counts.kinematic_violations, 0);
}

#[test]
fn each_colliding_pair_counts_once() {
    // At rest, each less than a grid from the other two.
    let s = [(7, 55, 55), (8, 60, 55), (9, 55, 60)].map(|(id, x, y)| agv(id, x, y, 0, 0, 0));
    let r = check(&s, &s);
    assert_eq!(r.counts.collisions, 3);
    let mut pairs: Vec<_> = r.violations().iter().map(|v| (v.agv, v.other)).collect();
    pairs.sort();
    assert_eq!(pairs, vec![(7, 8), (7, 9), (8, 9)]);
}

/// Checks one planted single-AGV transition for exactly one `kind`.
fn expect_only(prev: AgvState, next: AgvState, kind: ViolationKind) {
    let r = check(&[prev], &[next]);
    let kinds: Vec<_> = r.violations().iter().map(|v| v.kind).collect();
    assert_eq!(kinds, vec![kind], "{prev:?} -> {next:?}");
    assert_eq!(r.counts.kinematic_violations, 1);
    assert!(kind.is_kinematic());
}

#[test]
fn every_kinematic_rule_is_enforced() {
    let cruising = agv(1, 45, 45, heading::RIGHT, 5, 0);
    expect_only(
        cruising,
        moved(&cruising, 6, 0, 6),
        ViolationKind::OverSpeed,
    );
    let slow = agv(1, 45, 45, heading::RIGHT, 1, 0);
    expect_only(slow, moved(&slow, 3, 0, 3), ViolationKind::Acceleration);
    expect_only(
        slow,
        moved(&slow, 2, 0, 1),
        ViolationKind::DisplacementMismatch,
    );
    expect_only(
        slow,
        moved(&slow, -1, 0, 1),
        ViolationKind::DisplacementMismatch,
    );
    expect_only(slow, moved(&slow, 1, 1, 1), ViolationKind::OffAxisMotion);
    expect_only(slow, moved(&slow, 0, 1, 1), ViolationKind::OffAxisMotion);
    let turned = AgvState {
        heading: heading::DOWN,
        ..moved(&slow, 0, 1, 1)
    };
    expect_only(slow, turned, ViolationKind::TurnWhileMoving);
    let off = agv(1, 47, 45, heading::RIGHT, 1, 0);
    expect_only(off, moved(&off, 0, 0, 0), ViolationKind::StopOffCenter);
}

#[test]
fn legal_transitions_are_clean() {
    let mut m = SafetyMonitor::new(&free_map(), 1);
    let rest = agv(1, 45, 45, heading::RIGHT, 0, 0);
    let turn_and_go = AgvState {
        heading: heading::UP,
        ..moved(&rest, 0, -1, 1)
    };
    let still_off_center = agv(1, 47, 45, heading::RIGHT, 0, 0);
    for (p, n) in [
        (rest, moved(&rest, 0, 0, 0)),
        (rest, turn_and_go),
        (still_off_center, moved(&still_off_center, 0, 0, 0)),
    ] {
        let r = m.check(&[p], &[n]);
        assert!(r.is_clean(), "{p:?} -> {n:?}: {:?}", r.violations());
    }
    assert_eq!(m.steps_checked(), 3);
}

#[test]
fn entering_an_obstacle_is_caught_during_the_motion() {
    let mut map = free_map();
    map.set_blocked(map.id(4, 5).unwrap(), true);
    let mut m = SafetyMonitor::new(&map, 1);
    // Obstacle grid (4, 5) spans y in 40..50. From y = 55 up 5 cells the
    // center ends at y = 50, still row 5: clean. From y = 50 up 4 it enters.
    let a = agv(1, 55, 55, heading::UP, 4, 0);
    let r = m.check(&[a], &[moved(&a, 0, -5, 5)]);
    assert_eq!(r.counts.obstacle_hits, 0, "{:?}", r.violations());
    let b = agv(1, 55, 50, heading::UP, 5, 0);
    let r = m.check(&[b], &[moved(&b, 0, -4, 4)]);
    assert_eq!(r.counts.obstacle_hits, 1);
    assert_eq!(r.violations()[0].kind, ViolationKind::ObstacleHit);
}

#[test]
fn leaving_the_map_is_caught() {
    let mut m = SafetyMonitor::new(&free_map(), 1);
    let a = agv(1, 2, 45, heading::LEFT, 3, 0);
    let r = m.check(&[a], &[moved(&a, -3, 0, 3)]);
    assert_eq!(r.counts.off_map, 1);
    assert_eq!(r.counts.kinematic_violations, 0);
    let b = agv(1, 97, 45, heading::RIGHT, 3, 0);
    let r = m.check(&[b], &[moved(&b, 3, 0, 3)]);
    assert_eq!(r.counts.off_map, 1);
    assert_eq!(m.totals().off_map, 2);
}

#[test]
fn mismatched_inputs_are_counted_not_panicking() {
    let mut m = SafetyMonitor::new(&free_map(), 2);
    let a = [agv(1, 15, 15, 0, 0, 0), agv(2, 55, 55, 0, 0, 0)];
    let r = m.check(&a, &a[..1]);
    assert_eq!(r.counts.input_errors, 1);
    let swapped = [a[1], a[0]];
    let r = m.check(&a, &swapped);
    assert_eq!(r.counts.input_errors, 2);
    assert_eq!(r.counts.collisions, 0);
    assert_eq!(m.totals().input_errors, 3);
}

/// Float closest approach for the brute-force reference.
fn min_dist2(p: &AgvState, q: &AgvState, a: &AgvState, b: &AgvState) -> f64 {
    let (px, py) = (
        (p.x_cells - a.x_cells) as f64,
        (p.y_cells - a.y_cells) as f64,
    );
    let dx = ((q.x_cells - p.x_cells) - (b.x_cells - a.x_cells)) as f64;
    let dy = ((q.y_cells - p.y_cells) - (b.y_cells - a.y_cells)) as f64;
    let dd = dx * dx + dy * dy;
    let t = if dd == 0.0 {
        0.0
    } else {
        (-(px * dx + py * dy) / dd).clamp(0.0, 1.0)
    };
    let (ex, ey) = (px + t * dx, py + t * dy);
    ex * ex + ey * ey
}

#[test]
fn bucketed_search_agrees_with_brute_force() {
    let map = CoarseMap::new_free("big", 40, 40).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for round in 0..20 {
        let n = 600;
        let mut mon = SafetyMonitor::new(&map, n);
        let prev: Vec<AgvState> = (0..n as u32)
            .map(|id| {
                let (x, y) = (rng.random_range(0..400), rng.random_range(0..400));
                agv(
                    id,
                    x,
                    y,
                    rng.random_range(0..4),
                    rng.random_range(0..6),
                    round,
                )
            })
            .collect();
        let next: Vec<AgvState> = prev
            .iter()
            .map(|s| {
                // Mostly legal-size motions, some implausible jumps (strays).
                let r = if rng.random_bool(0.05) { 30 } else { 5 };
                moved(s, rng.random_range(-r..=r), rng.random_range(-r..=r), 0)
            })
            .collect();
        let (mut sure, mut maybe) = (0u64, 0u64);
        for i in 0..n {
            for j in i + 1..n {
                let d = min_dist2(&prev[i], &next[i], &prev[j], &next[j]);
                sure += (d < 100.0 - 1e-6) as u64;
                maybe += (d < 100.0 + 1e-6) as u64;
            }
        }
        let got = mon.check(&prev, &next).counts.collisions;
        assert!(
            sure <= got && got <= maybe,
            "round {round}: {sure} <= {got} <= {maybe}"
        );
        assert!(sure > 0, "the random fleet is dense enough to collide");
    }
}

#[test]
fn a_large_fleet_at_rest_is_clean() {
    let map = CoarseMap::new_free("huge", 200, 200).unwrap();
    let fleet: Vec<AgvState> = (0..10_000u32)
        .map(|i| {
            let g = map.id((i / 100 * 2) as i32, (i % 100 * 2) as i32).unwrap();
            rest_state(&map, i, g, heading::UP, 0)
        })
        .collect();
    let mut mon = SafetyMonitor::new(&map, fleet.len());
    // Timing lives in benchmarks; here only the result.
    for _ in 0..10 {
        assert!(mon.check(&fleet, &fleet).is_clean());
    }
    assert_eq!(mon.steps_checked(), 10);
}

#[test]
fn correct_mode_driving_has_zero_violations() {
    let map = free_map();
    let script_mvx = [
        (Dir::Right, ModeChoice::Mvx),
        (Dir::Down, ModeChoice::Mvx),
        (Dir::Left, ModeChoice::Mvx),
    ];
    let script_mxx = [(Dir::Right, ModeChoice::Mxx), (Dir::Up, ModeChoice::Mxx)];
    let mut script_mvv = vec![(Dir::Right, ModeChoice::Mvv); 4];
    script_mvv.push((Dir::Right, ModeChoice::Stop));
    script_mvv.push((Dir::Left, ModeChoice::Mvv));
    script_mvv.push((Dir::Left, ModeChoice::Stop));
    let mut agents = [
        Scripted::new(Dir::Right, &script_mvx),
        Scripted::new(Dir::Right, &script_mxx),
        Scripted::new(Dir::Right, &script_mvv),
    ];
    let start = vec![
        rest_state(&map, 0, map.id(1, 0).unwrap(), heading::RIGHT, 0),
        rest_state(&map, 1, map.id(5, 0).unwrap(), heading::RIGHT, 0),
        rest_state(&map, 2, map.id(8, 0).unwrap(), heading::RIGHT, 0),
    ];
    let history = run_fleet(&map, start, &mut agents, 80);
    let mut mon = SafetyMonitor::new(&map, 3);
    for w in history.windows(2) {
        let r = mon.check(&w[0], &w[1]);
        assert!(r.is_clean(), "step {}: {:?}", w[1][0].step, r.violations());
    }
    assert!(mon.totals().is_clean());
    let end = history.last().unwrap();
    assert_eq!(end[0].last_node_id, map.id(2, 0).unwrap());
    assert_eq!(end[1].last_node_id, map.id(3, 2).unwrap());
    assert!(end.iter().all(|s| s.velocity == 0 && s.at_grid_center()));
    let moved_far = end[2].last_node_id != map.id(8, 0).unwrap();
    assert!(moved_far || history.iter().any(|f| f[2].velocity == 5));
}

#[test]
fn unobserved_motion_skips_kinematics_but_not_collisions() {
    let mut m = SafetyMonitor::new(&free_map(), 2);
    // AGV 1 "jumps" 30 cells at v = 0 (its driver was lost in between):
    // a kinematic violation if observed, none if not.
    let prev = [agv(1, 25, 25, 1, 0, 0), agv(2, 85, 85, 1, 0, 0)];
    let next = [moved(&prev[0], 30, 0, 0), moved(&prev[1], 0, 0, 0)];
    assert!(m.check(&prev, &next).counts.kinematic_violations > 0);
    let r = m.check_observed(&prev, &next, &[false, true]);
    assert_eq!(r.counts.kinematic_violations, 0);
    assert!(r.is_clean());
    // Unobserved is not unchecked: a parked disc 5 cells from another collides.
    let close = [agv(1, 25, 25, 1, 0, 0), agv(2, 30, 25, 1, 0, 0)];
    let r = m.check_observed(&close, &close, &[false, false]);
    assert_eq!(r.counts.collisions, 1);
}
