//! Controller kill + restart with the task journal (`agv-sim control
//! --ledger`): real processes over iceoryx2 on the lifelong warehouse
//! stream. A SIGKILLed controller is restarted with the same journal and
//! prefix; it must take over the running drivers at their step and finish
//! the run without losing or duplicating a task. Needs the binaries built
//! first: `cargo build --release --workspace --bins`.

use agv_sim::checkpoint::Checkpoint;
use agv_sim::journal::{self, JournalEvent, Reached};
use hirad_tests::{Lines, Proc, Run, assert_clean, finish, u, unique_prefix};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

const MAP: &str = "warehouse-a:g1";
const AGENTS: usize = 24;
const DRIVERS: u32 = 2;
const SEED: u64 = 3;

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(unique_prefix(tag));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn run(prefix: &str) -> Run<'_> {
    Run::new(prefix, MAP, AGENTS, DRIVERS, SEED)
}

fn control(prefix: &str, ledger: &Path, steps: u64) -> (Proc, Lines) {
    control_with(prefix, ledger, steps, &[])
}

fn control_with(prefix: &str, ledger: &Path, steps: u64, extra: &[&str]) -> (Proc, Lines) {
    let (steps, ledger) = (steps.to_string(), ledger.display().to_string());
    let mut args = vec![
        "--steps",
        &steps,
        "--progress-every",
        "10",
        "--policy",
        "greedy",
        "--ledger",
        &ledger,
    ];
    args.extend_from_slice(extra);
    run(prefix).control(&args)
}

/// The header `agv-sim control` writes for this file's runs.
fn header() -> journal::JournalHeader {
    journal::JournalHeader {
        agents: AGENTS,
        seed: SEED,
        workload: "lifelong".into(),
        tasks: 1_000_000,
        map: MAP.into(),
    }
}

fn driver(prefix: &str, d: u32) -> Proc {
    // A 1 ms vehicle-link delay makes the run slow enough to kill mid-way.
    run(prefix).driver(d, &["--delay-ms", "1"])
}

/// A `checkpoint` line of the controller, if `line` is one.
fn parse_checkpoint(line: &str) -> Option<Checkpoint> {
    line.parse().ok()
}

/// Reads checkpoints until `completed >= tasks` (None on timeout).
fn until_completed(lines: &Lines, tasks: u64, timeout: Duration) -> Option<Checkpoint> {
    let until = std::time::Instant::now() + timeout;
    while std::time::Instant::now() < until {
        if let Some(c) = lines
            .next(Duration::from_millis(100))
            .as_deref()
            .and_then(parse_checkpoint)
            && c.completed >= tasks
        {
            return Some(c);
        }
    }
    None
}

