//! The step's per-AGV phases split over helper threads
//! (`ControllerConfig::workers`) decide exactly as the loop thread alone:
//! the same states in give the same commands and step figures at every
//! HR-step, with the learned policy (whose forward pass is split too) and
//! with faulty states among them.

mod common;

use agv_driver::vehicle::integrate;
use common::{controller_with_goals, rest_at_starts};
use controller::dvc::{Controller, ControllerConfig, Scheduler};
use controller::policy::{GreedyGuidancePolicy, LearnedPolicy, MacroPolicy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::AgvCommand;

fn controller(
    map: &hr_model::map::CoarseMap,
    pairs: &[hr_model::map::StartGoal],
    scheduler: Scheduler,
    learned: bool,
    workers: usize,
) -> Controller {
    let n = pairs.len();
    let policy: Box<dyn MacroPolicy> = if learned {
        Box::new(LearnedPolicy::load_default(n).unwrap())
    } else {
        Box::new(GreedyGuidancePolicy::new())
    };
    let config = ControllerConfig {
        scheduler,
        workers,
        ..ControllerConfig::default()
    };
    controller_with_goals(map, pairs, config, policy)
}

#[test]
fn helpers_decide_as_the_loop_thread_alone() {
    let mut r = ChaCha8Rng::seed_from_u64(14);
    for seed in 0..4u64 {
        // Fleets above the chunk sizes (256 AGVs, 32 policy rows), so the
        // phases really split.
        let size = r.random_range(50..80);
        let map = hr_model::map::random::random_map(size, r.random_range(0.05..0.2), seed).unwrap();
        let agents = r.random_range(300..900).min(map.free_count() / 3);
        let pairs = hr_model::map::random::random_start_goals(&map, agents, seed).unwrap();
        let scheduler = if seed % 2 == 0 {
            Scheduler::Asy
        } else {
            Scheduler::Alt
        };
        let learned = seed != 3;
        let mut runs: Vec<Controller> = [0, 1, 3]
            .iter()
            .map(|&w| controller(&map, &pairs, scheduler, learned, w))
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut states = rest_at_starts(&map, &pairs, &mut rng);
        let n = pairs.len();
        let mut first = vec![AgvCommand::default(); n];
        let mut other = vec![AgvCommand::default(); n];
        let mut inferred = 0;
        for t in 0..120u64 {
            // A few garbled states: the fault path runs split too.
            let mut fed = states.clone();
            for _ in 0..3 {
                let i = r.random_range(0..n);
                fed[i].x_cells = i32::MAX;
            }
            let (head, rest) = runs.split_at_mut(1);
            let s0 = head[0].step(t, &fed, &mut first).unwrap();
            inferred += s0.inferences;
            for (k, run) in rest.iter_mut().enumerate() {
                let s = run.step(t, &fed, &mut other).unwrap();
                assert_eq!(
                    s0,
                    s,
                    "seed {seed}: step figures differ (run {}, step {t})",
                    k + 1
                );
                for i in 0..n {
                    assert_eq!(
                        first[i],
                        other[i],
                        "seed {seed}: AGV {i} differs at step {t} (run {})",
                        k + 1
                    );
                }
                assert_eq!(head[0].last_faults(), run.last_faults());
            }
            for i in 0..n {
                states[i] = integrate(&map, &states[i], Some(&first[i]), t + 1);
            }
        }
        assert!(inferred > 0, "seed {seed}: the policy was asked");
    }
}
