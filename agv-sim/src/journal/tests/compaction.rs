//! Snapshots and compaction: exact recovery from snapshot + tail, the
//! size bound over a long run, and a crash at every step of a compaction.

use super::*;
use crate::journal::compact::write_tmp;
use crate::tasks::Retain;

/// Everything a source would continue from, plus what the loop observes.
fn full(
    src: &dyn TaskSource,
) -> (
    Option<crate::tasks::SourceState>,
    impl PartialEq + std::fmt::Debug,
) {
    (src.state(), snapshot(src))
}

fn bounded(mut s: LifelongTasks) -> LifelongTasks {
    s.retain_first_completions();
    s
}

/// Reopens `path` (of `h`) into `again`, a fresh source of the scenario,
/// and checks it equals `live`, then drives both 30 more steps from step
/// `from` and checks again.
fn recovers_into(
    path: &Path,
    h: &JournalHeader,
    mut again: LifelongTasks,
    live: &LifelongTasks,
    from: u64,
) -> Recovered {
    let (w, r) = open_with(path, h, &mut again, 0).unwrap();
    w.finish();
    assert_eq!(full(&again), full(live), "{}", path.display());
    assert_eq!(again.completed(), live.completed());
    assert!(!tmp_path(path).exists(), "leftover FILE.tmp removed");
    // Continued into sinks: the file itself stays as it was.
    let mut live = live.clone();
    for src in [&mut again, &mut live] {
        // One sink per call: the tests of this binary run in parallel.
        static SINKS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let k = SINKS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let mut sink = open(&temp(&format!("sink-c-{k}")), h, &mut source())
            .unwrap()
            .0;
        drive(src, &mut sink, from, 30);
        sink.finish();
    }
    assert_eq!(full(&again), full(&live), "both go on identically");
    r
}

/// [`recovers_into`] a fresh `source()` keeping what `live` keeps.
fn recovers_exactly(path: &Path, live: &LifelongTasks, from: u64) -> Recovered {
    let mut again = source();
    if live.state().unwrap().retain == Retain::FirstPerAgv {
        again.retain_first_completions();
    }
    recovers_into(path, &header(), again, live, from)
}

#[test]
fn snapshot_plus_tail_replays_to_the_uncompacted_source() {
    for retain in [Retain::All, Retain::FirstPerAgv] {
        let path = temp("snap");
        let mut live = source();
        if retain == Retain::FirstPerAgv {
            live.retain_first_completions();
        }
        let (mut w, _) = open_with(&path, &header(), &mut live, 40).unwrap();
        let pushed = drive(&mut live, &mut w, 0, 300);
        let s = w.finish();
        assert_eq!(
            (s.written, s.error, s.compaction_error),
            (pushed, None, None)
        );
        assert_eq!(s.compactions, pushed / 40, "one compaction per 40 events");
        let j = read(&path).unwrap().unwrap();
        let (line, snap) = j.snapshot.as_ref().expect("compacted");
        assert_eq!((*line, snap.events), (2, pushed - pushed % 40));
        assert_eq!(
            j.events.len() as u64,
            pushed % 40,
            "tail after the snapshot"
        );
        let r = recovers_exactly(&path, &live, 300);
        assert_eq!((r.events, r.snapshot_events), (pushed, snap.events));
        assert!(r.completed > 0 && r.in_progress > 0, "{r:?}");
    }
}

