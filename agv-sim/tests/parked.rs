//! AGVs parked for good (faulted from their first state on, as a lost
//! driver's or a broken vehicle's): the rest of the fleet must still get
//! home. Random maps and fleets (random:30:0.1, 24 AGVs, seeds 1-30, the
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
//! parked one holds was found first at every look. 31 of these 60 runs
//! failed then.

use agv_driver::vehicle::{integrate, rest_state};
use agv_sim::monitor::SafetyMonitor;
use controller::dvc::Controller;
use controller::policy::fallback::FALLBACK_AFTER;
use controller::policy::guide_path::GuidePathConfig;
use controller::policy::{GreedyGuidancePolicy, LearnedPolicy, LearnedWithFallback, MacroPolicy};
use hr_model::map::spec::MapSpec;
use hr_model::placement::{Fleet, place};
use shm_types::{AgvCommand, heading, state_flags};

/// HR-steps every honest AGV must be home within: the knot search starts
/// after a stall of 300 and a failed one waits 200, so a few rounds.
const BOUND: u64 = 5_000;

fn policy(learned: bool, agents: usize) -> Box<dyn MacroPolicy> {
    let paths = Some(GuidePathConfig::default());
    if learned {
        let net = LearnedPolicy::load_default(agents).expect("shipped weights");
        Box::new(LearnedWithFallback::new(net, FALLBACK_AFTER).with_guide_paths(paths))
    } else {
        Box::new(GreedyGuidancePolicy::new().with_guide_paths(paths))
    }
}

/// One run: `Err` names the seed and the AGVs not home.
fn run(spec: &str, agents: usize, seed: u64, learned: bool) -> Result<(), String> {
    let spec: MapSpec = spec.parse().unwrap();
    let placed = place(&spec, None, agents, seed).unwrap();
    let Fleet::OneShot(pairs) = &placed.fleet else {
        panic!("random maps are one-shot")
    };
    let map = placed.map.clone();
    let parked = |i: usize| i.is_multiple_of(3);
    let mut walled = map.clone();
    for (i, p) in pairs.iter().enumerate() {
        if parked(i) {
            walled.set_blocked(p.start, true);
        }
    }
    let area = walled.components();
    let honest: Vec<usize> = (0..agents)
        .filter(|&i| !parked(i))
        .filter(|&i| area[pairs[i].start as usize] == area[pairs[i].goal as usize])
        .collect();
    let mut ctl = Controller::builder(map.clone(), agents)
        .policy(policy(learned, agents))
        .build()
        .unwrap();
    let mut states: Vec<_> = pairs
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut s = rest_state(&map, i as u32, p.start, heading::UP, 0);
            if parked(i) {
                s.flags |= state_flags::FAULT;
            }
            s
        })
        .collect();
    for (i, p) in pairs.iter().enumerate() {
        ctl.set_goal(i as u32, p.goal).unwrap();
    }
    let mut next = states.clone();
    let mut cmds = vec![AgvCommand::default(); agents];
    let mut monitor = SafetyMonitor::new(&map, agents);
    let mut home = vec![false; agents];
    for t in 0..BOUND {
        ctl.step(t, &states, &mut cmds).unwrap();
        for i in 0..agents {
            next[i] = match parked(i) {
                true => shm_types::AgvState {
                    step: t + 1,
                    ..states[i]
                },
                false => integrate(&map, &states[i], Some(&cmds[i]), t + 1),
            };
            let s = &next[i];
            home[i] |= s.velocity == 0 && s.at_grid_center() && s.last_node_id == pairs[i].goal;
        }
        monitor.check(&states, &next);
        std::mem::swap(&mut states, &mut next);
        if honest.iter().all(|&i| home[i]) {
            break;
        }
    }
    let what = format!("{spec:?} seed {seed}, {agents} AGVs, learned {learned}");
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

#[test]
fn the_fleet_gets_home_around_agvs_parked_for_good() {
    let mut failed = Vec::new();
    for seed in 1..=30 {
        for learned in [false, true] {
            if let Err(e) = run("random:30:0.1", 24, seed, learned) {
                failed.push(e);
            }
        }
    }
    assert!(failed.is_empty(), "{failed:#?}");
}
