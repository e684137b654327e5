use super::*;
use crate::tasks::{LifelongConfig, LifelongTasks, OneShotTasks};
use hr_model::map::{GridId, WarehouseSize, warehouse_a};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const AGENTS: usize = 6;

fn source() -> LifelongTasks {
    stream(AGENTS, 1_000, 7)
}

/// A lifelong stream of `tasks` tasks for `agents` AGVs.
fn stream(agents: usize, tasks: u32, seed: u64) -> LifelongTasks {
    let w = warehouse_a(WarehouseSize::G1);
    let config = LifelongConfig {
        total_tasks: tasks,
        seed,
    };
    LifelongTasks::new(&w.map, &w.pickups, &w.dropoffs, agents, config).unwrap()
}

fn header() -> JournalHeader {
    JournalHeader {
        agents: AGENTS,
        seed: 7,
        workload: "lifelong".into(),
        tasks: 1_000,
        map: "warehouse-a:g1".into(),
    }
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hirad-journal-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    let _ = std::fs::remove_file(&p);
    p
}

/// Drives `src` like the hook does (AGVs teleport to their targets at
/// random steps) and journals every change; returns the events.
fn drive(src: &mut dyn TaskSource, w: &mut JournalWriter, from: u64, steps: u64) -> u64 {
    let mut rng = ChaCha8Rng::seed_from_u64(from);
    let mut pushed = 0;
    for step in from..from + steps {
        for agv in 0..AGENTS as u32 {
            if let Some(g) = src.target(agv) {
                if rng.random_bool(0.3) {
                    let a = src.arrive(agv, g, step);
                    w.push(JournalEvent::of_arrival(a, agv, g, step).unwrap());
                    pushed += 1;
                }
            } else if let Some(task) = src.assign(agv, step).unwrap() {
                w.push(JournalEvent::Issued { step, agv, task });
                pushed += 1;
            }
        }
    }
    pushed
}

/// Everything observable of a source, for comparing two of them.
fn snapshot(src: &dyn TaskSource) -> (crate::tasks::Ledger, Vec<Option<GridId>>, usize) {
    let targets = (0..AGENTS as u32).map(|a| src.target(a)).collect();
    (src.ledger(), targets, src.completed().len())
}

fn write_journal(path: &Path, steps: u64) -> LifelongTasks {
    let mut live = source();
    let (mut w, r) = open(path, &header(), &mut live).unwrap();
    assert_eq!(r, Recovered::default(), "a new journal recovers nothing");
    drive(&mut live, &mut w, 0, steps);
    let s = w.finish();
    assert_eq!((s.dropped, s.error.as_deref()), (0, None));
    assert!(s.written > 0 && s.fsyncs > 0, "{s:?}");
    live
}

/// A journal of `steps` driven steps at `temp(name)`: its path and its
/// lines, each with its newline.
fn journal_lines(name: &str, steps: u64) -> (PathBuf, Vec<String>) {
    let path = temp(name);
    write_journal(&path, steps);
    let text = std::fs::read_to_string(&path).unwrap();
    let lines = text.split_inclusive('\n').map(String::from).collect();
    (path, lines)
}

#[test]
fn replay_rebuilds_the_source_exactly() {
    let path = temp("exact");
    let mut live = write_journal(&path, 60);
    let mut again = source();
    let (mut w, r) = open(&path, &header(), &mut again).unwrap();
    assert!(r.completed > 0 && r.in_progress > 0, "{r:?}");
    assert_eq!(snapshot(&again), snapshot(&live));
    assert_eq!(again.completed(), live.completed());
    assert_eq!(
        (r.issued, r.completed),
        (live.ledger().issued, live.ledger().completed)
    );
    // Both go on identically: same next ids and stations.
    drive(&mut again, &mut w, 60, 40);
    let mut sink = open(&temp("sink"), &header(), &mut source()).unwrap().0;
    drive(&mut live, &mut sink, 60, 40);
    assert_eq!(snapshot(&again), snapshot(&live));
    assert_eq!(again.completed(), live.completed());
    w.finish();
    sink.finish();
    // The appended journal replays to the same state again.
    let mut third = source();
    let (w, r) = open(&path, &header(), &mut third).unwrap();
    w.finish();
    assert_eq!(snapshot(&third), snapshot(&live));
    assert!(third.ledger().is_consistent() && r.issued == live.ledger().issued);
}