#[test]
fn one_shot_tasks_compact_and_replay_too() {
    let w = warehouse_a(WarehouseSize::G1);
    let mk = || {
        let mut t = OneShotTasks::new(&w.map, [(5, 40), (7, 90), (300, 12)]).unwrap();
        t.retain_first_completions();
        t
    };
    let h = JournalHeader {
        agents: 3,
        workload: "one-shot".into(),
        ..header()
    };
    let path = temp("oneshot-snap");
    let mut live = mk();
    let (mut jw, _) = open_with(&path, &h, &mut live, 2).unwrap();
    for agv in 0..3 {
        let task = live.assign(agv, 1).unwrap().unwrap();
        jw.push(JournalEvent::Issued { step: 1, agv, task });
    }
    let a = live.arrive(1, 90, 5);
    jw.push(JournalEvent::of_arrival(a, 1, 90, 5).unwrap());
    assert_eq!(jw.finish().compactions, 2);
    let mut again = mk();
    let (jw, r) = open_with(&path, &h, &mut again, 2).unwrap();
    jw.finish();
    assert_eq!((r.snapshot_events, r.events), (4, 4));
    assert_eq!(again.state(), live.state());
    assert_eq!(again.completed(), live.completed());
    assert_eq!(
        again.assign(1, 9).unwrap(),
        None,
        "a done AGV gets no second task"
    );
}

#[test]
fn journal_stays_under_its_bound_over_200000_events() {
    let path = temp("bound");
    let h = JournalHeader {
        tasks: 1_000_000,
        ..header()
    };
    let bound = size_bound(&h, COMPACT_EVERY);
    let mk = || bounded(stream(AGENTS, h.tasks, 7));
    let mut live = mk();
    let (mut w, _) = open_with(&path, &h, &mut live, COMPACT_EVERY).unwrap();
    let (mut pushed, mut step, mut largest) = (0, 0, 0);
    while pushed < 200_000 {
        pushed += drive(&mut live, &mut w, step, 500);
        step += 500;
        while w.queued() > 0 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        for p in [path.clone(), tmp_path(&path)] {
            let len = std::fs::metadata(&p).map_or(0, |m| m.len());
            assert!(len <= bound, "{}: {len} bytes > bound {bound}", p.display());
            largest = largest.max(len);
        }
    }
    let s = w.finish();
    assert_eq!(
        (s.written, s.dropped, s.compaction_error),
        (pushed, 0, None)
    );
    assert_eq!(s.compactions, pushed / COMPACT_EVERY);
    assert!(
        live.completed().len() <= AGENTS,
        "first completion per AGV only"
    );
    assert!(live.ledger().completed > 60_000, "{:?}", live.ledger());
    eprintln!("{pushed} events, largest journal {largest} bytes, bound {bound}");
    recovers_into(&path, &h, mk(), &live, step);
}

/// An uncompacted journal of 80 steps at `name`, the source after it, its
/// bytes and the snapshot the writer would take of it.
fn before_compaction(name: &str) -> (PathBuf, LifelongTasks, Vec<u8>, Snapshot) {
    let path = temp(name);
    let mut live = bounded(source());
    let (mut w, _) = open_with(&path, &header(), &mut live, 0).unwrap();
    drive(&mut live, &mut w, 0, 80);
    w.finish();
    let j = read(&path).unwrap().unwrap();
    let snap = Snapshot {
        step: j.events.last().unwrap().1.step(),
        events: j.events.len() as u64,
        state: live.state().unwrap(),
    };
    (path.clone(), live, std::fs::read(&path).unwrap(), snap)
}

#[test]
fn a_crash_at_every_step_of_compaction_recovers_exactly() {
    let (path, live, old, snap) = before_compaction("crash");
    let tmp = tmp_path(&path);
    write_tmp(&path, &header(), &snap).unwrap();
    let new = std::fs::read(&tmp).unwrap();
    assert!(new.len() < old.len());
    // Killed while FILE.tmp was written (every cut, whole lines or not)
    // or after it was complete and fsynced but not renamed: FILE is the
    // old journal.
    for cut in 0..=new.len() {
        std::fs::write(&path, &old).unwrap();
        std::fs::write(&tmp, &new[..cut]).unwrap();
        let r = recovers_exactly(&path, &live, 80);
        assert_eq!((r.snapshot_events, r.events), (0, snap.events), "cut {cut}");
    }
    // Killed after the rename (before or after the directory fsync):
    // FILE is header + snapshot.
    std::fs::write(&path, &new).unwrap();
    let r = recovers_exactly(&path, &live, 80);
    assert_eq!((r.snapshot_events, r.tail_events), (snap.events, 0));
    // ...and later, with events after the snapshot and a torn last line.
    let mut live = live.clone();
    let (mut w, _) = open_with(&path, &header(), &mut bounded(source()), 0).unwrap();
    let more = drive(&mut live, &mut w, 80, 30);
    w.finish();
    let mut torn = std::fs::read(&path).unwrap();
    torn.extend_from_slice(b"C 200 1 4");
    std::fs::write(&path, &torn).unwrap();
    let r = recovers_exactly(&path, &live, 110);
    assert_eq!((r.tail_events, r.torn_bytes), (more, 9));
}

