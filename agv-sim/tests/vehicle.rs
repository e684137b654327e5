//! Tests of the vehicle integrator (agv_driver::vehicle): profile following,
//! watchdog braking, refused turns, physics clamps, the claim limit, and a
//! property test that arbitrary commands never break the vehicle's physics.

mod common;

use agv_driver::vehicle::{integrate, rest_state};
use agv_sim::monitor::{SafetyMonitor, ViolationKind};
use common::{Scripted, run_fleet};
use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::velocity_modes::{MVX, MXX, ModeChoice, Motion, VelocityMode, min_stop_distance};
use proptest::prelude::*;
use shm_types::{
    AgvCommand, AgvState, NONE_ID, command_flags, heading, state_flags, velocity_mode,
};

fn map() -> CoarseMap {
    CoarseMap::new_free("t", 12, 12).unwrap()
}

/// A command for `s` at `step`: heading `dir`, velocity `v`, claim up to `limit`.
fn cmd(s: &AgvState, step: u64, dir: Dir, v: u8, limit: GridId) -> AgvCommand {
    // The Mvv phase of velocity v whose remainder ends on a center from
    // where the vehicle will be (cruising at 5: phase 5 or 6).
    let along = if dir.delta().0 != 0 {
        s.y_cells
    } else {
        s.x_cells
    };
    let sign = if matches!(dir, Dir::Left | Dir::Up) {
        -1
    } else {
        1
    };
    let after = (sign * along - 5 + v as i32).rem_euclid(10) as u32;
    let phase = [5u8, 6]
        .into_iter()
        .filter(|_| v == 5)
        .find(|&p| {
            let m = Motion {
                mode: VelocityMode::Mvv,
                phase: p,
                velocity: 5,
            };
            (after + m.stop_distance()).is_multiple_of(10)
        })
        .unwrap_or(v.min(4));
    AgvCommand {
        step,
        agv_id: s.agv_id,
        advance_limit_node: limit,
        heading: dir.code(),
        target_velocity: v,
        velocity_mode: velocity_mode::MVV,
        mode_phase: phase,
        ..AgvCommand::default()
    }
}

/// Grid (5, col): the test lane.
fn lane(m: &CoarseMap, col: i32) -> GridId {
    m.id(5, col).unwrap()
}

/// The state after the next HR-step under the command to head right at
/// velocity `v` with the claim up to `limit`.
fn right(m: &CoarseMap, s: &AgvState, v: u8, limit: GridId) -> AgvState {
    let step = s.step + 1;
    integrate(m, s, Some(&cmd(s, step, Dir::Right, v, limit)), step)
}

/// Runs the watchdog (no commands) until rest; returns the velocities.
fn coast(map: &CoarseMap, mut s: AgvState) -> (AgvState, Vec<u8>) {
    let mut vs = vec![];
    for _ in 0..40 {
        let n = integrate(map, &s, None, s.step + 1);
        assert!(n.has_flag(state_flags::WATCHDOG));
        assert_eq!(n.velocity_mode, velocity_mode::BRAKE);
        assert_eq!(n.heading, s.heading, "watchdog keeps its heading");
        vs.push(n.velocity);
        s = n;
        if s.velocity == 0 {
            break;
        }
    }
    (s, vs)
}

/// AGV `agv` after `steps` HR-steps of Mvv (cruising at v = 5 from step 5)
/// from rest on the lane's first grid, heading right.
fn cruise(map: &CoarseMap, agv: u32, steps: u64) -> AgvState {
    let start = rest_state(map, agv, lane(map, 0), heading::RIGHT, 0);
    let mut a = [Scripted::new(
        Dir::Right,
        &[(Dir::Right, ModeChoice::Mvv), (Dir::Right, ModeChoice::Mvv)],
    )];
    a[0].script.extend([(Dir::Right, ModeChoice::Mvv); 8]);
    let h = run_fleet(map, vec![start], &mut a, steps);
    h.last().unwrap()[0]
}

#[test]
fn rest_state_is_localized_idle_on_the_center() {
    let m = map();
    let g = m.id(3, 4).unwrap();
    let s = rest_state(&m, 9, g, heading::DOWN, 17);
    assert_eq!((s.x_cells, s.y_cells), (45, 35));
    assert_eq!(s.last_node_id, g);
    assert_eq!(
        (s.agv_id, s.step, s.heading, s.velocity),
        (9, 17, heading::DOWN, 0)
    );
    assert_eq!(s.flags, state_flags::LOCALIZED);
    assert_eq!(s.velocity_mode, velocity_mode::IDLE);
    assert_eq!(s.task_id, NONE_ID);
}

