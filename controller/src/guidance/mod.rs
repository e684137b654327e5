//! Shortest-path distance fields to goal grids, kept in a pool sized at
//! start-up. Used by the active-deceleration rule (d_x vs d_xx, paper
//! "Alternating Decision-Velocity Control"), by PIBT-style coordination and
//! by the heuristic macro policy.
//!
//! A field is computed (BFS over the routing map, allocation free) when a
//! goal is first acquired and shared by every AGV with that goal; goals
//! without a field (the pool's memory is spent) fall back to Manhattan
//! distance, and [`GuidanceFields::acquire`] says so, so the caller counts
//! them.
//!
//! # Two bits per grid
//! A field stores `d mod 3` per grid (3 = unreachable), 2 bits, not the
//! distance itself: grid maps are bipartite, so the distances of adjacent
//! free grids differ by exactly 1, and `d mod 3` tells +1 from -1. Knowing
//! d at one grid (an [`Anchor`]) gives it at every neighbour in O(1)
//! ([`GuidanceFields::step`]); every query of the controller is at an
//! AGV's grid or a few grids from it along free grids. An anchor follows
//! its AGV from step to step along the straight run it drove; when that
//! fails (a new goal, a jump), d is recovered exactly by walking downhill
//! (each step to a neighbour of residue one less) to the goal, O(d).
//!
//! Why this layout: a 2,000 x 2,000 site has 4 million grids; u16 fields
//! take 8 MB each, so 100 AGVs with distinct goals need 800 MB, and a 512 MB
//! budget left most of them on Manhattan distance. At 2 bits a field is
//! 1 MB (100 MB for that fleet), and 10,000 goals on a 400 x 400 map fit
//! in 400 MB. Blocked or landmark schemes would lose exactness; sharing is
//! kept (one field per goal grid).
//!
//! # Operator blocks at bounded cost
//! A grid blocked or freed at run time changes a field only locally in most
//! cases, and whether it does is an O(1) test on the grid's neighbours:
//! - *Blocking* `g` changes nothing beyond `g` unless some neighbour `n`
//!   with `d(n) = d(g) + 1` has no other neighbour at `d(g)`: every
//!   shortest path through `g` continues through such an `n`, and an `n`
//!   with another predecessor keeps its distance (that predecessor's own
//!   shortest path cannot use `g`), hence so does everything behind it.
//! - *Freeing* `g` with at most one reachable neighbour `n` gives it
//!   `d(n) + 1` and changes nothing else; with more, the field is redone
//!   (residues cannot compare neighbours two grids apart).
//!
//! Unaffected fields are patched at `g` alone; affected ones are marked
//! stale and recomputed by [`GuidanceFields::refresh`] under a per-call
//! budget of BFS grids, so a burst of operator requests costs a bounded
//! amount per HR-step. A stale field still guides; where its residues no
//! longer step by 1, [`GuidanceFields::step`] and the downhill walk fall
//! back to Manhattan distance. Safety never depends on a field: masks and
//! claims read the map itself.

use crate::huge::HugeVec;
use hr_model::map::{CoarseMap, Dir, GridId, PaddedBfs};
use std::sync::atomic::{AtomicU64, Ordering};
use worker::{Job, Worker};

mod decode;
mod worker;

/// Residue of unreachable grids and obstacles.
const UNREACHED: u8 = 3;
/// Grids per stored word.
const PER_WORD: usize = 32;
/// Largest backlog of BFS work [`GuidanceFields::install`] waits for
/// (about 2 ms on this machine).
pub const WAIT_GRIDS: usize = 1 << 19;

/// The exact distance to a goal at one grid, for one computation of the
/// goal's field (`version`): what [`GuidanceFields::step`] starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Anchor {
    /// The grid.
    pub grid: GridId,
    /// Its distance in grids (`u32::MAX`: unreachable).
    pub dist: u32,
    /// Which field computation it was read from (0: none, Manhattan).
    pub version: u32,
}

