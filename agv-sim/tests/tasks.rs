//! Tests of the task sources (agv_sim::tasks): one-shot assignment and the
//! lifelong pick-up -> drop-off stream, whose ledger must balance
//! (`issued == completed + in_progress`) under any completion order.

use agv_sim::tasks::{Arrival, LifelongConfig, LifelongTasks, OneShotTasks, TaskError, TaskSource};
use hr_model::map::{CoarseMap, GridId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashSet;

fn map() -> CoarseMap {
    let mut m = CoarseMap::new_free("w", 20, 10).unwrap();
    m.set_blocked(m.id(5, 5).unwrap(), true);
    m
}

#[test]
fn one_shot_gives_each_agv_its_goal_once() {
    let m = map();
    let pairs = [(0, 19), (20, 39), (40, 41)];
    let mut src = OneShotTasks::new(&m, pairs).unwrap();
    assert_eq!(src.starts(), &[0, 20, 40]);
    assert_eq!(src.len(), 3);
    for agv in 0..3u32 {
        let t = src.assign(agv, 0).unwrap().unwrap();
        assert_eq!((t.id, t.pickup, t.goal), (agv, None, pairs[agv as usize].1));
        assert_eq!(src.target(agv), Some(t.goal));
    }
    assert_eq!(
        src.assign(1, 0),
        Err(TaskError::AgvBusy { agv: 1, task: 1 })
    );
    assert_eq!(src.assign(3, 0), Err(TaskError::UnknownAgv(3)));
    assert_eq!(src.arrive(0, 18, 5), Arrival::NotTarget);
    assert!(matches!(src.arrive(0, 19, 9), Arrival::Completed(t) if t.goal == 19));
    assert_eq!(src.arrive(0, 19, 10), Arrival::Idle);
    assert_eq!(src.assign(0, 10), Ok(None), "one-shot: no second task");
    let l = src.ledger();
    assert_eq!(
        (l.issued, l.completed, l.in_progress, l.remaining),
        (3, 1, 2, 0)
    );
    assert!(l.is_consistent());
    assert_eq!(src.completed()[0].completed_at, 9);
    assert!(!src.is_finished());
    src.arrive(1, 39, 11);
    src.arrive(2, 41, 12);
    assert!(src.is_finished());
}

#[test]
fn bad_points_are_rejected() {
    let m = map();
    let blocked = m.id(5, 5).unwrap();
    assert_eq!(
        OneShotTasks::new(&m, [(0, blocked)]).err(),
        Some(TaskError::BadPoint {
            what: "goal",
            grid: blocked
        })
    );
    assert!(OneShotTasks::new(&m, [(10_000, 1)]).is_err());
    let cfg = LifelongConfig::default();
    assert_eq!(
        LifelongTasks::new(&m, &[], &[1], 2, cfg).err(),
        Some(TaskError::NoPoints("pick-up"))
    );
    assert!(LifelongTasks::new(&m, &[1], &[blocked], 2, cfg).is_err());
}

fn stations(m: &CoarseMap) -> (Vec<GridId>, Vec<GridId>) {
    let pickups = (0..20).map(|c| m.id(0, c).unwrap()).collect();
    let dropoffs = (0..20).map(|c| m.id(9, c).unwrap()).collect();
    (pickups, dropoffs)
}

/// Drives a lifelong source with AGVs finishing their legs in random
/// order; checks the ledger at every event. Returns the source.
fn run_random(seed: u64, agents: u32, total: u32) -> LifelongTasks {
    let m = map();
    let (p, d) = stations(&m);
    let cfg = LifelongConfig {
        total_tasks: total,
        seed,
    };
    let mut src = LifelongTasks::new(&m, &p, &d, agents as usize, cfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xabc);
    for a in 0..agents {
        src.assign(a, 0).unwrap();
    }
    let mut step = 0;
    while !src.is_finished() {
        step += 1;
        assert!(step < 50 * total as u64, "stream stalled");
        let a = rng.random_range(0..agents);
        let Some(target) = src.target(a) else {
            continue;
        };
        // Sometimes the AGV rests somewhere else: must not count.
        let grid = if rng.random_bool(0.2) {
            target ^ 1
        } else {
            target
        };
        match src.arrive(a, grid, step) {
            Arrival::Completed(_) => {
                src.assign(a, step).unwrap();
            }
            Arrival::PickedUp(t) => assert_eq!(src.target(a), Some(t.goal)),
            Arrival::NotTarget => assert_ne!(grid, target),
            Arrival::Idle => panic!("AGV {a} had a target"),
        }
        let l = src.ledger();
        assert!(l.is_consistent(), "{l:?}");
        assert_eq!(l.issued + l.remaining, total as u64);
    }
    src
}

#[test]
fn lifelong_ledger_balances_under_random_completion_orders() {
    for seed in 0..5 {
        let src = run_random(seed, 13, 800);
        let l = src.ledger();
        assert_eq!(
            (l.issued, l.completed, l.in_progress, l.remaining),
            (800, 800, 0, 0)
        );
        let ids: HashSet<u32> = src.completed().iter().map(|c| c.task.id).collect();
        assert_eq!(ids.len(), 800, "every task completed exactly once");
        for c in src.completed() {
            let picked = c.picked_at.expect("lifelong tasks visit the pick-up");
            assert!(c.issued_at <= picked && picked <= c.completed_at);
            assert!(c.task.pickup.is_some_and(|p| p < 20), "pick-ups are row 0");
            assert!(c.task.goal >= 180, "drop-offs are row 9");
        }
    }
}

#[test]
fn lifelong_default_is_fifteen_thousand_and_seeded() {
    assert_eq!(LifelongConfig::default().total_tasks, 15_000);
    let a: Vec<_> = run_random(3, 7, 300)
        .completed()
        .iter()
        .map(|c| c.task)
        .collect();
    let b: Vec<_> = run_random(3, 7, 300)
        .completed()
        .iter()
        .map(|c| c.task)
        .collect();
    assert_eq!(a, b, "same seed, same stream");
    let c: Vec<_> = run_random(4, 7, 300)
        .completed()
        .iter()
        .map(|c| c.task)
        .collect();
    assert_ne!(a, c);
}

#[test]
fn busy_pickups_are_avoided_while_others_are_free() {
    let m = map();
    let (p, d) = stations(&m);
    let cfg = LifelongConfig {
        total_tasks: 100,
        seed: 1,
    };
    // 20 pick-ups, 20 AGVs: all can be served by distinct points.
    let mut src = LifelongTasks::new(&m, &p, &d, 20, cfg).unwrap();
    let tasks: Vec<_> = (0..20)
        .map(|a| src.assign(a, 0).unwrap().unwrap())
        .collect();
    let pick: HashSet<_> = tasks.iter().map(|t| t.pickup.unwrap()).collect();
    let drop: HashSet<_> = tasks.iter().map(|t| t.goal).collect();
    assert_eq!((pick.len(), drop.len()), (20, 20));
    assert!(p.iter().all(|&g| src.is_busy(g)));
    // Reaching a pick-up frees that station for the next task.
    let first = tasks[0].pickup.unwrap();
    assert!(matches!(src.arrive(0, first, 3), Arrival::PickedUp(_)));
    assert!(!src.is_busy(first));
    assert!(matches!(
        src.arrive(0, tasks[0].goal, 7),
        Arrival::Completed(_)
    ));
    let next = src.assign(0, 7).unwrap().unwrap();
    assert_eq!(next.pickup, Some(first), "the only free pick-up");
    assert_eq!(next.goal, tasks[0].goal, "the only free drop-off");
}

#[test]
fn lifelong_stream_ends_after_total_tasks() {
    let m = map();
    let cfg = LifelongConfig {
        total_tasks: 2,
        seed: 9,
    };
    let mut src = LifelongTasks::new(&m, &[3], &[199], 3, cfg).unwrap();
    assert!(src.assign(0, 0).unwrap().is_some());
    assert!(
        src.assign(1, 0).unwrap().is_some(),
        "all busy: still assigned"
    );
    assert_eq!(src.assign(2, 0), Ok(None));
    assert_eq!(src.ledger().remaining, 0);
    assert_eq!(src.target(2), None);
    assert_eq!(src.arrive(2, 3, 1), Arrival::Idle);
    assert_eq!(src.arrive(77, 3, 1), Arrival::Idle);
}