/// Waits until the journal file holds at least `n` completions (in its
/// snapshot or as completion lines).
fn journaled_completions(path: &Path, n: u64, timeout: Duration) -> bool {
    let until = std::time::Instant::now() + timeout;
    while std::time::Instant::now() < until {
        if let Ok(Some(j)) = journal::read(path) {
            let snap = j.snapshot.map_or(0, |(_, s)| s.state.completed);
            let lines = j.events.iter();
            let c = lines.filter(|(_, e)| matches!(e, JournalEvent::Completed(_)));
            if snap + c.count() as u64 >= n {
                return true;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

/// The journal's own account, checked event by event from its snapshot
/// (ids 0..issued issued, those in flight on their AGVs, the rest done):
/// every id issued once, completed at most once and only after its issue,
/// at most one task in progress per AGV. Returns (issued, completed, in
/// progress, completion lines at or after `after`).
fn audit(path: &Path, after: u64) -> (u64, u64, u64, u64) {
    let j = journal::read(path)
        .expect("journal readable")
        .expect("journal has a header");
    let mut issued: BTreeMap<u32, u32> = BTreeMap::new(); // task -> AGV
    let mut done: BTreeSet<u32> = BTreeSet::new();
    let mut busy: BTreeMap<u32, u32> = BTreeMap::new(); // AGV -> task
    let mut late = 0;
    if let Some((line, snap)) = &j.snapshot {
        let s = &snap.state;
        for &(agv, a) in &s.active {
            assert!(
                busy.insert(agv, a.task.id).is_none(),
                "line {line}: AGV {agv} twice"
            );
        }
        let open: BTreeSet<u32> = busy.values().copied().collect();
        for id in 0..s.issued as u32 {
            issued.insert(id, u32::MAX);
            if !open.contains(&id) {
                done.insert(id);
            }
        }
        assert_eq!(
            done.len() as u64,
            s.completed,
            "line {line}: snapshot ledger"
        );
    }
    for (line, ev) in &j.events {
        match *ev {
            JournalEvent::Issued { agv, task, .. } => {
                assert!(
                    issued.insert(task.id, agv).is_none(),
                    "line {line}: task {} issued twice",
                    task.id
                );
                assert!(
                    busy.insert(agv, task.id).is_none(),
                    "line {line}: AGV {agv} got a second task"
                );
            }
            JournalEvent::PickedUp(Reached { agv, task, .. }) => {
                assert_eq!(busy.get(&agv), Some(&task), "line {line}: pick-up");
            }
            JournalEvent::Completed(Reached {
                step, agv, task, ..
            }) => {
                assert_eq!(busy.remove(&agv), Some(task), "line {line}: completion");
                assert!(
                    done.insert(task),
                    "line {line}: task {task} completed twice"
                );
                late += u64::from(step >= after);
            }
        }
    }
    let ids: BTreeSet<u32> = issued.keys().copied().collect();
    let open: BTreeSet<u32> = busy.values().copied().collect();
    assert_eq!(
        ids,
        done.union(&open).copied().collect(),
        "every issued task is completed or in progress"
    );
    (ids.len() as u64, done.len() as u64, open.len() as u64, late)
}

#[test]
fn killed_controller_restarts_without_losing_or_duplicating_a_task() {
    let prefix = unique_prefix("restart");
    let dir = temp_dir("restart");
    let ledger = dir.join("tasks.journal");
    let steps = 2_500;
    let (mut ctl, lines) = control(&prefix, &ledger, steps);
    let mut d0 = driver(&prefix, 0);
    let mut d1 = driver(&prefix, 1);
    let before = until_completed(&lines, 5, Duration::from_secs(120))
        .expect("first controller completed 5 tasks");
    // Some completions are on disk (the newest may still be in flight:
    // that lost tail is part of what the restart must cope with).
    assert!(
        journaled_completions(&ledger, 3, Duration::from_secs(30)),
        "journal has completions"
    );
    ctl.kill(); // SIGKILL mid-run
    let mut last = before;
    while let Some(l) = lines.next(Duration::from_millis(200)) {
        if let Some(c) = parse_checkpoint(&l) {
            last = c;
        }
    }
    assert_eq!(last.totals.collisions, 0, "no collision before the kill");
    assert_eq!(
        last.totals.kinematic_violations, 0,
        "no kinematic violation before the kill"
    );
    assert!(last.step < steps, "killed mid-run, at {}", last.step);

    let (mut ctl2, lines2) = control(&prefix, &ledger, steps);
    let r = finish(&mut ctl2, &lines2, Duration::from_secs(180));
    for d in [&mut d0, &mut d1] {
        let s = d.wait_for(Duration::from_secs(15)).expect("driver exits");
        assert!(s.success(), "{} ended on end-of-run: {s}", d.name);
    }

    let start = u(&r, "start_step");
    assert!(
        start >= last.step,
        "took over at the drivers' step {start}, not step 0 (killed after {})",
        last.step
    );
    assert_eq!(u(&r, "end_step"), steps, "{r}");
    assert_eq!(u(&r, "steps"), steps - start, "{r}");
    assert_eq!(u(&r, "drivers_lost"), 0, "{r}");
    assert_eq!(u(&r, "collisions"), 0, "{r}");
    assert_eq!(u(&r, "kinematic_violations"), 0, "{r}");
    assert!(u(&r, "recovered_from_journal") > 0, "{r}");
    assert!(u(&r, "recovered_completed") >= 3, "{r}");
    assert!(u(&r, "completed_this_run") > 0, "fleet kept moving: {r}");
    assert_eq!(r["ledger_consistent"], true, "{r}");
    assert_eq!(u(&r, "journal_events_dropped"), 0, "{r}");

    let (issued, completed, open, after) = audit(&ledger, start);
    assert_eq!(issued, u(&r, "tasks_issued"), "{r}");
    assert_eq!(completed, u(&r, "tasks_completed"), "{r}");
    assert_eq!(open, u(&r, "tasks_in_progress"), "{r}");
    assert_eq!(issued, completed + open);
    assert!(after > 0, "tasks completed after the restart");
    drop((d0, d1));
    assert_clean(&prefix);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Polls (every 50 us) until `path` exists, noting the largest size of
/// `journal` seen meanwhile; false on timeout.
fn appears(path: &Path, journal: &Path, largest: &mut u64, timeout: Duration) -> bool {
    let until = std::time::Instant::now() + timeout;
    while std::time::Instant::now() < until {
        if path.exists() {
            return true;
        }
        *largest = (*largest).max(std::fs::metadata(journal).map_or(0, |m| m.len()));
        std::thread::sleep(Duration::from_micros(50));
    }
    false
}

#[test]
fn controller_killed_during_compaction_keeps_every_task_and_a_bounded_journal() {
    let prefix = unique_prefix("compact");
    let dir = temp_dir("compact");
    let ledger = dir.join("tasks.journal");
    let tmp = journal::tmp_path(&ledger);
    let (steps, every) = (3_000, 8);
    // Compaction every 8 events: one every few HR-steps.
    let extra = ["--journal-compact-every", "8"];
    let bound = journal::size_bound(&header(), every);
    let size = || std::fs::metadata(&ledger).map_or(0, |m| m.len());
    let (mut ctl, mut lines) = control_with(&prefix, &ledger, steps, &extra);
    let mut d0 = driver(&prefix, 0);
    let mut d1 = driver(&prefix, 1);
    let (mut before, mut during, mut largest) = ((0, 0), 0, 0);
    for kill in 0..4 {
        until_completed(&lines, before.1 + 3, Duration::from_secs(120))
            .unwrap_or_else(|| panic!("controller {kill} completed 3 more tasks"));
        let began = appears(&tmp, &ledger, &mut largest, Duration::from_secs(30));
        assert!(began, "a compaction began");
        ctl.kill(); // SIGKILL while FILE.tmp is being written, or just after
        // A FILE.tmp left behind: killed before the rename.
        during += u64::from(tmp.exists());
        while let Some(l) = lines.next(Duration::from_millis(200)) {
            let c = parse_checkpoint(&l);
            assert!(c.is_none_or(|c| c.totals.collisions == 0), "{l}");
        }
        largest = largest.max(size());
        let (issued, completed, open, _) = audit(&ledger, 0);
        assert_eq!(issued, completed + open);
        assert!(
            issued >= before.0 && completed >= before.1,
            "kill {kill}: the journal went back from {before:?} to ({issued}, {completed})"
        );
        before = (issued, completed);
        (ctl, lines) = control_with(&prefix, &ledger, steps, &extra);
    }
    // Measured: nearly every kill lands before the rename (fsync of the
    // new file takes longer than the kill); two make the point.
    assert!(
        during >= 2,
        "{during} of 4 kills hit a compaction in progress"
    );
    let r = finish(&mut ctl, &lines, Duration::from_secs(240));
    for d in [&mut d0, &mut d1] {
        let s = d.wait_for(Duration::from_secs(15)).expect("driver exits");
        assert!(s.success(), "{} ended on end-of-run: {s}", d.name);
    }
    assert!(!tmp.exists(), "no FILE.tmp after a clean end");
    assert_eq!(u(&r, "end_step"), steps, "{r}");
    assert_eq!(u(&r, "collisions"), 0, "{r}");
    assert_eq!(r["ledger_consistent"], true, "{r}");
    assert_eq!(
        r["journal_compaction_error"],
        serde_json::Value::Null,
        "{r}"
    );
    assert_eq!(u(&r, "journal_events_dropped"), 0, "{r}");
    assert!(u(&r, "journal_compactions") > 0, "{r}");
    assert!(u(&r, "journal_snapshot_events") > 0, "{r}");
    // The last restart recovered exactly what the journal held at the kill.
    assert_eq!(
        (u(&r, "recovered_issued"), u(&r, "recovered_completed")),
        before,
        "{r}"
    );
    assert!(u(&r, "completed_this_run") > 0, "fleet kept moving: {r}");
    let (issued, completed, open, _) = audit(&ledger, 0);
    assert_eq!(issued, u(&r, "tasks_issued"), "{r}");
    assert_eq!(completed, u(&r, "tasks_completed"), "{r}");
    assert_eq!(open, u(&r, "tasks_in_progress"), "{r}");
    largest = largest.max(size());
    assert!(
        largest <= bound,
        "journal reached {largest} bytes > bound {bound}"
    );
    eprintln!("{during}/4 kills during compaction; journal at most {largest} B, bound {bound} B");
    drop((d0, d1));
    assert_clean(&prefix);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn garbled_journal_is_refused_with_file_and_line() {
    let dir = temp_dir("garbled");
    let ledger = dir.join("tasks.journal");
    // A well-formed header for this scenario, then a garbled event line.
    let spec = MAP.parse().expect("map spec");
    let mut sc = agv_sim::scenario::build(&spec, None, AGENTS, SEED, 1_000_000).unwrap();
    let (mut w, _) =
        journal::open(&ledger, &header(), sc.workload.source()).expect("journal created");
    w.push(JournalEvent::Completed(Reached {
        step: 1,
        agv: 0,
        task: 0,
        grid: 0,
    }));
    w.finish();
    let mut text = std::fs::read_to_string(&ledger).unwrap();
    text = text.replacen("C 1 0", "C 7 0", 1);
    std::fs::write(&ledger, text).unwrap();
    let prefix = unique_prefix("garbled");
    let ledger_arg = ledger.display().to_string();
    let out = run(&prefix).control_output(&["--policy", "greedy", "--ledger", &ledger_arg]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "refused: {err}");
    assert!(
        err.contains(&format!("{}:2:", ledger.display())) && err.contains("checksum"),
        "error names file:line and the cause: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn demo_with_controller_kills_keeps_every_task_and_stays_safe() {
    let prefix = unique_prefix("chaos");
    let dir = temp_dir("chaos");
    let ledger = dir.join("tasks.journal");
    let steps = 3_000u64;
    let (steps_arg, ledger_arg) = (steps.to_string(), ledger.display().to_string());
    let (mut demo, lines) = run(&prefix).demo(&[
        "--steps",
        &steps_arg,
        "--policy",
        "greedy",
        "--kill-controller-every",
        "800",
        "--ledger",
        &ledger_arg,
        "--json",
    ]);
    let r = finish(&mut demo, &lines, Duration::from_secs(240));
    assert!(u(&r, "controller_restarts") >= 2, "{r}");
    assert_eq!(
        u(&r, "end_step"),
        steps,
        "ran the requested steps in total: {r}"
    );
    assert!(
        u(&r, "start_step") > 0,
        "last controller took over mid-run: {r}"
    );
    assert_eq!(u(&r, "collisions_all_runs"), 0, "{r}");
    assert_eq!(u(&r, "kinematic_violations_all_runs"), 0, "{r}");
    let runs = r["controller_runs"].as_array().expect("controller_runs");
    assert_eq!(runs.len() as u64, u(&r, "controller_restarts") + 1, "{r}");
    assert!(runs.iter().all(|run| run["collisions"] == 0), "{r}");
    assert_eq!(r["ledger_consistent"], true, "{r}");
    assert!(u(&r, "completed_this_run") > 0, "{r}");
    for k in ["rss_start_kb", "rss_end_kb"] {
        assert!(
            r[k]["controller"].as_u64().is_some_and(|kb| kb > 0),
            "{k}: {r}"
        );
    }
    let (issued, completed, open, _) = audit(&ledger, 0);
    assert_eq!(
        (issued, completed, open),
        (
            u(&r, "tasks_issued"),
            u(&r, "tasks_completed"),
            u(&r, "tasks_in_progress")
        )
    );
    assert_clean(&prefix);
    let _ = std::fs::remove_dir_all(&dir);
}
