//! Alt-DVC (pairwise priority, inference for all) and Asy-DVC (grid-indexed
//! priority, pruned inference) are two implementations of the same decision
//! rule: with a stateless policy they must command exactly the same motion.
//! The greedy heuristic without guide paths is one; its guide paths are
//! state planned for the AGVs each scheduler asks, in its order
//! (`controller::policy::guide_path`), so they are off here.

use agv_driver::vehicle::{integrate, rest_state};
use controller::dvc::{Controller, Scheduler};
use controller::policy::GreedyGuidancePolicy;
use hr_model::map::random::{random_map, random_start_goals};
use shm_types::{AgvCommand, heading};

fn lockstep_equal(size: u32, density: f64, agents: usize, seed: u64, steps: u64) {
    let map = random_map(size, density, seed).unwrap();
    let pairs = random_start_goals(&map, agents, seed).unwrap();
    let mut ctls: Vec<Controller> = [Scheduler::Alt, Scheduler::Asy]
        .into_iter()
        .map(|s| {
            let mut c = Controller::builder(map.clone(), agents)
                .scheduler(s)
                .policy(Box::new(GreedyGuidancePolicy::new().with_guide_paths(None)))
                .build()
                .unwrap();
            for (i, p) in pairs.iter().enumerate() {
                c.set_goal(i as u32, p.goal).unwrap();
            }
            c
        })
        .collect();
    let mut states: Vec<_> = pairs
        .iter()
        .enumerate()
        .map(|(i, p)| rest_state(&map, i as u32, p.start, heading::UP, 0))
        .collect();
    let mut a = vec![AgvCommand::default(); agents];
    let mut b = a.clone();
    for t in 0..steps {
        ctls[0].step(t, &states, &mut a).unwrap();
        ctls[1].step(t, &states, &mut b).unwrap();
        for i in 0..agents {
            assert_eq!(a[i], b[i], "step {t}, AGV {i}: Alt and Asy disagree");
        }
        for i in 0..agents {
            states[i] = integrate(&map, &states[i], Some(&a[i]), t + 1);
        }
    }
}

#[test]
fn alt_and_asy_command_the_same_motion_sparse() {
    lockstep_equal(40, 0.1, 32, 3, 600);
}

#[test]
fn alt_and_asy_command_the_same_motion_dense() {
    lockstep_equal(30, 0.2, 150, 5, 600);
}
