//! AGVs parked for good (faulted from their first state on, as a lost
//! driver's or a broken vehicle's): the rest of the fleet must still get
//! home. Random maps and fleets (random:30:0.1, 24 AGVs, seeds 1-100, the
//! greedy and the learned policy), a third of the AGVs parked on their
//! starts; every honest AGV whose goal is reachable around the parked ones
//! must arrive within a bound, with the safety monitor clean over every
//! HR-step. Before the knots ([`controller::untangle`]) took parked AGVs
//! for walls, an AGV whose best grid a parked one held waited beside it for
//! good (the hostile-driver test saw one for 8,000 HR-steps); before a plan
//! had to bring its stalled AGV nearer, a knot of it and an AGV resting
//! without a goal planned one-move shuffles of the idle one; before a
//! planned move was one grid, a run past it sent the AGV back and forth;
//! and while the look for a knot rotated by HR-step, an AGV whose goal a
//! parked one holds was found first at every look. 31 of 60 runs (seeds
//! 1-30) failed then. Without walls on the routing map for AGVs held long
//! ([`controller::parked`]) 2 of these 200 failed.

use agv_driver::vehicle::{integrate, rest_state};
use agv_sim::monitor::SafetyMonitor;
use controller::dvc::Controller;
use controller::grants::MAX_PATH;
use controller::policy::fallback::FALLBACK_AFTER;
use controller::policy::guide_path::GuidePathConfig;
use controller::policy::{GreedyGuidancePolicy, LearnedPolicy, LearnedWithFallback, MacroPolicy};
use hr_model::map::spec::MapSpec;
use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::placement::{Fleet, place};
use shm_types::{AgvCommand, AgvState, heading, state_flags};

/// HR-steps every honest AGV must be home within: the knot search starts
/// after a stall of 300 and a failed one waits 200, so a few rounds.
const BOUND: u64 = 5_000;

/// Seeds per policy and parking.
const SEEDS: u64 = 100;

fn policy(learned: bool, agents: usize) -> Box<dyn MacroPolicy> {
    let paths = Some(GuidePathConfig::default());
    if learned {
        let net = LearnedPolicy::load_default(agents).expect("shipped weights");
        Box::new(LearnedWithFallback::new(net, FALLBACK_AFTER).with_guide_paths(paths))
    } else {
        Box::new(GreedyGuidancePolicy::new().with_guide_paths(paths))
    }
}

/// When the parked AGVs break down.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Parking {
    /// Faulted from their first state: never granted anything.
    FirstState,
    /// Granted a run at HR-step 0 that they never drive, faulted from
    /// HR-step 1 (a vehicle that broke down as its command came, or a
    /// driver that reported rest states while being commanded): the
    /// controller keeps that run claimed for good, since a held vehicle
    /// may still execute what it was granted.
    AfterGrant,
}

/// The grids of the run `c` grants from `from` (to its advance limit).
fn granted_run(map: &CoarseMap, from: GridId, c: &AgvCommand) -> Vec<GridId> {
    let Some(d) = Dir::from_code(c.heading) else {
        return vec![from];
    };
    let mut run = Vec::new();
    for k in 0..MAX_PATH as u32 {
        match map.grid_ahead(from, d, k) {
            Some(g) => run.push(g),
            None => break,
        }
        if run.last() == Some(&c.advance_limit_node) {
            return run;
        }
    }
    vec![from]
}

/// The AGVs not parked whose goal is reachable around the parked AGVs'
/// `walls`.
fn reachable_honest(map: &CoarseMap, pairs: &[(GridId, GridId)], walls: &[GridId]) -> Vec<usize> {
    let mut walled = map.clone();
    for &g in walls {
        walled.set_blocked(g, true);
    }
    let area = walled.components();
    (0..pairs.len())
        .filter(|&i| !parked(i))
        .filter(|&i| {
            let (s, g) = (area[pairs[i].0 as usize], area[pairs[i].1 as usize]);
            s == g && s != u32::MAX
        })
        .collect()
}

fn parked(i: usize) -> bool {
    i.is_multiple_of(3)
}

