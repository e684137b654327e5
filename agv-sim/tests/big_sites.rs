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
        // Fields made off the loop are all in before each step, whatever
        // the worker thread's scheduling on a loaded machine (the step's
        // own wait is 10 ms): the comparison is of decisions, not timing.
        for run in runs.iter_mut() {
            assert!(run.1.await_guidance(std::time::Duration::from_secs(60)));
        }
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
fn window_bits_decide_as_the_summed_area_table() {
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
        same_commands(&world, &[with(Counting::Table), with(Counting::Bits)], 150);
    }
}

/// Runs `world` to the end (every AGV arrived at its goal) or `steps`, checking
/// safety at every HR-step; returns (steps run, most pending, most
/// degraded, AGVs that started at step 0 while their field was pending).
fn run_to_goals(world: &World, config: ControllerConfig, steps: u64) -> (u64, u32, u32, u32) {
    use agv_sim::monitor::SafetyMonitor;
    let (map, mut ctl, pairs) = random_fleet(world, config).expect("room for the fleet");
    let n = pairs.len();
    let mut rng = ChaCha8Rng::seed_from_u64(world.seed ^ 0x5eed);
    let mut states = rest_at_starts(&map, &pairs, &mut rng);
    let mut next = states.clone();
    let mut cmds = vec![AgvCommand::default(); n];
    let mut monitor = SafetyMonitor::new(&map, n);
    let (mut pending_max, mut degraded_max, mut early) = (0, 0, 0);
    let mut arrived = vec![false; n];
    for t in 0..steps {
        let stats = ctl.step(t, &states, &mut cmds).unwrap();
        pending_max = pending_max.max(stats.guidance_pending);
        degraded_max = degraded_max.max(stats.guidance_degraded);
        if t == 0 {
            // Starts are far apart on the sparse test map: nobody is pushed.
            early += (0..n as u32)
                .filter(|&i| ctl.awaiting_guidance(i) && cmds[i as usize].target_velocity > 0)
                .count() as u32;
        }
        for i in 0..n {
            next[i] = integrate(&map, &states[i], Some(&cmds[i]), t + 1);
        }
        let report = monitor.check(&states, &next);
        assert_eq!(
            report.counts.total(),
            0,
            "{world:?} step {t}: {:?}",
            report.violations()
        );
        std::mem::swap(&mut states, &mut next);
        for i in 0..n {
            let there = states[i].velocity == 0
                && hr_model::validate::decode(&map, &states[i], i as u32, t + 1)
                    .is_ok_and(|v| v.rear == pairs[i].goal && v.offset == 0);
            if there && !arrived[i] {
                // First arrival, as the one-shot dispatcher counts it: the
                // goal is done and its field may go to others.
                arrived[i] = true;
                ctl.clear_goal(i as u32);
            }
        }
        if arrived.iter().all(|&a| a) {
            return (t + 1, pending_max, degraded_max, early);
        }
        if stats.guidance_pending > 0 {
            // Give the worker time, as a real HR-step would.
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }
    panic!("{world:?}: not every AGV home in {steps} steps");
}

fn open_world(seed: u64) -> World {
    World {
        size: 24,
        density: 0.1,
        agents: 20,
        scheduler: controller::dvc::Scheduler::Asy,
        random_policy: false,
        seed,
    }
}

/// Fields computed off the loop, on small maps: the worker keeps up, so
/// every field is in at the step after its request and the run decides
/// exactly as with inline fields.
#[test]
fn fields_made_off_the_loop_decide_as_inline_ones() {
    let mut r = ChaCha8Rng::seed_from_u64(180);
    for seed in 0..6 {
        let world = World {
            size: r.random_range(8..30),
            density: r.random_range(0.0..0.3),
            agents: r.random_range(2..60),
            scheduler: coin_scheduler(&mut r),
            random_policy: false,
            seed,
        };
        let off = ControllerConfig {
            guidance_off_thread: true,
            ..ControllerConfig::default()
        };
        same_commands(&world, &[ControllerConfig::default(), off], 150);
    }
}

/// A site too big for the worker to keep up at start-up: AGVs whose
/// field is not in wait at rest, then every one gets home, safely.
#[test]
fn agvs_wait_for_fields_made_off_the_loop_then_get_home() {
    let world = World {
        size: 700,
        density: 0.1,
        agents: 40,
        scheduler: controller::dvc::Scheduler::Asy,
        random_policy: false,
        seed: 3,
    };
    let config = ControllerConfig {
        guidance_off_thread: true,
        ..ControllerConfig::default()
    };
    let (_, pending, degraded, early) = run_to_goals(&world, config, 20_000);
    assert!(
        pending > 0,
        "40 BFS of 490,000 grids outlast the 10 ms wait"
    );
    assert_eq!(early, 0, "an AGV left before its field was in");
    assert_eq!(degraded, 0);
}

/// A budget too small for the fleet: the AGVs without a field are counted
/// and still get home, taking fields as others arrive.
#[test]
fn agvs_beyond_the_guidance_budget_are_counted_and_still_get_home() {
    let map = hr_model::map::random::random_map(24, 0.1, 1).unwrap();
    let field = controller::guidance::GuidanceFields::field_bytes(&map);
    for off_thread in [false, true] {
        let config = ControllerConfig {
            guidance_budget_bytes: 5 * field,
            guidance_off_thread: off_thread,
            ..ControllerConfig::default()
        };
        let (_, _, degraded, _) = run_to_goals(&open_world(1), config, 6000);
        assert_eq!(degraded, 15, "20 AGVs, 5 fields (off thread: {off_thread})");
    }
}
