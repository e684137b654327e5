//! Reading two-bit fields: anchors, O(1) steps to neighbours, and the
//! downhill walk that recovers a distance from scratch (see the module
//! docs of [`super`]).

use super::{Anchor, GuidanceFields, UNREACHED, adjacent};
use hr_model::map::{GridId, MAX_DISTANCE};
use std::sync::atomic::Ordering;

impl GuidanceFields {
    /// Starts loading the word of `goal`'s field that holds `g`, so that a
    /// read of it a few AGVs later finds it in the cache. Each AGV reads
    /// its own field (10,000 AGVs: 400 MB of fields), so nearly every
    /// first read of a step is a miss to memory, and one AGV's reads
    /// depend on each other: prefetching the next AGVs' words lets those
    /// misses overlap. Never changes a result.
    #[inline]
    pub fn prefetch(&self, goal: GridId, g: GridId) {
        let Some(s) = self.slot_of(goal) else { return };
        if let Some(word) = self
            .fields
            .get(s * self.words + g as usize / super::PER_WORD)
        {
            prefetch_read(word);
        }
    }

    /// Starts loading `goal`'s entry of the flat goal-to-slot table, which
    /// every query looks up first: by goal grid, so as scattered as the
    /// goals (4 bytes a grid: 640 KB on a 400 x 400 map).
    #[inline]
    pub fn prefetch_goal(&self, goal: GridId) {
        if let Some(entry) = self.goal_slot.get(goal as usize) {
            prefetch_read(entry);
        }
    }

    /// Whether `goal` has a field (else its distances are Manhattan).
    pub fn has_field(&self, goal: GridId) -> bool {
        self.slot(goal).is_some()
    }

    /// The slot of `goal` if its field is computed.
    fn slot(&self, goal: GridId) -> Option<usize> {
        self.slot_of(goal).filter(|&s| self.ready[s])
    }

    /// The anchor of `goal` at `grid`, reusing `prev` (the last anchor of
    /// the same AGV) when `grid` lies on a straight free run from it, else
    /// walking downhill. Without a field: Manhattan distance.
    pub fn locate(&self, goal: GridId, grid: GridId, prev: Anchor) -> Anchor {
        let Some(s) = self.slot(goal) else {
            return Anchor {
                grid,
                dist: self.manhattan(goal, grid),
                version: 0,
            };
        };
        let version = self.slot_version[s];
        if prev.version == version
            && prev.dist != u32::MAX
            && let Some(dist) = self.along(s, prev, grid)
        {
            return Anchor {
                grid,
                dist,
                version,
            };
        }
        self.walks.fetch_add(1, Ordering::Relaxed);
        let dist = self
            .walk(s, goal, grid)
            .unwrap_or_else(|| self.manhattan(goal, grid));
        Anchor {
            grid,
            dist,
            version,
        }
    }

    /// Distance at `to` from `prev` along the straight run between them.
    fn along(&self, s: usize, prev: Anchor, to: GridId) -> Option<u32> {
        let (w, a, b) = (self.width, prev.grid, to);
        let (ra, ca, rb, cb) = (a / w, a % w, b / w, b % w);
        if ra != rb && ca != cb {
            return None;
        }
        let (mut at, mut d) = (a, prev.dist);
        let stride: i64 = if ra == rb { 1 } else { w as i64 };
        let dir: i64 = if b > a { stride } else { -stride };
        for _ in 0..(ra.abs_diff(rb) + ca.abs_diff(cb)) {
            let next = (at as i64 + dir) as GridId;
            d = self.step_slot(s, at, d, next)?;
            at = next;
        }
        Some(d)
    }

    /// Exact distance at `to` (adjacent to `from`, both free) given the
    /// distance `d_from` at `from`; `u32::MAX` if unreachable. O(1).
    fn step_slot(&self, s: usize, from: GridId, d_from: u32, to: GridId) -> Option<u32> {
        let (rf, rt) = (self.residue(s, from), self.residue(s, to));
        if rt == UNREACHED {
            return Some(u32::MAX);
        }
        if rf == UNREACHED || d_from == u32::MAX {
            return None;
        }
        match (rt + 3 - rf) % 3 {
            1 => Some(d_from + 1),
            2 if d_from > 0 => Some(d_from - 1),
            _ => None, // a stale field
        }
    }

