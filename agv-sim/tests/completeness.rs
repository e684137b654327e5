//! Completeness in tight spaces: small dense instances that only a
//! coordinated fleet solves (corridor swaps through a side pocket, rings
//! that must rotate through their one gap, a dead-end bay full of AGVs that
//! must empty while others want in, two crowds swapping rooms through one
//! door). Every instance that a fleet without
//! swaps in place can solve at all ([`solvable`]) must end with every AGV
//! home within a stated bound, with the safety monitor clean over every
//! HR-step, for the greedy and the learned policy ranking.

use agv_sim::runner::{Episode, EpisodeLimits};
use agv_sim::tasks::{Arrival, Completion, Ledger, OneShotTasks, Task, TaskError, TaskSource};
use controller::dvc::{Controller, ControllerConfig, Scheduler};
use controller::policy::fallback::FALLBACK_AFTER;
use controller::policy::{GreedyGuidancePolicy, LearnedPolicy, LearnedWithFallback, MacroPolicy};
use hr_model::map::{CoarseMap, GridId};
use hr_model::solvable::solvable;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A map and one (start, goal) pair per AGV.
type Instance = (CoarseMap, Vec<(GridId, GridId)>);

/// HR-steps every instance must finish within: generous against the
/// kinematic bound of these maps (a few hundred), far below "never".
const BOUND: u64 = 6_000;

fn policy(learned: bool, agents: usize) -> Box<dyn MacroPolicy> {
    if learned {
        let net = LearnedPolicy::load_default(agents).expect("shipped weights");
        Box::new(LearnedWithFallback::new(net, FALLBACK_AFTER))
    } else {
        Box::new(GreedyGuidancePolicy::new())
    }
}

/// Runs one instance to the end: an error naming it unless every AGV
/// arrived within [`BOUND`] with nothing seen by the monitor.
fn solve(
    name: &str,
    map: &CoarseMap,
    pairs: &[(GridId, GridId)],
    learned: bool,
    s: Scheduler,
) -> Result<(), String> {
    let n = pairs.len();
    let config = ControllerConfig {
        scheduler: s,
        ..ControllerConfig::default()
    };
    let ctl = Controller::builder(map.clone(), n)
        .config(config)
        .policy(policy(learned, n))
        .build()
        .unwrap();
    let mut tasks = OneShotTasks::new(map, pairs.iter().copied()).unwrap();
    let starts: Vec<GridId> = pairs.iter().map(|p| p.0).collect();
    let ep = Episode::new(ctl, &starts, &mut tasks, true).unwrap();
    let limits = EpisodeLimits {
        max_steps: BOUND,
        endurance_steps: BOUND,
    };
    let r = ep.run(limits).unwrap();
    let what = format!("{name} ({} AGVs, learned {learned}, {s})", n);
    if !r.safety.is_clean() {
        return Err(format!("{what}: {:?}", r.safety));
    }
    if r.success != n {
        return Err(format!(
            "{what}: {} of {n} home after {} HR-steps",
            r.success, r.steps
        ));
    }
    Ok(())
}

fn map_from(rows: &[&str]) -> CoarseMap {
    let h = rows.len() as u32;
    let w = rows[0].len() as u32;
    let blocked = rows
        .iter()
        .flat_map(|r| r.bytes().map(|b| b == b'#'))
        .collect();
    CoarseMap::from_blocked("t", w, h, blocked).unwrap()
}

/// A corridor of `len` grids with a one-grid pocket above grid `pocket`;
/// AGVs start at its ends (and inside) and must pass each other.
fn corridor_swap(rng: &mut ChaCha8Rng) -> Instance {
    let len = rng.random_range(5..=11u32);
    let pocket = rng.random_range(1..len - 1);
    let mut top = vec![b'#'; len as usize];
    top[pocket as usize] = b'.';
    let top = String::from_utf8(top).unwrap();
    let bottom = ".".repeat(len as usize);
    let map = map_from(&[&top, &bottom]);
    let g = |c: u32| map.id(1, c as i32).unwrap();
    // Two or three AGVs from the left, one from the right, all crossing.
    let left = rng.random_range(1..=2u32);
    let mut pairs: Vec<(GridId, GridId)> = (0..left).map(|k| (g(k), g(len - 1 - k))).collect();
    pairs.push((g(len - 1), g(0)));
    if left == 1 && len >= 7 {
        pairs.push((g(len - 2), g(1)));
    }
    (map, pairs)
}