#[test]
fn a_snapshot_of_another_scenario_is_refused_naming_file_and_line() {
    let (path, _, _, snap) = before_compaction("other-snap");
    let install = |snap: &Snapshot, h: &JournalHeader| {
        write_tmp(&path, h, snap).unwrap();
        std::fs::rename(tmp_path(&path), &path).unwrap();
    };
    let refused = |h: &JournalHeader, src: &mut dyn TaskSource| {
        let e = open_with(&path, h, src, 0).err().expect("refused");
        e.to_string()
    };
    let at2 = format!("{}:2: snapshot does not fit", path.display());
    // Same header, but the stream was seeded otherwise.
    let h8 = JournalHeader {
        seed: 8,
        ..header()
    };
    install(&snap, &h8);
    let msg = refused(&h8, &mut bounded(stream(AGENTS, 1_000, 8)));
    assert!(msg.contains(&at2) && msg.contains("seed"), "{msg}");
    // Another fleet size.
    let h5 = JournalHeader {
        agents: 5,
        ..header()
    };
    install(&snap, &h5);
    let msg = refused(&h5, &mut bounded(stream(5, 1_000, 7)));
    assert!(msg.contains(&at2) && msg.contains("6 AGVs"), "{msg}");
    // A source keeping every completion.
    install(&snap, &header());
    let msg = refused(&header(), &mut source());
    assert!(msg.contains(&at2) && msg.contains("completions"), "{msg}");
    // A one-shot run.
    let w = warehouse_a(WarehouseSize::G1);
    let mut one = OneShotTasks::new(&w.map, vec![(5, 40); AGENTS]).unwrap();
    one.retain_first_completions();
    let msg = refused(&header(), &mut one);
    assert!(msg.contains(&at2) && msg.contains("lifelong"), "{msg}");
}

#[test]
fn a_cut_or_garbled_snapshot_is_an_error_naming_file_and_line() {
    let (path, _, _, snap) = before_compaction("cut-snap");
    write_tmp(&path, &header(), &snap).unwrap();
    let text = std::fs::read_to_string(tmp_path(&path)).unwrap();
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    assert!(lines.len() > 4, "header, S and some A/D lines");
    let err = |text: String| {
        std::fs::write(&path, text).unwrap();
        let e = open_with(&path, &header(), &mut bounded(source()), 0).err();
        e.expect("refused").to_string()
    };
    let msg = err(lines[..3].concat());
    assert!(msg.contains(&format!("{}:4:", path.display())), "{msg}");
    assert!(msg.contains("ends before"), "{msg}");
    let event = crate::journal::format::seal("C 1 0 0 5");
    let msg = err([lines[..2].concat(), event, lines[3..].concat()].concat());
    assert!(msg.contains(":3: snapshot: expected"), "{msg}");
    let msg = err([lines[0], lines[2], lines[1]].concat() + &lines[3..].concat());
    assert!(msg.contains(":2:"), "{msg}");
    let mut moved = lines.clone();
    moved.push(lines[1]);
    let msg = err(moved.concat());
    assert!(msg.contains("not right after the header"), "{msg}");
}
