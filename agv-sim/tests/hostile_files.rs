//! Hostile input to the files the processes read back after a crash: the
//! controller's task journal and a driver's vehicle-state file. Garbage or
//! mutated bytes must give an error naming the file (and line where there
//! is one), or a clean recovery; never a panic.

use agv_driver::state_file::{RunIdentity, StateFile};
use agv_sim::journal;
use hr_model::map::CoarseMap;
use proptest::prelude::*;
use std::path::PathBuf;

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hirad-hostile-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join("file")
}

/// A journal of a real header plus a few real-looking event lines.
fn near_journal() -> impl Strategy<Value = Vec<u8>> {
    let lines = proptest::collection::vec(
        "[ICP] [0-9]{1,4} [0-9]{1,2} [0-9]{1,3} ([0-9]{1,3}|-) [0-9]{1,3}( \\*[0-9a-f]{0,16})?\n",
        0..6,
    );
    (lines, proptest::collection::vec(any::<(usize, u8)>(), 0..4)).prop_map(|(lines, flips)| {
        let mut b =
            b"hirad-journal v1 agents 4 seed 1 workload lifelong tasks 10 map random:8:0.1 *0\n"
                .to_vec();
        for l in lines {
            b.extend_from_slice(l.as_bytes());
        }
        for (at, byte) in flips {
            if !b.is_empty() {
                let i = at % b.len();
                b[i] = byte;
            }
        }
        b
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn journal_reader_names_file_and_line_or_recovers(bytes in prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..300),
        near_journal(),
    ]) {
        let path = scratch("journal");
        std::fs::write(&path, &bytes).unwrap();
        match journal::read(&path) {
            Ok(_) => {}
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.contains(&path.display().to_string()), "{msg}");
            }
        }
    }

    #[test]
    fn vehicle_state_file_names_the_file_or_loads(text in prop_oneof![
        ".{0,300}",
        "(# [a-z ]{0,20}\n)?([0-9 -]{0,40}\n){0,6}",
    ]) {
        let path = scratch("state");
        std::fs::write(&path, text.as_bytes()).unwrap();
        let map = CoarseMap::new_free("t", 8, 8).unwrap();
        let id = RunIdentity {
            map: "random:8:0".into(),
            seed: 1,
            agents: 4,
            drivers: 1,
            driver: 0,
        };
        match StateFile::new(&path, id).load(&map, &(0..4)) {
            Ok(_) => {}
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.contains(&path.display().to_string()), "{msg}");
            }
        }
    }
}
