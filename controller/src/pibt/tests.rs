use super::*;
use hr_model::map::{CoarseMap, Dir};

/// AGVs ranking their candidates by BFS distance to their goals (their
/// own grid by its distance too), with an access rule per grid.
struct World {
    map: CoarseMap,
    pos: Vec<GridId>,
    dist: Vec<Vec<u16>>,
    closed: Vec<GridId>,
    leaving: Vec<GridId>,
    /// Plans made so far: ties between equal candidates change with it.
    t: u64,
}

impl World {
    fn new(map: CoarseMap, pos: Vec<GridId>, goal: Vec<GridId>) -> World {
        let mut q = vec![0; map.len()];
        let dist = goal
            .iter()
            .map(|&g| {
                let mut f = vec![u16::MAX; map.len()];
                map.bfs_distances(g, &mut f, &mut q);
                f
            })
            .collect();
        World {
            map,
            pos,
            dist,
            closed: vec![],
            leaving: vec![],
            t: 0,
        }
    }
    fn plan(&mut self, order: &[u32]) -> Inheritance {
        let mut inh = Inheritance::new(self.map.len(), self.pos.len());
        for (i, &p) in self.pos.iter().enumerate() {
            inh.join(i as u32, p);
        }
        for &i in order {
            inh.solve(i, self);
        }
        self.t += 1;
        inh
    }
}

impl Ground for World {
    fn candidates(&mut self, agv: u32, _pusher: u32) -> [GridId; CANDIDATES] {
        let at = self.pos[agv as usize];
        let mut c: Vec<GridId> = Dir::ALL
            .into_iter()
            .filter_map(|d| self.map.free_neighbor(at, d))
            .collect();
        c.push(at);
        let tie = |g: GridId| {
            (g as u64 ^ self.t.wrapping_mul(0x9E37_79B9)).wrapping_mul(0xBF58_476D_1CE4_E5B9) >> 40
        };
        c.sort_by_key(|&g| (self.dist[agv as usize][g as usize], tie(g)));
        let mut out = [NONE_ID; CANDIDATES];
        out[..c.len()].copy_from_slice(&c);
        out
    }
    fn access(&self, _: u32, g: GridId) -> Access {
        if self.closed.contains(&g) {
            Access::Closed
        } else if self.leaving.contains(&g) {
            Access::Leaving
        } else {
            Access::Open
        }
    }
}

#[test]
fn the_higher_priority_agv_pushes_a_blocker_down_the_corridor() {
    // 1 x 5 corridor: AGV 0 at 1 heading for 4, AGV 1 at 2 heading for 3.
    let mut w = World::new(
        CoarseMap::new_free("t", 5, 1).unwrap(),
        vec![1, 2],
        vec![4, 3],
    );
    let inh = w.plan(&[0, 1]);
    assert_eq!(inh.next(0), Some(2), "moves on");
    assert_eq!(inh.next(1), Some(3), "pushed on, never onto its pusher");
    assert_eq!(inh.pushed_by(1), Some(0));
}

#[test]
fn a_failed_push_backtracks() {
    // A T: corridor 0-1-2 with a side grid 4 below 1. AGV 0 on 1 wants 2,
    // AGV 1 on 2 wants 0, AGV 2 rests on the side grid 4 and wants it.
    let mut map = CoarseMap::new_free("t", 3, 2).unwrap();
    map.set_blocked(3, true);
    map.set_blocked(5, true);
    let mut w = World::new(map, vec![1, 2, 4], vec![2, 0, 4]);
    w.closed.push(0); // 0 is held by an AGV that does not take part
    let inh = w.plan(&[0, 1, 2]);
    // AGV 1 cannot leave 2 but onto its pusher (cornered); AGV 0 cannot
    // give way (0 closed, 4 held by one that cannot move): AGV 0 stays.
    assert_eq!(inh.next(0), Some(1));
    assert_eq!(inh.next(1), Some(2));
}

