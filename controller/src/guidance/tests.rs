//! Fields against a u16 BFS: patches, refreshes, anchors, the worker.

use super::*;

#[test]
fn acquire_computes_and_evicts_only_unreferenced() {
    let mut m = CoarseMap::new_free("t", 4, 1).unwrap();
    m.set_blocked(2, true);
    let mut f = GuidanceFields::new(&m, 1);
    assert!(f.acquire(0));
    assert_eq!(f.distance(0, 1), 1);
    assert_eq!(f.distance(0, 3), u32::MAX, "behind the wall");
    assert!(!f.acquire(3), "the only slot is referenced");
    assert_eq!(f.distance(3, 0), 3, "falls back to Manhattan");
    f.release(0);
    assert!(f.acquire(3));
    assert_eq!(f.exact(0, 1), None);
    assert_eq!(f.exact(3, 3), Some(0));
}

/// Random blocks and frees: patched and refreshed fields always equal
/// a fresh BFS on the changed map, with far fewer BFS runs than
/// rebuilding every field per change.
#[test]
fn map_changes_patch_or_refresh_exactly() {
    use rand::{Rng, SeedableRng};
    let mut map = hr_model::map::random_map(30, 0.15, 4).unwrap();
    let base = map.clone();
    let goals: Vec<GridId> = (0..map.len() as GridId)
        .filter(|&g| !map.is_blocked(g))
        .step_by(37)
        .collect();
    let mut f = GuidanceFields::new(&map, goals.len());
    for &g in &goals {
        assert!(f.acquire(g));
    }
    let start_runs = f.bfs_runs();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut changes = 0;
    for _ in 0..300 {
        let g = rng.random_range(0..map.len() as GridId);
        if base.is_blocked(g) {
            continue;
        }
        let blocked = !map.is_blocked(g);
        map.set_blocked(g, blocked);
        f.map_changed(&map, g, blocked);
        changes += 1;
        if rng.random_bool(0.3) {
            while f.refresh(0) > 0 {}
            let mut want = vec![0u16; map.len()];
            let mut q = vec![0; map.len()];
            for &goal in &goals {
                map.bfs_distances(goal, &mut want, &mut q);
                for v in 0..map.len() as GridId {
                    assert_eq!(
                        f.exact(goal, v),
                        Some(wide(want[v as usize])),
                        "goal {goal} grid {v}"
                    );
                }
            }
        }
    }
    let runs = f.bfs_runs() - start_runs;
    let rebuild_all = (changes * goals.len()) as u64;
    assert!(runs * 4 < rebuild_all, "{runs} BFS runs vs {rebuild_all}");
}

fn wide(d: u16) -> u32 {
    if d == u16::MAX { u32::MAX } else { d as u32 }
}

/// Anchors carried along random walks (runs, jumps, goal changes), and
/// the one- and two-step queries around them, equal a u16 BFS field
/// everywhere.
#[test]
fn two_bit_fields_decode_exactly_around_anchors() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for seed in 0..6 {
        let map = hr_model::map::random_map(37, 0.25, seed).unwrap();
        let free: Vec<GridId> = (0..map.len() as GridId)
            .filter(|&g| !map.is_blocked(g))
            .collect();
        let mut f = GuidanceFields::new(&map, 3);
        let (mut want, mut q) = (vec![0u16; map.len()], vec![0; map.len()]);
        let mut goal = free[0];
        let mut at = free[1];
        let mut anchor = Anchor::NONE;
        for round in 0..400 {
            if round % 100 == 0 {
                f.release(goal);
                goal = free[rng.random_range(0..free.len())];
                assert!(f.acquire(goal));
                map.bfs_distances(goal, &mut want, &mut q);
            }
            // Mostly straight runs of 1..4 grids, sometimes a jump.
            if rng.random_bool(0.05) {
                at = free[rng.random_range(0..free.len())];
            } else {
                let dir = Dir::ALL[rng.random_range(0..4)];
                for _ in 0..rng.random_range(1..5) {
                    match map.free_neighbor(at, dir) {
                        Some(n) => at = n,
                        None => break,
                    }
                }
            }
            anchor = f.locate(goal, at, anchor);
            assert_eq!(anchor.dist, wide(want[at as usize]), "anchor at {at}");
            for d1 in Dir::ALL {
                let Some(n) = map.free_neighbor(at, d1) else {
                    continue;
                };
                let dn = f.step(goal, at, anchor.dist, n);
                assert_eq!(dn, wide(want[n as usize]), "step {at} -> {n}");
                assert_eq!(f.near(goal, anchor, n), dn);
                for d2 in Dir::ALL {
                    if let Some(m) = map.free_neighbor(n, d2) {
                        assert_eq!(f.near(goal, anchor, m), wide(want[m as usize]), "near {m}");
                    }
                }
            }
        }
        assert!(
            f.walks() < 60,
            "{} walks: anchors mostly follow their runs",
            f.walks()
        );
    }
}

#[test]
fn a_field_takes_two_bits_per_grid() {
    let m = CoarseMap::new_free("t", 2000, 2000).unwrap();
    assert_eq!(GuidanceFields::field_bytes(&m), 1_000_000);
    let f = GuidanceFields::with_budget(&m, 1000, 100 << 20);
    assert_eq!(f.capacity(), 104);
}

