//! Big-site structures against a from-scratch reference on random fleets:
//! the same commands at every HR-step whichever way the controller counts
//! its priority windows or stores its guidance.

mod common;

use agv_driver::vehicle::integrate;
use common::{World, coin_scheduler, random_fleet, rest_at_starts};
use controller::dvc::ControllerConfig;
use controller::occupancy::Counting;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::AgvCommand;

/// Runs `world` with one controller per config, the same states into
/// each, and asserts the same commands at every HR-step.
fn same_commands(world: &World, configs: &[ControllerConfig], steps: u64) {
    let mut runs: Vec<_> = configs
        .iter()
        .filter_map(|&c| random_fleet(world, c))
        .collect();
    if runs.len() < configs.len() {
        return;
    }
    let (map, pairs) = (runs[0].0.clone(), runs[0].2.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(world.seed ^ 0x5eed);
    let mut states = rest_at_starts(&map, &pairs, &mut rng);
    let n = pairs.len();
    let mut first = vec![AgvCommand::default(); n];
    let mut other = vec![AgvCommand::default(); n];
    for t in 0..steps {
        runs[0].1.step(t, &states, &mut first).unwrap();
        for (k, run) in runs.iter_mut().enumerate().skip(1) {
            run.1.step(t, &states, &mut other).unwrap();
            for i in 0..n {
                assert_eq!(
                    first[i], other[i],
                    "{world:?}: config {k} differs for AGV {i} at step {t}"
                );
            }
        }
        for i in 0..n {
            states[i] = integrate(&map, &states[i], Some(&first[i]), t + 1);
        }
    }
}

#[test]
fn window_scans_decide_as_the_summed_area_table() {
    let mut r = ChaCha8Rng::seed_from_u64(18);
    for seed in 0..12 {
        let world = World {
            size: r.random_range(8..30),
            density: r.random_range(0.0..0.3),
            agents: r.random_range(2..80),
            scheduler: coin_scheduler(&mut r),
            random_policy: false,
            seed,
        };
        let with = |counting| ControllerConfig {
            counting,
            ..ControllerConfig::default()
        };
        same_commands(&world, &[with(Counting::Table), with(Counting::Scan)], 150);
    }
}