    /// Distance from `goal` at `to`, a neighbour of `from` whose distance
    /// is `d_from`: exact with a field (O(1); a downhill walk where a stale
    /// field does not step by 1), else Manhattan. `u32::MAX`: unreachable.
    pub fn step(&self, goal: GridId, from: GridId, d_from: u32, to: GridId) -> u32 {
        match self.slot(goal) {
            None => self.manhattan(goal, to),
            Some(s) => self
                .step_slot(s, from, d_from, to)
                .or_else(|| self.walk(s, goal, to))
                .unwrap_or_else(|| self.manhattan(goal, to)),
        }
    }

    /// Distance from `goal` at `g`, a grid at most two free steps from the
    /// anchor `a` (the grid itself, a neighbour, or a neighbour of one):
    /// O(1) with a field; anything farther walks. Without a field: Manhattan.
    pub fn near(&self, goal: GridId, a: Anchor, g: GridId) -> u32 {
        let Some(s) = self.slot(goal) else {
            return self.manhattan(goal, g);
        };
        if a.version == self.slot_version[s] && a.dist != u32::MAX {
            if g == a.grid {
                return a.dist;
            }
            let w = self.width;
            let hop =
                |from: GridId, to: GridId| (to as usize) < self.grids && adjacent(w, from, to);
            if hop(a.grid, g) {
                if let Some(d) = self.step_slot(s, a.grid, a.dist, g) {
                    return d;
                }
            } else {
                for m in [g.checked_sub(w), Some(g + w), g.checked_sub(1), Some(g + 1)]
                    .into_iter()
                    .flatten()
                {
                    if hop(a.grid, m)
                        && hop(m, g)
                        && let Some(dm) = self.step_slot(s, a.grid, a.dist, m)
                        && dm != u32::MAX
                        && let Some(d) = self.step_slot(s, m, dm, g)
                    {
                        return d;
                    }
                }
            }
        }
        self.walk(s, goal, g)
            .unwrap_or_else(|| self.manhattan(goal, g))
    }

    /// Exact distance by a walk downhill to the goal, None where a stale
    /// field has no downhill neighbour.
    fn walk(&self, s: usize, goal: GridId, from: GridId) -> Option<u32> {
        let mut r = self.residue(s, from);
        if r == UNREACHED {
            return Some(u32::MAX);
        }
        let (mut at, mut d) = (from, 0u32);
        while at != goal {
            let down = (r + 2) % 3;
            let w = self.width;
            let next = [
                at.checked_sub(w),
                Some(at + w),
                at.checked_sub(1),
                Some(at + 1),
            ]
            .into_iter()
            .flatten()
            .filter(|&n| (n as usize) < self.grids && adjacent(w, at, n))
            .find(|&n| self.residue(s, n) == down)?;
            (at, r, d) = (next, down, d + 1);
            if d > MAX_DISTANCE {
                return None;
            }
        }
        Some(d)
    }

    /// Shortest-path distance in grids from `from` to `goal` if a field is
    /// cached (`Some(u32::MAX)` = unreachable), None otherwise. O(d): a
    /// walk; the step uses anchors.
    pub fn exact(&self, goal: GridId, from: GridId) -> Option<u32> {
        let s = self.slot(goal)?;
        Some(
            self.walk(s, goal, from)
                .unwrap_or_else(|| self.manhattan(goal, from)),
        )
    }

    /// Distance from `from` to `goal`: exact when cached (O(d), see
    /// [`exact`](Self::exact)), else Manhattan. Unreachable: `u32::MAX`.
    pub fn distance(&self, goal: GridId, from: GridId) -> u32 {
        self.exact(goal, from)
            .unwrap_or_else(|| self.manhattan(goal, from))
    }
}

/// A hint to load `x`'s cache line; no effect on any value.
#[inline(always)]
fn prefetch_read<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // SAFETY: the intrinsic needs SSE, which every x86_64 CPU has (it
        // is in the target's baseline features), and a prefetch never
        // faults or writes; the address is a live reference besides.
        unsafe { _mm_prefetch::<_MM_HINT_T0>((x as *const T).cast::<i8>()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}