#[test]
fn refresh_spends_its_budget_and_no_more() {
    let mut m = CoarseMap::new_free("t", 10, 1).unwrap();
    let mut f = GuidanceFields::new(&m, 3);
    for g in [0, 1, 2] {
        assert!(f.acquire(g));
    }
    // A wall at 5 cuts every goal from the right half.
    m.set_blocked(5, true);
    f.map_changed(&m, 5, true);
    let runs = f.bfs_runs();
    assert_eq!(f.refresh(10), 2, "one field of 10 grids per 10");
    assert_eq!(f.bfs_runs(), runs + 1);
    assert_eq!(f.refresh(25), 0);
    assert_eq!(f.distance(0, 7), u32::MAX);
}

/// Waits until the worker's fields are in.
fn install_all(f: &mut GuidanceFields, goals: &[GridId]) {
    for _ in 0..20_000 {
        f.install(usize::MAX, std::time::Duration::ZERO);
        if goals.iter().all(|&g| !f.pending(g)) {
            return;
        }
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    panic!("the guidance worker never answered");
}

/// Fields made off the loop equal inline ones; a goal reads as without
/// a field until its field is in.
#[test]
fn worker_fields_equal_inline_fields() {
    let map = hr_model::map::random_map(41, 0.2, 9).unwrap();
    let goals: Vec<GridId> = (0..map.len() as GridId)
        .filter(|&g| !map.is_blocked(g))
        .step_by(97)
        .collect();
    let mut inline = GuidanceFields::new(&map, goals.len());
    let mut off = GuidanceFields::new(&map, goals.len())
        .with_worker(&map)
        .unwrap();
    assert!(off.off_thread());
    for &g in &goals {
        assert!(inline.acquire(g) && off.acquire(g));
        assert!(!off.has_field(g) || !off.pending(g));
    }
    install_all(&mut off, &goals);
    for &g in &goals {
        assert!(off.has_field(g));
        for v in (0..map.len() as GridId).step_by(7) {
            assert_eq!(off.exact(g, v), inline.exact(g, v), "goal {g} grid {v}");
        }
    }
}

/// Operator blocks while fields are at the worker: each field ends as a
/// fresh BFS of the final map.
#[test]
fn worker_fields_catch_up_with_map_changes() {
    use rand::{Rng, SeedableRng};
    let mut map = hr_model::map::random_map(30, 0.1, 2).unwrap();
    let base = map.clone();
    let goals: Vec<GridId> = (0..map.len() as GridId)
        .filter(|&g| !map.is_blocked(g))
        .step_by(61)
        .collect();
    let mut f = GuidanceFields::new(&map, goals.len())
        .with_worker(&map)
        .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    for &g in &goals {
        assert!(f.acquire(g));
    }
    for _ in 0..200 {
        let g = rng.random_range(0..map.len() as GridId);
        if base.is_blocked(g) || goals.contains(&g) {
            continue;
        }
        let blocked = !map.is_blocked(g);
        map.set_blocked(g, blocked);
        f.map_changed(&map, g, blocked);
        f.install(rng.random_range(0..3), std::time::Duration::ZERO);
        f.refresh(0);
    }
    for _ in 0..20_000 {
        f.install(usize::MAX, std::time::Duration::ZERO);
        if f.refresh(usize::MAX) == 0 && goals.iter().all(|&g| !f.pending(g)) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    let (mut want, mut q) = (vec![0u16; map.len()], vec![0; map.len()]);
    for &goal in &goals {
        map.bfs_distances(goal, &mut want, &mut q);
        for v in 0..map.len() as GridId {
            assert_eq!(
                f.exact(goal, v),
                Some(wide(want[v as usize])),
                "goal {goal} grid {v}"
            );
        }
    }
}

#[test]
fn a_goal_off_the_map_gets_no_field() {
    let m = CoarseMap::new_free("t", 3, 3).unwrap();
    let mut f = GuidanceFields::new(&m, 2);
    assert!(!f.acquire(9), "grid 9 is past a 3 x 3 map");
    assert!(!f.has_field(9) && !f.pending(9));
    assert!(f.acquire(8));
}

/// Prefetches are hints: any goal and grid, a field or none, in range or
/// not (the step also asks for AGVs without a goal, `NONE_ID`),
/// neither panics nor changes a distance.
#[test]
fn prefetches_take_any_goal_and_grid_and_change_nothing() {
    let m = CoarseMap::new_free("t", 5, 5).unwrap();
    let mut f = GuidanceFields::new(&m, 1);
    assert!(f.acquire(12));
    let before: Vec<u32> = (0..25).map(|g| f.distance(12, g)).collect();
    for goal in [12, 3, 24, 25, GridId::MAX] {
        f.prefetch_goal(goal);
        for g in [0, 12, 24, 25, 1 << 20, GridId::MAX] {
            f.prefetch(goal, g);
        }
    }
    let after: Vec<u32> = (0..25).map(|g| f.distance(12, g)).collect();
    assert_eq!(before, after);
    assert_eq!(after[0], 4);
}
