//! Platoon following ([`controller::follow`]) in a whole episode: a queue
//! in a one-wide corridor moves off with its followers granted their
//! leaders' grids early, faster than with following off, and the safety
//! monitor sees nothing at any HR-step, with the vehicles late, the states
//! stale and the fleet split over drivers. A queue round a corner turns in
//! behind its leaders there, as safely.

use agv_sim::runner::{Episode, EpisodeLimits, EpisodeReport};
use agv_sim::tasks::OneShotTasks;
use controller::dvc::{Controller, ControllerConfig, FOLLOW_MAX_LATENCY, Following, Scheduler};
use hr_model::map::{CoarseMap, GridId};

/// `n` AGVs queued at the west end of a corridor of `len` grids, each
/// going `len - n` grids east, order kept.
fn queue(len: u32, n: u32) -> (CoarseMap, Vec<(GridId, GridId)>) {
    let map = CoarseMap::new_free("corridor", len, 1).unwrap();
    let pairs = (0..n).map(|k| (k, k + len - n)).collect();
    (map, pairs)
}

/// `n` AGVs queued along the top row of an L-shaped corridor, `len` grids
/// each way, each going round the corner and down the right column, order
/// kept: every one stops on the corner to turn, and the next one waits
/// for that grid from the side.
fn round_the_corner(len: u32, n: u32) -> (CoarseMap, Vec<(GridId, GridId)>) {
    let blocked = (0..len * len)
        .map(|g| g >= len && g % len != len - 1)
        .collect();
    let map = CoarseMap::from_blocked("corner", len, len, blocked).unwrap();
    let pairs = (0..n).map(|k| (k, (len - n + k) * len + len - 1)).collect();
    (map, pairs)
}

fn run(following: Following, latency: u32, s: Scheduler) -> EpisodeReport {
    run_on(queue(24, 8), following, latency, s)
}

fn run_on(
    (map, pairs): (CoarseMap, Vec<(GridId, GridId)>),
    following: Following,
    latency: u32,
    s: Scheduler,
) -> EpisodeReport {
    let config = ControllerConfig {
        scheduler: s,
        following,
        command_latency_steps: latency,
        ..ControllerConfig::default()
    };
    let ctl = Controller::builder(map.clone(), pairs.len())
        .config(config)
        .build()
        .unwrap();
    let mut tasks = OneShotTasks::new(&map, pairs.iter().copied()).unwrap();
    let starts: Vec<GridId> = pairs.iter().map(|p| p.0).collect();
    let ep = Episode::new(ctl, &starts, &mut tasks, true).unwrap();
    let limits = EpisodeLimits {
        max_steps: 2_000,
        endurance_steps: 2_000,
    };
    let r = ep.run(limits).unwrap();
    assert!(r.safety.is_clean(), "{following:?}: {:?}", r.safety);
    assert_eq!(r.success, pairs.len(), "{following:?}: all home");
    assert_eq!(r.claim_conflicts, 0, "{following:?}");
    r
}

/// Flowtime with following below flowtime without.
fn assert_sooner(on: &EpisodeReport, off: &EpisodeReport, what: &str) {
    assert!(
        on.flowtime_steps < off.flowtime_steps,
        "{what}: flowtime {} with following, {} without",
        on.flowtime_steps,
        off.flowtime_steps
    );
}

#[test]
fn a_corridor_queue_moves_off_sooner_with_following() {
    for s in [Scheduler::Asy, Scheduler::Alt] {
        for latency in 0..=FOLLOW_MAX_LATENCY {
            let on = run(Following::WithinDrivers(1), latency, s);
            let off = run(Following::Off, latency, s);
            assert!(on.followed > 0, "{s} K={latency}: followers were granted");
            assert_eq!(off.followed, 0);
            assert_sooner(&on, &off, &format!("{s} K={latency}"));
        }
    }
}

#[test]
fn a_queue_round_a_corner_turns_in_behind_its_leaders() {
    for s in [Scheduler::Asy, Scheduler::Alt] {
        for latency in 0..=FOLLOW_MAX_LATENCY {
            let on = run_on(
                round_the_corner(12, 6),
                Following::WithinDrivers(1),
                latency,
                s,
            );
            let off = run_on(round_the_corner(12, 6), Following::Off, latency, s);
            // One HR-step of latency leaves the follower a one-step window
            // (the leader's last before its next center), which this queue
            // misses; only the safety checks of `run_on` apply then.
            if latency > 0 {
                continue;
            }
            assert!(on.turned_in > 0, "{s}: nobody turned in");
            assert_eq!(off.turned_in, 0);
            assert_sooner(&on, &off, &s.to_string());
        }
    }
}

#[test]
fn above_the_latency_limit_nobody_follows() {
    let r = run(
        Following::WithinDrivers(1),
        FOLLOW_MAX_LATENCY + 1,
        Scheduler::Asy,
    );
    assert_eq!(r.followed, 0);
    assert_eq!(r.turned_in, 0);
}

#[test]
fn following_stops_at_a_driver_boundary() {
    // Eight AGVs on two drivers: 0..4 and 4..8. Only pairs within one
    // follow; the pair (3, 4) across the boundary waits for the claim.
    let within = run(Following::WithinDrivers(1), 1, Scheduler::Asy);
    let split = run(Following::WithinDrivers(2), 1, Scheduler::Asy);
    let alone = run(Following::WithinDrivers(8), 1, Scheduler::Asy);
    assert!(split.followed > 0 && split.followed < within.followed);
    assert_eq!(alone.followed, 0, "one AGV per driver: nobody follows");
}
