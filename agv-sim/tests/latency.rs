//! Late commands and stale reports, randomized, checked every HR-step.
//!
//! Every AGV executes its commands `k_i` HR-steps late (a [`LateLink`]),
//! the controller sometimes sees a state `j` HR-steps old, and some AGVs
//! drop out for spells (the controller holds them at their last report,
//! flagged FAULT, while the vehicles go on with whatever they still had).
//! With `command_latency_steps = K >= k_i + j` the safety monitor must count
//! nothing on any of thousands of random maps and fleets, for the heuristic
//! and an adversarial policy. Without outstanding grants (`K = 0`) the same
//! fleets do collide: the grants are what makes lateness safe.

mod common;

use agv_driver::faults::LateLink;
use agv_driver::vehicle::integrate;
use agv_sim::monitor::SafetyMonitor;
use common::{World, coin_scheduler, random_fleet, rest_at_starts};
use controller::dvc::ControllerConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::{AgvCommand, state_flags};

struct Case {
    world: World,
    steps: u64,
    /// Tolerance configured in the controller.
    tolerance: u32,
    /// Largest execution lateness of a vehicle (<= tolerance, unless negative control).
    max_late: u32,
    /// Probability per AGV-step of a stale report / of a dropout starting.
    p_stale: f64,
    p_dropout: f64,
}

/// Runs one case; returns the collisions and other violations counted.
fn run_case(c: &Case) -> u64 {
    let config = ControllerConfig {
        command_latency_steps: c.tolerance,
        ..ControllerConfig::default()
    };
    let Some((map, mut ctl, pairs)) = random_fleet(&c.world, config) else {
        return 0;
    };
    let agents = pairs.len();
    let mut rng = ChaCha8Rng::seed_from_u64(c.world.seed ^ 0x1a7e);
    let lateness: Vec<u32> = (0..agents)
        .map(|_| rng.random_range(0..=c.max_late))
        .collect();
    let mut link = LateLink::new(&lateness);
    let mut states = rest_at_starts(&map, &pairs, &mut rng);
    // What the controller last received of each AGV, and dropout spells.
    let depth = c.tolerance as usize + 1;
    let mut history = vec![states.clone(); depth];
    let mut dropout = vec![0u32; agents];
    let mut seen = states.clone();
    let mut next = states.clone();
    let mut cmds = vec![AgvCommand::default(); agents];
    let mut monitor = SafetyMonitor::new(&map, agents);
    for t in 0..c.steps {
        history[t as usize % depth].clone_from(&states);
        for i in 0..agents {
            if dropout[i] == 0 && rng.random_bool(c.p_dropout) {
                dropout[i] = rng.random_range(1..40);
            }
            if dropout[i] > 0 {
                // Lost: the last report, flagged FAULT (as the loop holds it).
                dropout[i] -= 1;
                seen[i].flags |= state_flags::FAULT;
            } else {
                let slack = c.tolerance.saturating_sub(lateness[i]) as u64;
                let j = if slack.min(t) > 0 && rng.random_bool(c.p_stale) {
                    rng.random_range(1..=slack.min(t))
                } else {
                    0
                };
                seen[i] = history[(t - j) as usize % depth][i];
            }
            seen[i].step = t;
        }
        ctl.step(t, &seen, &mut cmds).unwrap();
        link.delay_all(t + 1, &mut cmds);
        for i in 0..agents {
            next[i] = integrate(&map, &states[i], Some(&cmds[i]), t + 1);
        }
        monitor.check(&states, &next);
        std::mem::swap(&mut states, &mut next);
    }
    let s = monitor.totals();
    s.collisions + s.obstacle_hits + s.off_map + s.kinematic_violations
}

fn case(seed: u64, tolerance: u32, max_late: u32) -> Case {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    Case {
        world: World {
            size: r.random_range(6..24),
            density: r.random_range(0.0..0.25),
            agents: r.random_range(4..120),
            scheduler: coin_scheduler(&mut r),
            random_policy: r.random_bool(0.5),
            seed,
        },
        steps: r.random_range(100..300),
        tolerance,
        max_late,
        p_stale: r.random_range(0.0..0.3),
        p_dropout: r.random_range(0.0..0.01),
    }
}

#[test]
fn late_and_stale_fleets_never_collide_within_the_tolerance() {
    // HIRAD_LATENCY_CASES=N HIRAD_LATENCY_BASE=S explore more seeds.
    let env = |k: &str, d: u64| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let (n, base) = (
        env("HIRAD_LATENCY_CASES", 1500),
        env("HIRAD_LATENCY_BASE", 50_000),
    );
    for k in 0..n {
        let tolerance = 1 + (k % 3) as u32;
        let c = case(base + k, tolerance, tolerance);
        let bad = run_case(&c);
        assert_eq!(
            bad, 0,
            "tolerance {} {:?}: {bad} violations",
            c.tolerance, c.world
        );
    }
}

#[test]
fn without_outstanding_grants_late_fleets_collide() {
    let collided = (0..200u64)
        .filter(|k| {
            let mut c = case(90_000 + k, 0, 3);
            c.p_stale = 0.0;
            c.p_dropout = 0.0;
            run_case(&c) > 0
        })
        .count();
    assert!(
        collided > 0,
        "late vehicles with command_latency_steps = 0 must be able to collide"
    );
}