#[test]
fn every_line_prefix_replays_consistently() {
    let (_, lines) = journal_lines("prefix", 40);
    let cut = temp("prefix-cut");
    for n in 1..=lines.len() {
        std::fs::write(&cut, lines[..n].concat()).unwrap();
        let j = read(&cut).unwrap().unwrap();
        let mut src = source();
        let r = replay(&j, &header(), &mut src).unwrap();
        assert_eq!(r.events as usize, n - 1);
        assert!(src.ledger().is_consistent());
        assert_eq!(r.issued, r.completed + r.in_progress);
    }
}

#[test]
fn torn_last_line_is_cut_and_the_prefix_recovered() {
    let path = temp("torn");
    let live = write_journal(&path, 30);
    let whole = std::fs::read(&path).unwrap();
    let mut torn = whole.clone();
    torn.extend_from_slice(b"C 31 2 1");
    std::fs::write(&path, &torn).unwrap();
    let mut src = source();
    let (w, r) = open(&path, &header(), &mut src).unwrap();
    w.finish();
    assert_eq!(r.torn_bytes, 8);
    assert_eq!(snapshot(&src), snapshot(&live));
    assert_eq!(
        std::fs::read(&path).unwrap(),
        whole,
        "torn tail cut off the file"
    );
}

#[test]
fn garbled_line_is_an_error_naming_file_and_line() {
    let (path, mut lines) = journal_lines("garbled", 30);
    // Flip a digit of line 3's step: the checksum no longer matches.
    lines[2] = lines[2].replacen(' ', " 9", 1);
    std::fs::write(&path, lines.concat()).unwrap();
    let err = open(&path, &header(), &mut source()).err().unwrap();
    let msg = err.to_string();
    assert!(msg.contains(&format!("{}:3:", path.display())), "{msg}");
    assert!(msg.contains("checksum"), "{msg}");
}

#[test]
fn a_missing_event_contradicts_the_replay() {
    let (path, lines) = journal_lines("missing", 30);
    // Drop the first pick-up line: its completion no longer fits.
    let p = lines.iter().position(|l| l.starts_with("P ")).unwrap();
    let kept: String = lines
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != p)
        .map(|(_, l)| l.as_str())
        .collect();
    std::fs::write(&path, kept).unwrap();
    let msg = open(&path, &header(), &mut source())
        .err()
        .unwrap()
        .to_string();
    assert!(
        msg.starts_with(&format!("journal {}:", path.display())),
        "{msg}"
    );
    assert!(msg.contains("AGV"), "{msg}");
}

#[test]
fn a_journal_of_another_scenario_is_refused() {
    let path = temp("other");
    write_journal(&path, 10);
    let other = JournalHeader {
        seed: 8,
        ..header()
    };
    let msg = open(&path, &other, &mut source())
        .err()
        .unwrap()
        .to_string();
    assert!(msg.contains(":1:") && msg.contains("seed=7"), "{msg}");
}

#[test]
fn a_bad_line_parses_to_a_clear_reason() {
    for (body, want) in [
        ("X 1 2 3 4", "unknown event kind"),
        ("I 1 2 3 4", "fields"),
        ("P 1 two 3 4", "bad AGV id"),
        ("C 1 2 3 99999999999", "grid out of range"),
    ] {
        let err = JournalEvent::parse(body).unwrap_err();
        assert!(err.contains(want), "{body}: {err}");
    }
    assert_eq!(unseal("C 1 2 3 4"), Err("no checksum".into()));
}

#[test]
fn one_shot_tasks_replay_too() {
    let w = warehouse_a(WarehouseSize::G1);
    let pairs = [(5, 40), (7, 90), (300, 12)];
    let mk = || OneShotTasks::new(&w.map, pairs).unwrap();
    let h = JournalHeader {
        agents: 3,
        workload: "one-shot".into(),
        ..header()
    };
    let path = temp("oneshot");
    let mut live = mk();
    let (mut jw, _) = open(&path, &h, &mut live).unwrap();
    for agv in 0..3 {
        let task = live.assign(agv, 1).unwrap().unwrap();
        jw.push(JournalEvent::Issued { step: 1, agv, task });
    }
    let a = live.arrive(1, 90, 5);
    jw.push(JournalEvent::of_arrival(a, 1, 90, 5).unwrap());
    jw.finish();
    let mut again = mk();
    let (jw, r) = open(&path, &h, &mut again).unwrap();
    jw.finish();
    assert_eq!((r.issued, r.completed, r.in_progress), (3, 1, 2));
    assert_eq!(again.completed(), live.completed());
    assert_eq!(
        again.assign(1, 9).unwrap(),
        None,
        "a done AGV gets no second task"
    );
}

mod compaction;
