//! Hostile input: parsers and the state validator get arbitrary bytes and
//! field values. Each must answer with a specific error (or accept valid
//! input) and never panic; the controller keeps commanding the healthy AGVs.

use controller::dvc::Controller;
use hr_model::map::{CoarseMap, parse_map, parse_scenario};
use hr_model::validate::{StateFault, decode};
use proptest::prelude::*;
use shm_types::{AgvCommand, AgvState, command_flags, state_flags};

fn field_state() -> impl Strategy<Value = AgvState> {
    (
        any::<u64>(),
        0u32..8,
        any::<i32>(),
        any::<i32>(),
        any::<u16>(),
        any::<u8>(),
        any::<u8>(),
        any::<u8>(),
        any::<u8>(),
        any::<u8>(),
    )
        .prop_map(
            |(step, agv_id, x, y, flags, heading, v, mode, phase, op)| AgvState {
                step,
                agv_id,
                x_cells: x,
                y_cells: y,
                flags,
                heading,
                velocity: v,
                velocity_mode: mode,
                mode_phase: phase,
                operating_mode: op,
                ..AgvState::default()
            },
        )
}

/// States near the map, to hit the interesting branches more often.
fn near_state() -> impl Strategy<Value = AgvState> {
    (
        0u64..3,
        0u32..4,
        -15i32..110,
        -15i32..110,
        0u8..6,
        0u8..8,
        0u8..7,
        0u8..12,
    )
        .prop_map(|(step, agv_id, x, y, heading, v, mode, phase)| AgvState {
            step,
            agv_id,
            x_cells: x,
            y_cells: y,
            flags: state_flags::LOCALIZED,
            heading,
            velocity: v,
            velocity_mode: mode,
            mode_phase: phase,
            ..AgvState::default()
        })
}

fn small_map() -> CoarseMap {
    let mut m = CoarseMap::new_free("hostile", 10, 10).unwrap();
    for g in [12, 13, 45, 46, 77] {
        m.set_blocked(g, true);
    }
    m
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn map_parser_never_panics_on_garbage(text in ".{0,400}") {
        match parse_map("fuzz.map", &text) {
            Ok(m) => prop_assert!(m.width() > 0 && m.height() > 0),
            Err(e) => prop_assert!(e.to_string().starts_with("fuzz.map"), "error does not name the file: {e}"),
        }
    }

    #[test]
    fn map_parser_never_panics_on_near_valid_maps(h in 0u32..6, w in 0u32..6, rows in proptest::collection::vec("[.@TGx]{0,7}", 0..8)) {
        let text = format!("type octile\nheight {h}\nwidth {w}\nmap\n{}\n", rows.join("\n"));
        if let Err(e) = parse_map("near.map", &text) {
            let msg = e.to_string();
            prop_assert!(msg.starts_with("near.map:"), "no line number: {msg}");
        }
    }

    #[test]
    fn scenario_parser_never_panics(text in "(version 1\n)?([0-9a-z.\t -]{0,40}\n){0,6}") {
        let map = small_map();
        if let Err(e) = parse_scenario("fuzz.scen", &text, &map) {
            prop_assert!(e.to_string().starts_with("fuzz.scen"), "{e}");
        }
    }

    #[test]
    fn validator_names_a_fault_or_accepts(s in prop_oneof![field_state(), near_state()]) {
        let map = small_map();
        match decode(&map, &s, s.agv_id, s.step) {
            Ok(v) => {
                // An accepted state is physically coherent.
                prop_assert!(v.offset < 10);
                prop_assert!(!map.is_blocked(v.rear));
                prop_assert_eq!((v.offset + v.stop_distance) % 10, 0);
            }
            Err(e) => prop_assert_eq!(e.agv, s.agv_id),
        }
    }

    /// One garbage AGV in a fleet: the step does not fail, the garbage AGV
    /// is told to stop, the fault is reported with its id, and every other
    /// AGV gets a command for the next step.
    #[test]
    fn controller_survives_a_garbage_agv(bad in field_state(), which in 0usize..4) {
        let map = small_map();
        let mut ctl = Controller::builder(map.clone(), 4).build().unwrap();
        for i in 0..4u32 {
            ctl.set_goal(i, 99).unwrap();
        }
        let mut states: Vec<AgvState> = [0u32, 3, 30, 60]
            .iter()
            .enumerate()
            .map(|(i, &g)| {
                let (x, y) = map.hr().center_of(g);
                AgvState { agv_id: i as u32, step: 5, x_cells: x, y_cells: y, flags: state_flags::LOCALIZED, ..AgvState::default() }
            })
            .collect();
        states[which] = AgvState { agv_id: bad.agv_id, ..bad };
        let mut cmds = vec![AgvCommand::default(); 4];
        ctl.step(5, &states, &mut cmds).unwrap();
        for (i, c) in cmds.iter().enumerate() {
            prop_assert_eq!(c.step, 6);
            prop_assert_eq!(c.agv_id, i as u32);
        }
        if let Some(f) = ctl.last_faults().first() {
            prop_assert_eq!(f.agv, which as u32);
            prop_assert!(cmds[which].has_flag(command_flags::STOP));
        }
    }
}