/// One run: `Err` names the seed and the AGVs not home.
fn run(
    spec: &str,
    agents: usize,
    seed: u64,
    learned: bool,
    parking: Parking,
) -> Result<(), String> {
    let spec: MapSpec = spec.parse().unwrap();
    let placed = place(&spec, None, agents, seed).unwrap();
    let Fleet::OneShot(placed_pairs) = &placed.fleet else {
        panic!("random maps are one-shot")
    };
    let pairs: Vec<(GridId, GridId)> = placed_pairs.iter().map(|p| (p.start, p.goal)).collect();
    let map = placed.map.clone();
    let starts: Vec<GridId> = (0..agents)
        .filter(|&i| parked(i))
        .map(|i| pairs[i].0)
        .collect();
    let mut honest = reachable_honest(&map, &pairs, &starts);
    let mut ctl = Controller::builder(map.clone(), agents)
        .policy(policy(learned, agents))
        .build()
        .unwrap();
    let fault_from = match parking {
        Parking::FirstState => 0,
        Parking::AfterGrant => 1,
    };
    let mut states: Vec<_> = pairs
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut s = rest_state(&map, i as u32, p.0, heading::UP, 0);
            if parked(i) && fault_from == 0 {
                s.flags |= state_flags::FAULT;
            }
            s
        })
        .collect();
    for (i, p) in pairs.iter().enumerate() {
        ctl.set_goal(i as u32, p.1).unwrap();
    }
    let mut next = states.clone();
    let mut cmds = vec![AgvCommand::default(); agents];
    let mut monitor = SafetyMonitor::new(&map, agents);
    let mut home = vec![false; agents];
    for t in 0..BOUND {
        ctl.step(t, &states, &mut cmds).unwrap();
        if t == 0 && parking == Parking::AfterGrant {
            // Their granted runs stay claimed: the precondition walls them.
            let walls: Vec<GridId> = (0..agents)
                .filter(|&i| parked(i))
                .flat_map(|i| granted_run(&map, pairs[i].0, &cmds[i]))
                .collect();
            honest = reachable_honest(&map, &pairs, &walls);
        }
        for i in 0..agents {
            next[i] = match parked(i) {
                true => AgvState {
                    step: t + 1,
                    flags: states[i].flags | state_flags::FAULT,
                    ..states[i]
                },
                false => integrate(&map, &states[i], Some(&cmds[i]), t + 1),
            };
            let s = &next[i];
            home[i] |= s.velocity == 0 && s.at_grid_center() && s.last_node_id == pairs[i].1;
        }
        monitor.check(&states, &next);
        std::mem::swap(&mut states, &mut next);
        if honest.iter().all(|&i| home[i]) {
            break;
        }
    }
    let what = format!("{parking:?}, seed {seed}, learned {learned}");
    let safety = monitor.totals();
    if !safety.is_clean() {
        return Err(format!("{what}: {safety:?}"));
    }
    let left: Vec<usize> = honest.iter().copied().filter(|&i| !home[i]).collect();
    match left.is_empty() {
        true => Ok(()),
        false => Err(format!("{what}: not home after {BOUND} HR-steps: {left:?}")),
    }
}

/// Every run of `parking` over seeds 1-SEEDS and both policies; the failures.
fn failures(parking: Parking) -> Vec<String> {
    let mut failed = Vec::new();
    for seed in 1..=SEEDS {
        for learned in [false, true] {
            if let Err(e) = run("random:30:0.1", 24, seed, learned, parking) {
                failed.push(e);
            }
        }
    }
    failed
}

#[test]
fn the_fleet_gets_home_around_agvs_parked_for_good() {
    let failed = failures(Parking::FirstState);
    assert!(failed.is_empty(), "{failed:#?}");
}

/// A granted run held for good is a wall of up to 6 grids. Knots route
/// around walls inside their region ([`controller::untangle::MAX_REGION`]
/// grids), and routing around anything longer is the walls' on the
/// routing map ([`controller::parked`]): without them 3 of these 200 runs
/// left an AGV behind one (seed 2: AGV 22 two grids from its goal, a
/// parked AGV's run between them, the way round some 16 grids long).
#[test]
fn the_fleet_gets_home_around_the_runs_parked_agvs_were_granted() {
    let failed = failures(Parking::AfterGrant);
    assert!(failed.is_empty(), "{failed:#?}");
}