#[test]
fn mvx_moves_exactly_one_grid() {
    let m = map();
    let start = rest_state(&m, 0, m.id(2, 2).unwrap(), heading::RIGHT, 0);
    let mut a = [Scripted::new(Dir::Right, &[(Dir::Right, ModeChoice::Mvx)])];
    let h = run_fleet(&m, vec![start], &mut a, 9);
    let vs: Vec<u8> = h.iter().map(|f| f[0].velocity).collect();
    assert_eq!(&vs[..8], &MVX[..]);
    let end = h[7][0];
    assert_eq!((end.x_cells, end.y_cells), (35, 25));
    assert_eq!(end.last_node_id, m.id(2, 3).unwrap());
    assert!(!end.has_flag(state_flags::DRIVING));
    assert!(h[3][0].has_flag(state_flags::DRIVING));
    assert_eq!(h[3][0].velocity_mode, velocity_mode::MVX);
    assert_eq!(h[3][0].mode_phase, 3);
    assert!(h.iter().all(|f| f[0].has_flag(state_flags::LOCALIZED)));
    assert_eq!(h[9][0].step, 9);
}

#[test]
fn mxx_moves_exactly_two_grids_then_turns() {
    let m = map();
    let start = rest_state(&m, 0, m.id(2, 2).unwrap(), heading::RIGHT, 0);
    let script = [(Dir::Right, ModeChoice::Mxx), (Dir::Down, ModeChoice::Mvx)];
    let mut a = [Scripted::new(Dir::Right, &script)];
    let h = run_fleet(&m, vec![start], &mut a, 17);
    let vs: Vec<u8> = h[..10].iter().map(|f| f[0].velocity).collect();
    assert_eq!(vs, MXX);
    assert_eq!(h[9][0].last_node_id, m.id(2, 4).unwrap());
    let end = h[16][0];
    assert_eq!(end.heading, heading::DOWN);
    assert_eq!(end.last_node_id, m.id(3, 4).unwrap());
    assert_eq!(end.velocity, 0);
}

#[test]
fn watchdog_brakes_from_cruise_to_a_center_and_holds() {
    let m = map();
    let s = cruise(&m, 0, 7);
    assert_eq!(s.velocity, 5);
    let (end, vs) = coast(&m, s);
    assert!(
        end.at_grid_center(),
        "stopped at {},{}",
        end.x_cells,
        end.y_cells
    );
    let mut prev = 5u8;
    for v in &vs {
        assert!(*v <= prev && prev - v <= 1, "{vs:?}");
        prev = *v;
    }
    let travelled = (end.x_cells - s.x_cells) as u32;
    assert!(travelled >= min_stop_distance(5) && travelled < min_stop_distance(5) + 10);
    let held = integrate(&m, &end, None, end.step + 1);
    assert_eq!((held.x_cells, held.velocity), (end.x_cells, 0));
    assert!(held.has_flag(state_flags::WATCHDOG));
}

#[test]
fn stale_or_foreign_commands_trip_the_watchdog() {
    let m = map();
    let s = cruise(&m, 4, 5);
    assert_eq!((s.x_cells, s.velocity), (20, 5), "on a grid boundary");
    let mut stale = cmd(&s, s.step, Dir::Right, 5, lane(&m, 9));
    let n = integrate(&m, &s, Some(&stale), s.step + 1);
    assert!(n.has_flag(state_flags::WATCHDOG));
    assert_eq!(n.velocity, 5, "brakes as late as possible: center at 35");
    stale.step = s.step + 1;
    stale.agv_id = 5;
    let n = integrate(&m, &s, Some(&stale), s.step + 1);
    assert!(n.has_flag(state_flags::WATCHDOG));
    stale.agv_id = 4;
    let n = integrate(&m, &s, Some(&stale), s.step + 1);
    assert!(!n.has_flag(state_flags::WATCHDOG));
    assert_eq!(n.velocity, 5);
    assert_eq!(n.velocity_mode, velocity_mode::MVV);
}