#[test]
fn duplicate_ids_and_steps_going_backwards_are_named() {
    let map = small_map();
    let (x, y) = map.hr().center_of(0);
    let s = AgvState {
        agv_id: 2,
        step: 9,
        x_cells: x,
        y_cells: y,
        flags: state_flags::LOCALIZED,
        ..AgvState::default()
    };
    // Slot 1 carrying AGV 2's state: a duplicate id.
    assert_eq!(
        decode(&map, &s, 1, 9).unwrap_err().fault,
        StateFault::WrongId(2)
    );
    // A state from step 8 while deciding step 9.
    assert_eq!(
        decode(&map, &AgvState { step: 8, ..s }, 2, 9)
            .unwrap_err()
            .fault,
        StateFault::WrongStep { got: 8, want: 9 }
    );
}

#[test]
fn wrong_fleet_size_is_an_error_not_a_panic() {
    let mut ctl = Controller::builder(small_map(), 3).build().unwrap();
    let mut cmds = vec![AgvCommand::default(); 3];
    assert!(ctl.step(0, &[AgvState::default(); 2], &mut cmds).is_err());
}

/// Any bytes at all as a state frame (header + elements): the runtime's
/// frame checks accept it or name the fault; never a panic.
mod frames {
    use proptest::prelude::*;
    use shm_types::link::frames::{check_element, check_header};
    use shm_types::{AgvState, FrameHeader};

    fn from_bytes<T: Default + Copy>(b: &[u8]) -> T {
        let mut v = T::default();
        let n = std::mem::size_of::<T>().min(b.len());
        // SAFETY: T is a #[repr(C)] plain-old-data wire type made of
        // integers and byte arrays only, so every bit pattern is a valid T;
        // at most size_of::<T>() bytes are copied into it.
        unsafe { std::ptr::copy_nonoverlapping(b.as_ptr(), &mut v as *mut T as *mut u8, n) };
        v
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn garbage_frames_are_rejected_with_a_named_fault(
            header in proptest::collection::vec(any::<u8>(), 24),
            elems in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 40), 0..6),
            driver in 0u32..4,
            start in 0usize..10,
        ) {
            let h: FrameHeader = from_bytes(&header);
            let states: Vec<AgvState> = elems.iter().map(|e| from_bytes(e)).collect();
            let range = start..start + 3;
            match check_header(&h, states.len(), driver, &range) {
                Err(f) => prop_assert!(!f.to_string().is_empty()),
                Ok(()) => {
                    for (k, s) in states.iter().enumerate() {
                        if let Err(f) = check_element(s, k, &h, &range) {
                            prop_assert!(!f.to_string().is_empty());
                        }
                    }
                }
            }
        }
    }
}