#[test]
fn a_pusher_gives_way_to_an_agv_cornered_behind_it() {
    // Corridor 0-1-2, AGV 1 on the dead end 2 wants 0, AGV 0 on 1 wants 2:
    // staying would keep both where they are for ever. AGV 0 gives way to
    // 0, and AGV 1 follows it out on its own turn.
    let map = CoarseMap::new_free("t", 3, 1).unwrap();
    let mut w = World::new(map, vec![1, 2], vec![2, 0]);
    let inh = w.plan(&[0, 1]);
    assert_eq!(inh.next(0), Some(0));
    assert_eq!(inh.next(1), Some(1));
    assert_eq!(inh.pushed_by(1), None);
}

#[test]
fn closed_grids_are_never_taken_and_leaving_ones_are_taken_without_a_push() {
    let mut w = World::new(CoarseMap::new_free("t", 4, 1).unwrap(), vec![1], vec![3]);
    w.closed = vec![2];
    assert_eq!(w.plan(&[0]).next(0), Some(1), "the way on is closed: stays");
    w.closed.clear();
    w.leaving = vec![2];
    let inh = w.plan(&[0]);
    assert_eq!(inh.next(0), Some(2), "waits for the leaving mover");
    assert_eq!(inh.pushed_by(0), None);
}

#[test]
fn every_participant_is_decided_once_with_disjoint_reservations() {
    // A full 4 x 4 room but one grid, everyone one grid on.
    let map = CoarseMap::new_free("t", 4, 4).unwrap();
    let pos: Vec<GridId> = (0..15).collect();
    let goals: Vec<GridId> = (0..15).map(|g| (g + 1) % 16).collect();
    let mut w = World::new(map, pos.clone(), goals);
    let order: Vec<u32> = (0..15).rev().collect();
    let inh = w.plan(&order);
    let mut seen = std::collections::HashSet::new();
    for i in 0..15u32 {
        let n = inh.next(i).expect("decided");
        assert!(seen.insert(n), "grid {n} reserved twice");
        assert_eq!(inh.reserved_by(n), Some(i));
    }
    assert!(
        (0..15).any(|i| inh.next(i) != Some(pos[i as usize])),
        "someone moves"
    );
}

#[test]
fn a_full_ring_is_not_rotated_but_a_ring_with_a_gap_moves() {
    // 2 x 2: AGVs on 0, 1, 3 each want the next grid clockwise (0 -> 1 ->
    // 3 -> 2 -> 0). With the gap on 2 it is a push chain ending in the gap
    // (each waits for the one ahead, the last for nobody); a full ring must
    // not be planned as a rotation, which the claims would never let move.
    let ring = |g: GridId| match g {
        0 => 1,
        1 => 3,
        3 => 2,
        _ => 0,
    };
    let map = CoarseMap::new_free("t", 2, 2).unwrap();
    let pos: Vec<GridId> = vec![0, 1, 3];
    let mut w = World::new(
        map.clone(),
        pos.clone(),
        pos.iter().map(|&g| ring(g)).collect(),
    );
    let inh = w.plan(&[0, 1, 2]);
    for i in 0..3u32 {
        assert_eq!(inh.next(i), Some(ring(pos[i as usize])), "AGV {i} moves on");
    }
    assert_eq!(inh.pushed_by(2), Some(1), "the chain ends in the gap");
    // Full ring of four: nobody may follow into a grid whose occupant waits.
    let pos: Vec<GridId> = vec![0, 1, 3, 2];
    let mut w = World::new(map, pos.clone(), pos.iter().map(|&g| ring(g)).collect());
    let inh = w.plan(&[0, 1, 2, 3]);
    let moving: Vec<u32> = (0..4)
        .filter(|&i| inh.next(i) != Some(pos[i as usize]))
        .collect();
    assert!(moving.len() < 4, "a rotation was planned: {moving:?}");
}

#[test]
fn long_push_chains_need_no_thread_stack() {
    // 20,000 AGVs in a 1 x 20,001 corridor, all pushed by the last one.
    let n = 20_000u32;
    let map = CoarseMap::new_free("t", n + 1, 1).unwrap();
    let pos: Vec<GridId> = (1..=n).collect();
    let goal: Vec<GridId> = (0..n).collect();
    let mut w = World::new(map, pos, goal);
    let mut inh = Inheritance::new(w.map.len(), n as usize);
    for i in 0..n {
        inh.join(i, i + 1);
    }
    inh.solve(n - 1, &mut w);
    assert!(
        (0..n).all(|i| inh.next(i) == Some(i)),
        "everyone moved left"
    );
}
