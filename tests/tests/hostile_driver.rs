//! A hostile driver in a running fleet (`hostile-driver`,
//! [`hirad_tests::hostile`]): real `agv-sim control` and two honest
//! `agv-driver` processes over iceoryx2 (lockstep); the third driver
//! behaves for 30 HR-steps, then sends adversarial frames for 2,000:
//! random and out-of-range fields, huge and backwards steps, wrong counts
//! and sizes, foreign and duplicate ids, floods faster than the HR-step,
//! and silences past the driver timeout followed by bursts. The controller
//! must keep serving the honest drivers: no panic, 0 collisions in every
//! monitored HR-step, every honest AGV on its goal, and every rejection
//! counted under the hostile driver and the field at fault; the run's
//! recording reads back. Needs the
//! binaries: `cargo build --release --workspace --bins`.

use agv_sim::replay::Replay;
use hirad_tests::{Proc, Run, assert_clean, bin, u, unique_prefix};
use hr_model::map::spec::MapSpec;
use hr_model::placement::{Fleet, place};
use serde_json::Value;
use std::collections::BTreeMap;
use std::time::Duration;

const MAP: &str = "random:30:0.1";
const AGENTS: usize = 24;
const DRIVERS: u32 = 3;
const HOSTILE: u32 = 2;
const SEED: u64 = 2;

/// Rejections the controller reported, by (driver, field).
fn rejections(r: &Value) -> BTreeMap<(u64, String), u64> {
    r["rejections"]
        .as_array()
        .unwrap_or_else(|| panic!("report lacks rejections: {r}"))
        .iter()
        .map(|x| {
            let field = x["field"].as_str().unwrap_or_default().to_string();
            ((u(x, "driver"), field), u(x, "count"))
        })
        .collect()
}

#[test]
fn a_hostile_driver_cannot_stop_the_fleet_and_every_rejection_is_counted() {
    // The parked hostile AGVs are obstacles for good: no honest goal may
    // be one of their grids (then every honest AGV can arrive).
    let spec: MapSpec = MAP.parse().unwrap();
    let placed = place(&spec, None, AGENTS, SEED).unwrap();
    let Fleet::OneShot(pairs) = &placed.fleet else {
        panic!("random maps are one-shot")
    };
    let hostile = shm_types::link::driver_range(AGENTS, DRIVERS, HOSTILE);
    let parked: Vec<_> = hostile.clone().map(|i| pairs[i].start).collect();
    let honest = AGENTS - hostile.len();
    let mut walled = placed.map.clone();
    for &g in &parked {
        walled.set_blocked(g, true);
    }
    let area = walled.components();
    assert!(
        (0..AGENTS)
            .filter(|i| !hostile.contains(i))
            .all(|i| area[pairs[i].start as usize] == area[pairs[i].goal as usize]),
        "scenario precondition (pick another seed): every honest goal is reachable around the parked AGVs"
    );

    let prefix = unique_prefix("hostile");
    let run = Run::new(&prefix, MAP, AGENTS, DRIVERS, SEED);
    let replay = std::env::temp_dir().join(format!("{prefix}replay.bin"));
    let replay_arg = replay.to_string_lossy().into_owned();
    let (mut ctl, ctl_lines) = run.control(&[
        "--steps",
        "9000",
        "--policy",
        "learned",
        "--record",
        &replay_arg,
    ]);
    let mut drivers: Vec<Proc> = (0..HOSTILE).map(|d| run.driver(d, &[])).collect();
    let mut args: Vec<String> = hirad_tests::run_args(&prefix, MAP, AGENTS, DRIVERS, SEED);
    args.extend(["--driver".into(), HOSTILE.to_string()]);
    args.extend(["--silences".into(), "2".into()]);
    let mut attacker = Proc::start("hostile driver", &bin("hostile-driver"), &args, true);
    let attacker_lines = hirad_tests::Lines::new(attacker.child.stdout.take().unwrap());

    let r = hirad_tests::finish(&mut ctl, &ctl_lines, Duration::from_secs(300));
    let sent = hirad_tests::finish(&mut attacker, &attacker_lines, Duration::from_secs(30));
    for d in &mut drivers {
        assert!(
            d.wait_for(Duration::from_secs(30))
                .is_some_and(|s| s.success())
        );
    }
    assert_clean(&prefix);

    // Safe in every HR-step, and the honest fleet got its work done.
    assert_eq!(u(&r, "collisions"), 0, "{r}");
    assert_eq!(u(&r, "obstacle_hits") + u(&r, "off_map"), 0, "{r}");
    assert_eq!(u(&r, "kinematic_violations"), 0, "{r}");
    assert_eq!(u(&r, "monitored_steps") + 1, u(&r, "steps"), "{r}");
    assert_eq!(u(&r, "arrived"), honest as u64, "every honest AGV: {r}");
    // The run ends at the step cap, or (one-shot) once every honest AGV
    // arrived while the hostile driver was lost in a silence.
    assert!(r["end"] == "MaxSteps" || r["end"] == "Hook", "{r}");
    assert!(u(&r, "steps") > 600, "{r}");
    let silences = u(&sent, "silences");
    assert!(silences >= 1, "{sent}");
    assert_eq!(
        u(&r, "drivers_lost"),
        silences,
        "only the hostile driver, once per silence: {r}"
    );

    // The recording reads back: it holds the monitored states (a held AGV
    // where its last valid state put it), never a rejected state's fields
    // (a heading code of 215 once made the whole file unreadable).
    let rec = Replay::read(&replay);
    let _ = std::fs::remove_file(&replay);
    let rec = rec.unwrap_or_else(|e| panic!("the replay of a hostile run reads back: {e}"));
    assert_eq!(rec.frames.len() as u64, u(&r, "steps"), "{r}");

    // Every rejection counted, under the hostile driver and its field.
    let got = rejections(&r);
    assert!(
        got.keys().all(|(d, _)| *d == HOSTILE as u64),
        "honest drivers were never rejected: {got:?}"
    );
    let mut paced_total = 0;
    for (field, n) in sent["paced"].as_object().unwrap() {
        let n = n.as_u64().unwrap();
        paced_total += n;
        let counted = got
            .get(&(HOSTILE as u64, field.clone()))
            .copied()
            .unwrap_or(0);
        assert!(counted >= n, "{field}: sent {n} paced, counted {counted}");
    }
    let unpaced_total: u64 = sent["unpaced"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    let counted_total: u64 = got.values().sum();
    assert!(paced_total > 500, "a real attack: {sent}");
    assert!(
        counted_total <= paced_total + unpaced_total,
        "nothing counted that was not sent: {counted_total} vs {sent}"
    );
    assert_eq!(
        u(&r, "frame_faults") + u(&r, "state_faults"),
        counted_total,
        "the totals are the per-field counts: {r}"
    );
}