impl Anchor {
    /// No anchor yet.
    pub const NONE: Anchor = Anchor {
        grid: GridId::MAX,
        dist: u32::MAX,
        version: 0,
    };
}

/// Pool of distance fields, one per goal in use.
pub struct GuidanceFields {
    grids: usize,
    words: usize,
    fields: HugeVec<u64>,
    slot_goal: Vec<GridId>,
    slot_refs: Vec<u32>,
    /// Slots ever taken (the first `used`; the rest are empty).
    used: usize,
    /// Version of each slot's current computation (unique, never 0).
    slot_version: Vec<u32>,
    next_version: u32,
    /// Slot + 1 per goal grid (0: none), flat by grid id.
    goal_slot: Vec<u32>,
    /// Slots whose field predates a map change that affects it.
    stale: Vec<bool>,
    stale_count: usize,
    /// Next slot [`refresh`](Self::refresh) looks at.
    cursor: usize,
    /// Full BFS runs so far (for the cost accounting of map changes).
    bfs_runs: u64,
    /// Downhill walks so far (anchors recovered from scratch; counted from
    /// the step's parallel phases).
    walks: AtomicU64,
    /// The inline BFS, its template kept in step with the routing map by
    /// [`map_changed`](Self::map_changed) (None with a worker).
    bfs: Option<PaddedBfs>,
    scratch: Vec<u16>,
    width: u32,
    /// Whether a slot's field is computed (else its job is in flight).
    ready: Vec<bool>,
    /// Whether a slot has a job at the worker.
    in_flight: Vec<bool>,
    /// Ticket of each slot's latest job.
    ticket: Vec<u32>,
    next_ticket: u32,
    /// Jobs sent to the worker and answers taken back.
    submitted: u64,
    received: u64,
    /// The preparer thread, when fields are computed off the loop.
    worker: Option<Worker>,
}

/// Packs BFS distances (`u16::MAX`: unreachable) into residues.
pub(crate) fn pack_residues(dist: &[u16], field: &mut [u64]) {
    for (w, chunk) in field.iter_mut().zip(dist.chunks(PER_WORD)) {
        let mut word = u64::MAX;
        for (k, &d) in chunk.iter().enumerate() {
            let r = if d == u16::MAX {
                UNREACHED
            } else {
                (d % 3) as u8
            };
            word &= !(3 << (2 * k));
            word |= (r as u64) << (2 * k);
        }
        *w = word;
    }
}

impl GuidanceFields {
    /// A pool for `map` holding at most `capacity` fields.
    pub fn new(map: &CoarseMap, capacity: usize) -> GuidanceFields {
        let grids = map.len();
        let words = grids.div_ceil(PER_WORD);
        // Flat by grid, as every per-grid table here: every query of the
        // step looks its goal up (2-4 per AGV), and a hash probe was 4% of
        // the step at 2,048 AGVs. 4 bytes per grid is 16 MB on a 2,000 x
        // 2,000 site, against 1 MB per field, and zero-filled pages only
        // become memory where goals are.
        let goal_slot = vec![0; grids];
        GuidanceFields {
            grids,
            words,
            fields: HugeVec::new(words * capacity, u64::MAX),
            slot_goal: vec![GridId::MAX; capacity],
            slot_refs: vec![0; capacity],
            used: 0,
            slot_version: vec![0; capacity],
            next_version: 1,
            goal_slot,
            stale: vec![false; capacity],
            stale_count: 0,
            cursor: 0,
            bfs_runs: 0,
            walks: AtomicU64::new(0),
            bfs: Some(PaddedBfs::for_map(map)),
            scratch: vec![0; grids],
            width: map.width(),
            ready: vec![false; capacity],
            in_flight: vec![false; capacity],
            ticket: vec![0; capacity],
            next_ticket: 1,
            submitted: 0,
            received: 0,
            worker: None,
        }
    }

