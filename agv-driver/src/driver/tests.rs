use super::*;
use clap::Parser;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    drive: DriveArgs,
}

fn args(extra: &[&str]) -> Result<DriveArgs, clap::Error> {
    let base = [
        "drive",
        "--map",
        "random:20:0.1",
        "--agents",
        "8",
        "--drivers",
        "2",
        "--driver",
        "1",
        "--seed",
        "3",
    ];
    Cli::try_parse_from(base.iter().chain(extra)).map(|c| c.drive)
}

#[test]
fn resumed_driver_catches_up_under_the_watchdog() {
    let path = std::env::temp_dir().join(format!("hirad_drv_{}_resume", std::process::id()));
    let a = args(&["--vehicle-state", path.to_str().unwrap()]).unwrap();
    let fresh = Driver::new(&a).unwrap();
    assert_eq!(fresh.own, None, "no file: scenario starts");
    let mut saved: Vec<AgvState> = fresh.states.clone();
    for s in &mut saved {
        s.step = 5;
    }
    let id = RunIdentity {
        map: a.fleet.map.to_string(),
        seed: 3,
        agents: 8,
        drivers: 2,
        driver: 1,
    };
    StateFile::new(&path, id).save(5, &saved).unwrap();
    let mut drv = Driver::new(&a).unwrap();
    assert_eq!((drv.own, drv.report.resumed_from), (Some(5), Some(5)));
    assert_eq!(drv.states, saved);
    // The first command after the restart is for step 12: 6..=11 ran
    // under the watchdog. (This command is stamped for another step,
    // so the vehicles' firmware refuses it too.)
    drv.on_command(12);
    assert_eq!(drv.own, Some(12));
    assert_eq!(drv.report.first_command, Some(12));
    assert_eq!(drv.report.watchdog_steps, 7 * 4);
    assert!(drv.states.iter().all(|s| s.step == 12 && s.velocity == 0));
    drv.on_command(12);
    assert_eq!(
        drv.report.stale_commands, 1,
        "a repeated command is ignored"
    );
    let _ = std::fs::remove_file(&path);
}

#[test]
fn controller_counting_from_a_lower_step_is_adopted() {
    let a = args(&[]).unwrap();
    let mut drv = Driver::new(&a).unwrap();
    drv.on_command(20);
    assert_eq!((drv.own, drv.report.watchdog_steps), (Some(20), 4));
    drv.on_command(3);
    assert_eq!((drv.own, drv.report.adopted), (Some(3), 1));
    assert!(drv.states.iter().all(|s| s.step == 3));
}

#[test]
fn bad_fault_options_are_refused_with_the_flag_named() {
    let e = args(&["--drop-states", "1.5"]).err().unwrap().to_string();
    assert!(
        e.contains("--drop-states") && e.contains("probability"),
        "{e}"
    );
    let e = args(&["--faults", "150%"]).err().unwrap().to_string();
    assert!(e.contains("--faults"), "{e}");
    let a = args(&["--late", "2"]).unwrap();
    let e = Driver::new(&a).err().unwrap().to_string();
    assert!(e.contains("--late 2 needs --faults"), "{e}");
    let a = args(&["--faults", "30%", "--late", "1000"]).unwrap();
    let e = Driver::new(&a).err().unwrap().to_string();
    assert!(e.contains("driver 1") && e.contains("1000"), "{e}");
}

#[test]
fn link_faults_are_seeded_per_driver() {
    let a = args(&["--drop-states", "0.5"]).unwrap();
    let rolls = |a: &DriveArgs| -> Vec<bool> {
        let mut drv = Driver::new(a).unwrap();
        (0..64).map(|_| drv.link.roll(a.drop_states)).collect()
    };
    assert_eq!(rolls(&a), rolls(&a), "same seed, same losses");
    let mut b = a.clone();
    b.driver = 0;
    assert_ne!(rolls(&a), rolls(&b), "drivers lose different samples");
    assert!(rolls(&a).iter().any(|&x| x) && rolls(&a).iter().any(|&x| !x));
}
