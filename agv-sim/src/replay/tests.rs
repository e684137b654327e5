//! Round trip and corruption tests of the replay format.

use super::*;
use shm_types::{AgvState, state_flags, velocity_mode};
use std::path::Path;

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hirad-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn states(step: u64, n: usize) -> Vec<AgvState> {
    (0..n)
        .map(|i| AgvState {
            agv_id: i as u32,
            x_cells: 5 + step as i32 + i as i32 * 10,
            y_cells: 15,
            heading: (i % 4) as u8,
            velocity: (step % 3) as u8,
            velocity_mode: velocity_mode::MVX,
            flags: if step >= 3 && i == 1 {
                state_flags::FAULT
            } else {
                0
            },
            ..AgvState::default()
        })
        .collect()
}

fn record(path: &Path, steps: u64) -> ReplaySummary {
    let map = CoarseMap::new_free("t", 8, 4).unwrap();
    let config = RecorderConfig {
        on_full: OnFull::Wait,
        frames_in_flight: 2,
        deadline_us: 50,
        ..RecorderConfig::default()
    };
    let mut sink = ReplaySink::create(path, ReplayHeader::new(&map, 3, 50), config).unwrap();
    for t in 0..steps {
        sink.push_event(ReplayEvent {
            step: t,
            kind: event_kind::TASK_DONE,
            agv: 0,
            value: t as u32,
        });
        sink.push_states(t, t * 20, &states(t, 3)).unwrap();
    }
    sink.finish().unwrap()
}

#[test]
fn round_trip_keeps_states_latency_and_events() {
    let path = tmp("rt.replay");
    let summary = record(&path, 6);
    assert_eq!(summary.frames, 6);
    assert_eq!(summary.dropped, Dropped::default());
    let r = Replay::read(&path).unwrap();
    assert_eq!(
        (r.header.width, r.header.height, r.header.agents),
        (8, 4, 3)
    );
    assert_eq!(r.header.coord_bytes, 2);
    assert_eq!(r.frames.len(), 6);
    assert_eq!(r.frames[4].latency_us, 80);
    let (meta, s) = r.kept(5).unwrap();
    assert_eq!(meta.step, 5);
    assert_eq!(s[2].x, 5 + 5 + 20);
    assert_eq!(s[1].heading, 1);
    let faults: Vec<_> = r
        .events
        .iter()
        .filter(|e| e.kind == event_kind::FAULT)
        .collect();
    assert_eq!(faults.len(), 1, "fault only on the rising edge");
    assert_eq!((faults[0].step, faults[0].agv), (3, 1));
    let misses = r
        .events
        .iter()
        .filter(|e| e.kind == event_kind::DEADLINE_MISS);
    assert_eq!(misses.count(), 3, "latency 60, 80, 100 > 50");
    let done = r.events.iter().filter(|e| e.kind == event_kind::TASK_DONE);
    assert_eq!(done.count(), 6);
}

#[test]
fn stride_keeps_every_kth_frame_and_all_latencies() {
    let path = tmp("stride.replay");
    record(&path, 7);
    let r = Replay::read_strided(&path, 3).unwrap();
    assert_eq!(r.frames.len(), 7);
    assert_eq!(r.kept_frames(), 3);
    assert_eq!(r.kept(2).unwrap().0.step, 6);
    assert!(r.kept(3).is_none());
}

#[test]
fn truncated_file_names_file_and_offset() {
    let path = tmp("trunc.replay");
    record(&path, 4);
    let bytes = std::fs::read(&path).unwrap();
    for cut in [3, HEADER_BYTES + 2, bytes.len() - 30, bytes.len() - 1] {
        let p = tmp("cut.replay");
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = Replay::read(&p).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, ReplayError::Truncated { offset, .. } if offset == cut as u64));
        assert!(msg.contains("cut.replay"), "{msg}");
        assert!(msg.contains(&format!("byte {cut}")), "{msg}");
    }
}

#[test]
fn corrupt_fields_are_rejected_with_offsets() {
    let path = tmp("corrupt.replay");
    record(&path, 2);
    let good = std::fs::read(&path).unwrap();
    let cases: [(usize, u8, &str); 3] = [
        (0, b'X', "bad magic"),
        (8, 9, "version 9"),
        (10, 3, "coordinate width 3"),
    ];
    for (at, val, want) in cases {
        let mut b = good.clone();
        b[at] = val;
        let p = tmp("bad.replay");
        std::fs::write(&p, &b).unwrap();
        let msg = Replay::read(&p).unwrap_err().to_string();
        assert!(msg.contains(want) && msg.contains("bad.replay"), "{msg}");
    }
    let mut b = good.clone();
    let bitmap = (8 * 4usize).div_ceil(8);
    let first_record = HEADER_BYTES + bitmap;
    b[first_record] = 0x42;
    std::fs::write(tmp("tag.replay"), &b).unwrap();
    let msg = Replay::read(&tmp("tag.replay")).unwrap_err().to_string();
    assert!(
        msg.contains(&format!("byte {first_record}: unknown record tag 0x42")),
        "{msg}"
    );
    let mut b = good;
    b.push(0);
    std::fs::write(tmp("tail.replay"), &b).unwrap();
    let msg = Replay::read(&tmp("tail.replay")).unwrap_err().to_string();
    assert!(msg.contains("1 bytes after the end record"), "{msg}");
}

#[test]
fn wrong_state_count_is_reported_by_finish() {
    let path = tmp("count.replay");
    let map = CoarseMap::new_free("t", 4, 4).unwrap();
    let mut sink = ReplaySink::create(
        &path,
        ReplayHeader::new(&map, 3, 0),
        RecorderConfig::default(),
    )
    .unwrap();
    assert_eq!(
        sink.push_states(0, 1, &states(0, 2)),
        Err(PushError::WrongCount)
    );
    let msg = sink.finish().unwrap_err().to_string();
    assert!(msg.contains("had 2 states for a fleet of 3"), "{msg}");
    assert!(Replay::read(&path).unwrap().frames.is_empty());
}

#[test]
fn obstacles_round_trip() {
    let path = tmp("obst.replay");
    let mut map = CoarseMap::new_free("t", 5, 3).unwrap();
    map.set_blocked(7, true);
    map.set_blocked(14, true);
    let sink = ReplaySink::create(
        &path,
        ReplayHeader::new(&map, 0, 0),
        RecorderConfig::default(),
    )
    .unwrap();
    sink.finish().unwrap();
    let r = Replay::read(&path).unwrap();
    assert_eq!(r.header.blocked, map.blocked_mask());
}