/// The ring of an `w` x `h` room's border, full but for one gap; every AGV
/// must move `shift` grids along it.
fn ring_rotation(rng: &mut ChaCha8Rng) -> Instance {
    let (w, h) = (rng.random_range(3..=5u32), rng.random_range(3..=4u32));
    let rows: Vec<String> = (0..h)
        .map(|r| {
            (0..w)
                .map(|c| {
                    let border = r == 0 || c == 0 || r == h - 1 || c == w - 1;
                    if border { '.' } else { '#' }
                })
                .collect()
        })
        .collect();
    let rows: Vec<&str> = rows.iter().map(|s| s.as_str()).collect();
    let map = map_from(&rows);
    // The ring in order, clockwise from the top-left corner.
    let mut ring = Vec::new();
    ring.extend((0..w).map(|c| (0, c)));
    ring.extend((1..h).map(|r| (r, w - 1)));
    ring.extend((0..w - 1).rev().map(|c| (h - 1, c)));
    ring.extend((1..h - 1).rev().map(|r| (r, 0)));
    let ids: Vec<GridId> = ring
        .iter()
        .map(|&(r, c)| map.id(r as i32, c as i32).unwrap())
        .collect();
    let gap = rng.random_range(0..ids.len());
    let shift = rng.random_range(1..ids.len());
    let pairs = (0..ids.len())
        .filter(|&k| k != gap)
        .map(|k| (ids[k], ids[(k + shift) % ids.len()]))
        .filter(|&(s, g)| s != g)
        .collect::<Vec<_>>();
    // Goals must be distinct grids: rotating the occupied set by `shift`
    // moves the gap too, so every goal is another AGV's start or the gap.
    (map, pairs)
}

/// A dead-end bay of `depth` grids off a small open room, full of AGVs that
/// must leave, and AGVs in the room that must go into the bay.
fn dead_end_bay(rng: &mut ChaCha8Rng) -> Instance {
    let depth = rng.random_range(3..=6usize);
    let room = 5usize;
    // Room on the left (room x room), the bay leaves from its middle row.
    let width = room + depth;
    let rows: Vec<String> = (0..room)
        .map(|r| {
            (0..width)
                .map(|c| if c < room || r == room / 2 { '.' } else { '#' })
                .collect()
        })
        .collect();
    let rows: Vec<&str> = rows.iter().map(|s| s.as_str()).collect();
    let map = map_from(&rows);
    let bay: Vec<GridId> = (room..width)
        .map(|c| map.id((room / 2) as i32, c as i32).unwrap())
        .collect();
    let mut free: Vec<GridId> = (0..room * room)
        .map(|k| map.id((k / room) as i32, (k % room) as i32).unwrap())
        .collect();
    free.shuffle(rng);
    let inbound = rng.random_range(1..=depth.min(3));
    let mut pairs: Vec<(GridId, GridId)> = bay.iter().map(|&b| (b, free.pop().unwrap())).collect();
    // The deepest grids of the bay are the inbound AGVs' goals.
    for k in 0..inbound {
        pairs.push((free.pop().unwrap(), bay[depth - 1 - k]));
    }
    (map, pairs)
}

/// Two `room` x `room` rooms side by side, the wall between them open at
/// one door; a crowd in each room goes to the other one, both ways at once
/// through the door ([`controller::door_flow`]).
fn rooms_through_one_door(rng: &mut ChaCha8Rng) -> Instance {
    let room = rng.random_range(4..=5usize);
    let door = rng.random_range(0..room);
    let rows: Vec<String> = (0..room)
        .map(|r| {
            (0..2 * room + 1)
                .map(|c| if c == room && r != door { '#' } else { '.' })
                .collect()
        })
        .collect();
    let rows: Vec<&str> = rows.iter().map(|s| s.as_str()).collect();
    let map = map_from(&rows);
    let mut side = |right: bool| -> Vec<GridId> {
        let mut g: Vec<GridId> = (0..room * room)
            .map(|k| {
                let c = k % room + if right { room + 1 } else { 0 };
                map.id((k / room) as i32, c as i32).unwrap()
            })
            .collect();
        g.shuffle(rng);
        g
    };
    let (mut left, mut right) = (side(false), side(true));
    let (goals_left, goals_right) = (side(false), side(true));
    let per_room = rng.random_range(3..=room + 1);
    let mut pairs = Vec::new();
    for k in 0..per_room {
        pairs.push((left.pop().unwrap(), goals_right[k]));
        pairs.push((right.pop().unwrap(), goals_left[k]));
    }
    (map, pairs)
}

/// Configurations [`solvable`] may search per instance: every corridor
/// instance fits; the bays do not, and are solvable by construction (their
/// room is open and holds far more grids than AGVs).
const SEARCH_BUDGET: usize = 1 << 20;