    /// Computes fields on a worker thread from now on:
    /// [`acquire`](Self::acquire) and [`refresh`](Self::refresh) only queue
    /// jobs, and
    /// [`install`](Self::install) takes the finished fields. Until its
    /// field is in, a goal reads as without one (Manhattan) and
    /// [`pending`](Self::pending) says so. The BFS scratch moves to the
    /// worker.
    pub fn with_worker(mut self, map: &CoarseMap) -> std::io::Result<GuidanceFields> {
        self.worker = Some(Worker::spawn(map, self.words, self.capacity())?);
        self.bfs = None;
        self.scratch = Vec::new();
        Ok(self)
    }

    /// Whether fields are computed off the loop.
    pub fn off_thread(&self) -> bool {
        self.worker.is_some()
    }

    /// Whether `goal` holds a slot whose field is still being computed.
    pub fn pending(&self, goal: GridId) -> bool {
        self.slot_of(goal).is_some_and(|s| !self.ready[s])
    }

    /// Takes finished fields from the worker (at most `max` of them, each
    /// a copy of one field) into their slots, in the order they were asked
    /// for. When the jobs queued before this call are small work (at most
    /// [`WAIT_GRIDS`] grids of BFS in all), waits for them, spinning with
    /// no system call, up to `wait`: a worker that keeps up then hands
    /// every field over at the step after its request, whatever the thread
    /// timing, so lockstep runs repeat exactly. Bigger backlogs (a start-up
    /// of thousands) are taken as they come, never waited for. Returns how
    /// many were installed.
    pub fn install(&mut self, max: usize, wait: std::time::Duration) -> usize {
        let target = self.submitted;
        let backlog = (target - self.received) as usize * self.grids;
        let wait = if backlog <= WAIT_GRIDS {
            wait
        } else {
            std::time::Duration::ZERO
        };
        let until = std::time::Instant::now() + wait;
        let mut taken = 0;
        while taken < max {
            let Some(worker) = self.worker.as_mut() else {
                break;
            };
            let Some(done) = worker.poll() else {
                if self.received >= target || std::time::Instant::now() >= until {
                    break;
                }
                std::hint::spin_loop();
                continue;
            };
            self.received += 1;
            let s = done.slot as usize;
            let current = self.in_flight[s] && self.ticket[s] == done.ticket;
            let fresh = done.epoch == Some(worker.epoch());
            if current {
                self.fields[s * self.words..(s + 1) * self.words].copy_from_slice(&done.field);
                self.in_flight[s] = false;
                self.ready[s] = true;
                self.bump_version(s);
                self.bfs_runs += 1;
                if self.stale[s] && fresh {
                    self.stale[s] = false;
                    self.stale_count -= 1;
                } else if !self.stale[s] && !fresh {
                    self.stale[s] = true;
                    self.stale_count += 1;
                }
                taken += 1;
            }
            if let Some(worker) = self.worker.as_mut() {
                worker.recycle(done.field);
            }
        }
        taken
    }

    fn bump_version(&mut self, s: usize) {
        self.slot_version[s] = self.next_version;
        self.next_version = self.next_version.wrapping_add(1).max(1);
    }

    /// Sends slot `s`'s job to the worker.
    fn submit(&mut self, s: usize) {
        let Some(worker) = self.worker.as_mut() else {
            return;
        };
        let job = Job {
            slot: s as u32,
            ticket: self.next_ticket,
            goal: self.slot_goal[s],
        };
        if worker.submit(job) {
            self.submitted += 1;
            self.ticket[s] = job.ticket;
            self.next_ticket = self.next_ticket.wrapping_add(1).max(1);
            self.in_flight[s] = true;
        }
    }

    /// Bytes one field takes on `map`.
    pub fn field_bytes(map: &CoarseMap) -> usize {
        map.len().div_ceil(PER_WORD) * std::mem::size_of::<u64>()
    }

    /// A pool whose fields take at most `bytes` of memory.
    pub fn with_budget(map: &CoarseMap, wanted: usize, bytes: usize) -> GuidanceFields {
        let per_field = Self::field_bytes(map);
        GuidanceFields::new(map, wanted.min(bytes / per_field.max(1)).max(1))
    }