#[test]
fn turning_is_refused_while_moving_and_accepted_at_rest() {
    let m = map();
    let start = rest_state(&m, 0, lane(&m, 2), heading::RIGHT, 0);
    let c = cmd(&start, 1, Dir::Down, 1, m.id(6, 2).unwrap());
    let n = integrate(&m, &start, Some(&c), 1);
    assert_eq!(n.heading, heading::DOWN, "turn at rest accepted");
    assert_eq!((n.x_cells, n.y_cells, n.velocity), (25, 56, 1));
    let turn = cmd(&n, 2, Dir::Right, 2, lane(&m, 9));
    let t = integrate(&m, &n, Some(&turn), 2);
    assert_eq!(t.heading, heading::DOWN, "no turn while moving");
    assert!(t.has_flag(state_flags::WATCHDOG));
    assert_eq!((t.x_cells, t.y_cells, t.velocity), (25, 57, 1));
}

#[test]
fn physics_is_enforced_whatever_is_commanded() {
    let m = map();
    let start = rest_state(&m, 0, lane(&m, 0), heading::RIGHT, 0);
    let n = right(&m, &start, 5, lane(&m, 9));
    assert_eq!(n.velocity, 1, "|dv| <= 1");
    assert_eq!(
        n.velocity_mode,
        velocity_mode::BRAKE,
        "override is reported"
    );
    let s = cruise(&m, 0, 6);
    let n = right(&m, &s, 200, lane(&m, 9));
    assert_eq!(n.velocity, 5, "v <= 5");
    let n = right(&m, &s, 0, lane(&m, 9));
    assert_eq!(n.velocity, 4, "no braking harder than 1 per step");
}

#[test]
fn the_limit_is_never_passed() {
    let m = map();
    let mut s = rest_state(&m, 0, lane(&m, 0), heading::RIGHT, 0);
    for step in 1..40 {
        s = right(&m, &s, 5, lane(&m, 2));
        assert!(s.x_cells <= 25, "passed the limit at step {step}");
    }
    assert_eq!(
        (s.x_cells, s.velocity),
        (25, 0),
        "stops exactly at the limit"
    );
    assert_eq!(s.last_node_id, lane(&m, 2));
}

/// Cruises `steps` HR-steps, then commands v = 5 towards `limit` until
/// rest; returns (state at the first such command, end, velocities).
fn push_to(m: &CoarseMap, steps: u64, limit: GridId) -> (AgvState, AgvState, Vec<u8>) {
    let s = cruise(m, 0, steps);
    let mut cur = s;
    let mut vs = vec![];
    while vs.is_empty() || cur.velocity > 0 {
        cur = right(m, &cur, 5, limit);
        vs.push(cur.velocity);
        assert!(vs.len() < 20);
    }
    (s, cur, vs)
}

#[test]
fn a_tight_limit_is_met_exactly() {
    let m = map();
    let (s, end, vs) = push_to(&m, 6, lane(&m, 3));
    assert_eq!((s.velocity, s.x_cells), (5, 25));
    assert_eq!(vs, [4, 3, 2, 1, 0]);
    assert_eq!(end.x_cells, 35, "4+3+2+1 cells: exactly the limit");
    assert_eq!(end.velocity_mode, velocity_mode::IDLE);
}

#[test]
fn an_infeasible_limit_brakes_as_hard_as_allowed() {
    let m = map();
    let (s, end, vs) = push_to(&m, 7, lane(&m, 3));
    assert_eq!((s.velocity, s.x_cells), (5, 30));
    assert_eq!(
        vs[..4],
        [4, 3, 2, 1],
        "5 cells cannot absorb v = 5: hardest brake"
    );
    assert!(vs[4..].iter().all(|&v| v <= 1), "then it crawls: {vs:?}");
    assert_eq!(
        end.x_cells, 45,
        "it never rests between two centers: on to the next one, inside its stopping span"
    );
    // A limit already behind: hard brake too.
    let n = right(&m, &s, 5, lane(&m, 1));
    assert_eq!(n.velocity, 4);
    assert!(!n.has_flag(state_flags::WATCHDOG));
}

#[test]
fn unusable_commands_brake_without_panicking() {
    let m = map();
    let s = cruise(&m, 0, 6);
    let good = cmd(&s, s.step + 1, Dir::Right, 5, lane(&m, 9));
    for bad in [
        AgvCommand {
            advance_limit_node: NONE_ID,
            ..good
        },
        AgvCommand {
            advance_limit_node: m.id(6, 9).unwrap(),
            ..good
        },
        AgvCommand {
            heading: 77,
            ..good
        },
    ] {
        let n = integrate(&m, &s, Some(&bad), s.step + 1);
        assert!(n.has_flag(state_flags::WATCHDOG), "{bad:?}");
        assert_eq!(n.velocity, 4, "braking for the center 10 cells ahead");
    }
    let garbage = AgvState {
        heading: 9,
        velocity: 3,
        ..s
    };
    let n = integrate(&m, &garbage, Some(&good), s.step + 1);
    assert!(n.has_flag(state_flags::FAULT));
    assert_eq!((n.x_cells, n.velocity), (s.x_cells, 0));
}

