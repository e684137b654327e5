//! Collision freedom by construction: thousands of random maps and fleets
//! (dense ones included), both schedulers, the heuristic policy and an
//! adversarial policy that picks random actions (masked-out ones included);
//! the safety monitor checks every HR-step and must count nothing.

mod common;

use agv_driver::vehicle::integrate;
use agv_sim::monitor::SafetyMonitor;
use common::{World, coin_scheduler, random_fleet, rest_at_starts};
use controller::dvc::{ControllerConfig, Scheduler};
use controller::policy::MacroAction;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::{AgvCommand, heading};

struct Case {
    world: World,
    steps: u64,
    passive_zones: bool,
    /// The controller's clearance margin, in grids.
    clearance: u32,
}

fn run_case(c: &Case) {
    let clearance = run_case_watching(c, c.clearance);
    assert_eq!(clearance, 0, "inside the margin: {:?}", c.world);
}

/// Runs `c`, its monitor watching a margin of `watch` grids, asserting no
/// collision; returns the pairs that came inside the margin.
fn run_case_watching(c: &Case, watch: u32) -> u64 {
    let config = ControllerConfig {
        passive_zones: c.passive_zones,
        clearance_grids: c.clearance,
        ..ControllerConfig::default()
    };
    let Some((map, mut ctl, pairs)) = random_fleet(&c.world, config) else {
        return 0;
    };
    let agents = pairs.len();
    let mut rng = ChaCha8Rng::seed_from_u64(c.world.seed ^ 0x5eed);
    let mut states = rest_at_starts(&map, &pairs, &mut rng);
    let mut next = states.clone();
    let mut cmds = vec![AgvCommand::default(); agents];
    let mut monitor = SafetyMonitor::new(&map, agents).with_clearance(watch * 10);
    for t in 0..c.steps {
        ctl.step(t, &states, &mut cmds).unwrap();
        assert!(
            ctl.last_faults().is_empty(),
            "controller rejected its own fleet: {:?}",
            ctl.last_faults()
        );
        for i in 0..agents {
            next[i] = integrate(&map, &states[i], Some(&cmds[i]), t + 1);
        }
        let report = monitor.check(&states, &next);
        let unsafe_ = report.counts.total() - report.counts.clearance;
        assert!(
            unsafe_ == 0,
            "{:?} ({agents} placed): step {t}: {:?}",
            c.world,
            report.violations()
        );
        // A vehicle that had to override its command would hide a controller bug.
        for i in 0..agents {
            assert_eq!(
                next[i].velocity, cmds[i].target_velocity,
                "AGV {i} step {t}: vehicle overrode the command"
            );
        }
        std::mem::swap(&mut states, &mut next);
    }
    monitor.totals().clearance
}

fn cases(n: u64, base_seed: u64, dense: bool) -> impl Iterator<Item = Case> {
    (0..n).map(move |k| {
        let mut r = ChaCha8Rng::seed_from_u64(base_seed + k);
        Case {
            world: World {
                size: r.random_range(6..28),
                density: r.random_range(0.0..0.3),
                agents: if dense {
                    r.random_range(20..400)
                } else {
                    r.random_range(1..40)
                },
                scheduler: coin_scheduler(&mut r),
                random_policy: r.random_bool(0.5),
                seed: base_seed + k,
            },
            steps: r.random_range(60..260),
            passive_zones: r.random_bool(0.7),
            clearance: 0,
        }
    })
}

#[test]
fn random_fleets_never_collide() {
    for c in cases(1500, 10_000, false) {
        run_case(&c);
    }
}

#[test]
fn dense_random_fleets_never_collide() {
    // Up to half of all free grids occupied.
    for c in cases(700, 50_000, true) {
        run_case(&c);
    }
}

#[test]
fn large_fleet_on_the_papers_80_map_never_collides() {
    for scheduler in [Scheduler::Alt, Scheduler::Asy] {
        for random_policy in [false, true] {
            run_case(&Case {
                world: World {
                    size: 80,
                    density: 0.1,
                    agents: 512,
                    scheduler,
                    random_policy,
                    seed: 7,
                },
                steps: 1200,
                passive_zones: true,
                clearance: 0,
            });
        }
    }
}

/// A site margin of 1 or 2 grids: no pair of AGVs that was outside it
/// ever comes inside it, and none collides.
#[test]
fn random_fleets_keep_the_sites_clearance() {
    for (k, mut c) in cases(400, 90_000, false).enumerate() {
        c.clearance = 1 + (k % 2) as u32;
        run_case(&c);
    }
}

/// The margin check is live: without the controller's margin, fleets do
/// come that close.
#[test]
fn without_a_margin_agvs_come_closer_than_it() {
    let inside: u64 = cases(100, 90_000, false)
        .map(|c| run_case_watching(&c, 1))
        .sum();
    assert!(inside > 0);
}

#[test]
fn heading_codes_are_the_action_order() {
    assert_eq!(MacroAction::Up as u8, heading::UP);
    assert_eq!(MacroAction::Left as u8, heading::LEFT);
}