    /// Number of slots.
    pub fn capacity(&self) -> usize {
        self.slot_goal.len()
    }

    /// Takes a reference on `goal`'s field, computing it if needed. Returns
    /// false when every slot is referenced or `goal` is off the map (the goal
    /// then uses Manhattan).
    pub fn acquire(&mut self, goal: GridId) -> bool {
        if goal as usize >= self.grids {
            return false;
        }
        if let Some(s) = self.slot_of(goal) {
            self.slot_refs[s] += 1;
            if self.stale[s] && self.worker.is_none() {
                self.recompute(s);
            }
            return true;
        }
        // Prefer an empty slot, else evict an unreferenced one (never one
        // whose job is in flight).
        // Slots are taken in order and never emptied, so the empty ones
        // are those from `used` on: O(1) while the pool fills.
        let Some(s) = (self.used < self.capacity())
            .then_some(self.used)
            .or_else(|| {
                (0..self.capacity()).find(|&s| self.slot_refs[s] == 0 && !self.in_flight[s])
            })
        else {
            return false;
        };
        self.used = self.used.max(s + 1);
        let old = self.slot_goal[s];
        if old != GridId::MAX {
            self.goal_slot[old as usize] = 0;
        }
        self.slot_goal[s] = goal;
        self.slot_refs[s] = 1;
        self.goal_slot[goal as usize] = s as u32 + 1;
        if self.stale[s] {
            self.stale[s] = false;
            self.stale_count -= 1;
        }
        if self.worker.is_some() {
            self.ready[s] = false;
            self.submit(s);
        } else {
            self.recompute(s);
        }
        true
    }

    /// Whether [`acquire`](Self::acquire) of a new goal would find a slot.
    pub fn can_take(&self) -> bool {
        self.used < self.capacity()
            || (0..self.capacity()).any(|s| self.slot_refs[s] == 0 && !self.in_flight[s])
    }

    /// Computes slot `s`'s field now (inline), or queues it (worker).
    fn recompute(&mut self, s: usize) {
        if self.worker.is_some() {
            if !self.in_flight[s] {
                self.submit(s);
            }
            return;
        }
        let Some(bfs) = &mut self.bfs else { return };
        bfs.run(self.slot_goal[s], &mut self.scratch);
        pack_residues(
            &self.scratch,
            &mut self.fields[s * self.words..(s + 1) * self.words],
        );
        if self.stale[s] {
            self.stale[s] = false;
            self.stale_count -= 1;
        }
        self.ready[s] = true;
        self.bump_version(s);
        self.bfs_runs += 1;
    }

    /// Drops a reference taken by [`acquire`](Self::acquire). The field stays
    /// cached until its slot is needed.
    pub fn release(&mut self, goal: GridId) {
        if let Some(s) = self.slot_of(goal)
            && self.slot_refs[s] > 0
        {
            self.slot_refs[s] -= 1;
        }
    }

    /// The slot holding `goal`, its field computed or not.
    fn slot_of(&self, goal: GridId) -> Option<usize> {
        let s = self.goal_slot.get(goal as usize)?.checked_sub(1)?;
        Some(s as usize)
    }

    fn residue(&self, s: usize, g: GridId) -> u8 {
        let g = g as usize;
        ((self.fields[s * self.words + g / PER_WORD] >> (2 * (g % PER_WORD))) & 3) as u8
    }

    fn set_residue(&mut self, s: usize, g: GridId, r: u8) {
        let g = g as usize;
        let w = &mut self.fields[s * self.words + g / PER_WORD];
        *w = (*w & !(3 << (2 * (g % PER_WORD)))) | ((r as u64) << (2 * (g % PER_WORD)));
    }

