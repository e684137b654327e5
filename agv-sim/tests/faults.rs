//! The fault layer under the decision core, in process: HiRAD stays
//! collision free when vehicles halt, start late or execute commands late
//! (within the controller's command latency).

use agv_driver::faults::FaultConfig;
use agv_sim::runner::{Episode, EpisodeLimits};
use agv_sim::scenario;
use controller::dvc::{Controller, ControllerConfig, Scheduler};
use hr_model::map::spec::MapSpec;

#[test]
fn hirad_stays_collision_free_under_faults() {
    let spec = MapSpec::Random {
        size: 40,
        density: 0.1,
    };
    for (seed, sched) in [(1, Scheduler::Asy), (2, Scheduler::Alt)] {
        let mut sc = scenario::build(&spec, None, 64, seed, 0).unwrap();
        let ctl = Controller::builder(sc.map.clone(), 64)
            .scheduler(sched)
            .build()
            .unwrap();
        let ep = Episode::new(ctl, &sc.starts, sc.workload.source(), true)
            .unwrap()
            .with_faults(FaultConfig::with_fraction(0.1, seed));
        let limits = EpisodeLimits {
            max_steps: 20_000,
            endurance_steps: 3_000,
        };
        let r = ep.run(limits).unwrap();
        assert!(r.safety.is_clean(), "seed {seed}: {:?}", r.safety);
        assert!(r.faults.spells > 0 && r.faults.faulty == 6);
        assert_eq!(r.success, 64, "seed {seed}: every AGV arrives");
    }
}

#[test]
fn late_vehicles_are_safe_with_matching_command_latency() {
    let spec = MapSpec::Random {
        size: 30,
        density: 0.1,
    };
    let mut sc = scenario::build(&spec, None, 90, 3, 0).unwrap();
    let config = ControllerConfig {
        command_latency_steps: 3,
        ..ControllerConfig::default()
    };
    let ctl = Controller::builder(sc.map.clone(), 90)
        .config(config)
        .build()
        .unwrap();
    let mut faults = FaultConfig::with_fraction(1.0, 3);
    faults.late_steps = 3;
    let ep = Episode::new(ctl, &sc.starts, sc.workload.source(), true)
        .unwrap()
        .with_faults(faults);
    let limits = EpisodeLimits {
        max_steps: 6_000,
        endurance_steps: 3_000,
    };
    let r = ep.run(limits).unwrap();
    assert!(r.safety.is_clean(), "{:?}", r.safety);
    assert!(r.faults.late_commands > 0);
    assert_eq!(r.success, 90, "every AGV arrives");
}