/// Solves `cases` instances of a family, skipping those no fleet could
/// solve; fails listing every one that was not solved.
fn family(name: &str, make: fn(&mut ChaCha8Rng) -> Instance, cases: u64) {
    let mut failed = Vec::new();
    let mut unsolvable = 0;
    for seed in 0..cases {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (map, pairs) = make(&mut rng);
        let (starts, goals): (Vec<GridId>, Vec<GridId>) = pairs.iter().copied().unzip();
        if solvable(&map, &starts, &goals, SEARCH_BUDGET) == Some(false) {
            unsolvable += 1;
            continue;
        }
        for learned in [false, true] {
            let s = if seed % 2 == 0 {
                Scheduler::Asy
            } else {
                Scheduler::Alt
            };
            if let Err(e) = solve(&format!("{name} seed {seed}"), &map, &pairs, learned, s) {
                failed.push(e);
            }
        }
    }
    assert!(
        unsolvable * 2 <= cases,
        "{name}: {unsolvable} of {cases} instances unsolvable, too few tested"
    );
    assert!(
        failed.is_empty(),
        "{} of {} cases failed:\n{}",
        failed.len(),
        2 * (cases - unsolvable),
        failed.join("\n")
    );
}

#[test]
fn corridor_swaps_through_a_side_pocket_finish() {
    family("corridor swap", corridor_swap, 12);
}

#[test]
fn rings_with_one_gap_rotate() {
    family("ring rotation", ring_rotation, 12);
}

#[test]
fn crowds_swap_rooms_through_one_door() {
    family("rooms through one door", rooms_through_one_door, 10);
}

#[test]
fn a_full_dead_end_bay_empties_and_refills() {
    family("dead-end bay", dead_end_bay, 12);
}

/// One-shot tasks for every AGV but those in `idle`, which never get one:
/// they rest without a goal where they start (as AGVs do at the end of a
/// lifelong run).
struct WithIdle {
    tasks: OneShotTasks,
    idle: Vec<u32>,
}

impl TaskSource for WithIdle {
    fn assign(&mut self, agv: u32, step: u64) -> Result<Option<Task>, TaskError> {
        if self.idle.contains(&agv) {
            return Ok(None);
        }
        self.tasks.assign(agv, step)
    }
    fn target(&self, agv: u32) -> Option<GridId> {
        self.tasks.target(agv)
    }
    fn arrive(&mut self, agv: u32, grid: GridId, step: u64) -> Arrival {
        self.tasks.arrive(agv, grid, step)
    }
    fn ledger(&self) -> Ledger {
        self.tasks.ledger()
    }
    fn completed(&self) -> &[Completion] {
        self.tasks.completed()
    }
}

#[test]
fn an_agv_without_a_task_steps_aside_from_another_ones_goal() {
    // Corridor 0..4: AGV 1 from 0 to 2, where AGV 0 rests without a task
    // (found at the station rows of a lifelong warehouse once the tasks ran
    // out: a pushed AGV without a goal never moved, and the fleet stood).
    let map = CoarseMap::new_free("t", 5, 1).unwrap();
    for learned in [false, true] {
        for s in [Scheduler::Asy, Scheduler::Alt] {
            let config = ControllerConfig {
                scheduler: s,
                ..ControllerConfig::default()
            };
            let ctl = Controller::builder(map.clone(), 2)
                .config(config)
                .policy(policy(learned, 2))
                .build()
                .unwrap();
            let mut tasks = WithIdle {
                tasks: OneShotTasks::new(&map, [(2, 4), (0, 2)]).unwrap(),
                idle: vec![0],
            };
            let ep = Episode::new(ctl, &[2, 0], &mut tasks, true).unwrap();
            let limits = EpisodeLimits {
                max_steps: 500,
                endurance_steps: 500,
            };
            let r = ep.run(limits).unwrap();
            assert!(r.safety.is_clean(), "{s}: {:?}", r.safety);
            assert_eq!(
                r.success, 1,
                "{s}, learned {learned}: AGV 1 never reached grid 2"
            );
        }
    }
}

#[test]
fn a_bay_knot_of_seven_is_cut_to_the_nearest_six_and_solved() {
    // Bay seed 43 of the family (7 AGVs, greedy, Alt-DVC): the knot holds
    // more AGVs than the search takes. It was given up for good (6 of 7
    // home after 6,000 HR-steps) until the region was cut, breadth first,
    // before the seventh.
    let mut rng = ChaCha8Rng::seed_from_u64(43);
    let (map, pairs) = dead_end_bay(&mut rng);
    assert_eq!(pairs.len(), 7, "the family's generator changed");
    solve("dead-end bay seed 43", &map, &pairs, false, Scheduler::Alt).unwrap();
}