#[test]
fn stop_and_pause_flags_brake_to_the_nearest_center() {
    let m = map();
    let s = cruise(&m, 0, 6);
    for (flag, state_bit) in [
        (command_flags::STOP, 0),
        (command_flags::PAUSE, state_flags::PAUSED),
    ] {
        let mut cur = s;
        for step in s.step + 1..s.step + 20 {
            let c = AgvCommand {
                flags: flag,
                ..cmd(&cur, step, Dir::Right, 5, lane(&m, 7))
            };
            cur = integrate(&m, &cur, Some(&c), step);
            assert!(!cur.has_flag(state_flags::WATCHDOG));
            assert_eq!(cur.flags & state_flags::PAUSED, state_bit);
        }
        assert_eq!(
            (cur.x_cells, cur.velocity),
            (35, 0),
            "nearest center reachable at v=5"
        );
        assert_eq!(cur.velocity_mode, velocity_mode::IDLE);
    }
}

/// Where a random command's claim ends.
#[derive(Debug, Clone, Copy)]
enum LimitPick {
    /// `k` grids from the last node along the commanded heading.
    Along(i32),
    /// Any grid id, usually off the line of travel, or garbage.
    Raw(u32),
}

fn any_limit() -> impl Strategy<Value = LimitPick> {
    prop_oneof![
        3 => (-1i32..6).prop_map(LimitPick::Along),
        1 => prop_oneof![0u32..144, Just(NONE_ID)].prop_map(LimitPick::Raw),
    ]
}

fn resolve(m: &CoarseMap, s: &AgvState, heading: u8, pick: LimitPick) -> GridId {
    match (pick, Dir::from_code(heading)) {
        (LimitPick::Along(k), Some(d)) => {
            let (r, c) = m.row_col(s.last_node_id);
            let (dr, dc) = d.delta();
            m.id(r + k * dr, c + k * dc).unwrap_or(NONE_ID)
        }
        (LimitPick::Along(_), None) => NONE_ID,
        (LimitPick::Raw(g), _) => g,
    }
}

fn any_command() -> impl Strategy<Value = (bool, u8, u8, LimitPick, u8)> {
    (
        prop::bool::weighted(0.85),
        prop_oneof![6 => 0u8..4, 1 => Just(9u8)],
        0u8..8,
        any_limit(),
        prop_oneof![
            8 => Just(0u8),
            1 => Just(command_flags::STOP),
            1 => Just(command_flags::PAUSE)
        ],
    )
}

proptest! {
    /// Whatever arrives (stale, garbage, conflicting), the vehicle keeps
    /// |dv| <= 1, v <= 5, moves exactly v cells along its heading, turns
    /// only at rest and never leaves the map. Stopping off a center is the
    /// one thing a bad command can cause (an infeasible limit).
    #[test]
    fn arbitrary_commands_never_break_vehicle_physics(cmds in prop::collection::vec(any_command(), 1..150)) {
        let m = map();
        let mut mon = SafetyMonitor::new(&m, 1);
        let mut s = rest_state(&m, 3, m.id(6, 6).unwrap(), heading::UP, 0);
        for (k, (fresh, h, v, pick, flags)) in cmds.into_iter().enumerate() {
            let step = k as u64 + 1;
            let c = AgvCommand {
                step: if fresh { step } else { step - 1 },
                agv_id: 3,
                advance_limit_node: resolve(&m, &s, h, pick),
                heading: h,
                target_velocity: v,
                flags,
                ..AgvCommand::default()
            };
            let n = integrate(&m, &s, Some(&c), step);
            let r = mon.check(&[s], &[n]);
            let other = r.violations().iter().filter(|x| x.kind != ViolationKind::StopOffCenter).count();
            prop_assert_eq!(other, 0, "{:?} -> {:?} under {:?}: {:?}", s, n, c, r.violations());
            prop_assert_eq!(r.counts.off_map, 0);
            s = n;
        }
    }
}