    /// `map` now has grid `g` blocked (or freed, `blocked == false`):
    /// patches every cached field at `g` where that is exact and marks the
    /// others stale (see the module docs). O(capacity), no BFS.
    pub fn map_changed(&mut self, map: &CoarseMap, g: GridId, blocked: bool) {
        if let Some(w) = &self.worker {
            w.set_blocked(g, blocked);
        }
        if let Some(bfs) = &mut self.bfs {
            bfs.set_blocked(g, blocked);
        }
        for s in 0..self.capacity() {
            // A field in flight is checked against the map epoch when in.
            if self.slot_goal[s] == GridId::MAX || self.stale[s] || !self.ready[s] {
                continue;
            }
            let r = |n: GridId| self.residue(s, n);
            let around = || {
                Dir::ALL
                    .into_iter()
                    .filter_map(|dir| map.free_neighbor(g, dir))
                    .filter(|&n| r(n) != UNREACHED)
            };
            let own_goal = self.slot_goal[s] == g;
            let (affected, patch) = if blocked {
                let rg = r(g);
                let after = (rg + 1) % 3;
                let orphan = rg != UNREACHED
                    && around().any(|n| {
                        r(n) == after
                            && !Dir::ALL.into_iter().any(|dir| {
                                map.free_neighbor(n, dir)
                                    .is_some_and(|m| m != g && r(m) == rg)
                            })
                    });
                (own_goal || orphan, UNREACHED)
            } else {
                let mut reachable = around();
                match (reachable.next(), reachable.next()) {
                    _ if own_goal => (true, 0),
                    (None, _) => (false, UNREACHED),
                    (Some(n), None) => (false, (r(n) + 1) % 3),
                    _ => (true, 0),
                }
            };
            if affected {
                self.stale[s] = true;
                self.stale_count += 1;
            } else {
                self.set_residue(s, g, patch);
            }
        }
    }

    /// Recomputes stale fields, in turn, until `grid_budget` grids of BFS
    /// were spent (at least one field when any is stale). Returns how many
    /// stay stale.
    pub fn refresh(&mut self, grid_budget: usize) -> usize {
        let cap = self.capacity();
        let mut spent = 0;
        for _ in 0..cap {
            if self.stale_count == 0 {
                break;
            }
            if spent >= grid_budget.max(1) {
                break;
            }
            let s = self.cursor;
            self.cursor = (self.cursor + 1) % cap;
            if self.stale[s] && !self.in_flight[s] {
                self.recompute(s);
                if self.worker.is_none() {
                    spent += self.grids;
                }
            }
        }
        self.stale_count
    }

    /// Recomputes every cached field now (tests; the loop uses
    /// [`refresh`](Self::refresh)).
    pub fn rebuild(&mut self, map: &CoarseMap) {
        if let Some(bfs) = &mut self.bfs {
            bfs.load(|g| map.is_blocked(g as GridId));
        }
        for s in 0..self.capacity() {
            if self.slot_goal[s] != GridId::MAX && self.worker.is_none() {
                self.recompute(s);
            }
        }
    }

    /// Full BFS runs so far.
    pub fn bfs_runs(&self) -> u64 {
        self.bfs_runs
    }

    /// Downhill walks so far (anchors found from scratch).
    pub fn walks(&self) -> u64 {
        self.walks.load(Ordering::Relaxed)
    }

    fn manhattan(&self, a: GridId, b: GridId) -> u32 {
        let (ra, ca) = (a / self.width, a % self.width);
        let (rb, cb) = (b / self.width, b % self.width);
        ra.abs_diff(rb) + ca.abs_diff(cb)
    }
}

/// Whether `n` is a 4-neighbour of `a` on a map `w` grids wide.
fn adjacent(w: u32, a: GridId, n: GridId) -> bool {
    (a.abs_diff(n) == 1 && a / w == n / w) || a.abs_diff(n) == w
}

#[cfg(test)]
mod tests;

/// The step's parallel phases read fields from several threads.
const _: () = {
    const fn sync<T: Sync>() {}
    sync::<GuidanceFields>();
};
