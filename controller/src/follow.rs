//! Platoon following: a follower may be granted grids its leader still
//! claims, when physics alone keeps the two a grid apart.
//!
//! Exclusive claims ([`crate::claims`]) make a queue move one AGV at a
//! time: the grid a leader leaves stays its claim until it reaches its
//! next center, 7 HR-steps of Mvx, so a queue at rest advances at about
//! 14 HR-steps per grid. The paper's HR model pins down enough of every
//! vehicle's motion to do better (its "High-Resolution Spatiotemporal
//! Modeling": |dv| <= 1 per HR-step, v <= 5; "Micro Velocity-Control
//! Layer": rest only on grid centers, turns only at rest), and the
//! firmware never passes the advance limit of the command it executes
//! (`agv-driver`'s integrator, which the monitor checks every HR-step).
//! From those facts only:
//! - the **slowest** an AGV can go ([`Slowest`]) is to brake by 1 every
//!   HR-step, but never to 0 off a grid center;
//! - the **fastest** an AGV can go ([`Fastest`]) is to speed up by 1
//!   every HR-step while it can still stop at its limit.
//!
//! Both bound every command sequence a vehicle may execute: late, lost or
//! repeated commands, a watchdog brake, a halt. A follower F behind a
//! leader L on one lane, both heading along it, keeps at least one grid
//! (10 cells, one disc diameter) from L at every future HR-step when L's
//! slowest position minus F's fastest is at least 10 at each of them
//! ([`keeps_distance`]); on one line both move linearly within a step, so
//! the gap holds at every instant. L cannot turn back into F before it is
//! at rest on a center, and from there it needs a new grant, which F's
//! claim on the shared grid refuses ([`crate::claims::ClaimTable::hand_over`]).
//!
//! For Mvx behind an Mvx leader this lets a follower start 3 HR-steps
//! after its leader instead of 7. The rule is off with a clearance margin,
//! where every grid near another AGV's claims stays closed, and above a
//! latency tolerance of [`crate::dvc::FOLLOW_MAX_LATENCY`] HR-steps, where
//! late vehicles turn it into conflicts (measured there).

use hr_model::map::{CoarseMap, Dir, GridId};
use hr_model::velocity_modes::{GRID_CELLS, min_stop_distance};
use hr_model::view::AgvView;
use shm_types::MAX_VELOCITY;

const C: i64 = GRID_CELLS as i64;

/// Longest look ahead: a bound, both motions end far sooner.
const HORIZON: usize = 64;

/// A point on a lane: the line of grid centers through a grid along a
/// heading, and the distance along it in cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LanePoint {
    /// The row (horizontal headings) or column (vertical ones).
    pub lane: i32,
    /// Cells along the heading; grid centers at multiples of 10.
    pub along: i64,
}

impl LanePoint {
    /// The point `offset` cells past the center of `g` along `d`.
    pub fn of(map: &CoarseMap, g: GridId, offset: u32, d: Dir) -> LanePoint {
        let (r, c) = map.row_col(g);
        let (dr, dc) = d.delta();
        LanePoint {
            lane: if dr == 0 { r } else { c },
            along: i64::from(r * dr + c * dc) * C + i64::from(offset),
        }
    }
}

/// Positions (cells along the heading) of an AGV braking as hard as it can
/// after each HR-step: the least it can have travelled.
#[derive(Debug, Clone, Copy)]
pub struct Slowest {
    /// Position now.
    pub pos: i64,
    /// Velocity of the last HR-step.
    pub v: u8,
}

impl Slowest {
    /// The next HR-step's position.
    pub fn advance(&mut self) -> i64 {
        self.v = match self.v {
            0 => 0,
            1 if self.pos.rem_euclid(C) == 0 => 0,
            1 => 1,
            v => v - 1,
        };
        self.pos += i64::from(self.v);
        self.pos
    }
}

/// Positions of an AGV speeding up as much as it can while it can still
/// stop at `limit`: the most it can have travelled.
#[derive(Debug, Clone, Copy)]
pub struct Fastest {
    /// Position now.
    pub pos: i64,
    /// Velocity of the last HR-step.
    pub v: u8,
    /// The center it must be able to stop at.
    pub limit: i64,
}

impl Fastest {
    /// The next HR-step's position, or None when it cannot stop at its
    /// limit any more (a state no vehicle obeying its limit can be in).
    pub fn advance(&mut self) -> Option<i64> {
        let lo = self.v.saturating_sub(1);
        let hi = (self.v + 1).min(MAX_VELOCITY);
        let v = (lo..=hi)
            .rev()
            .find(|&v| self.pos + i64::from(v) + i64::from(min_stop_distance(v)) <= self.limit)?;
        self.v = v;
        self.pos += i64::from(v);
        Some(self.pos)
    }
}

/// Whether the leader's slowest motion stays at least one grid ahead of the
/// follower's fastest at every HR-step from now until the follower has
/// stopped at its limit.
pub fn keeps_distance(follower: Fastest, leader: Slowest) -> bool {
    let (mut f, mut l) = (follower, leader);
    if l.pos - f.pos < C || f.pos + i64::from(min_stop_distance(f.v)) > f.limit {
        return false;
    }
    for _ in 0..HORIZON {
        if f.v == 0 && f.pos == f.limit {
            return true; // the follower is done and the leader never backs
        }
        let Some(fp) = f.advance() else { return false };
        if l.advance() - fp < C {
            return false;
        }
    }
    false
}

/// How old a follower's state may be when the check runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Staleness {
    /// At most this many HR-steps (an active AGV within the controller's
    /// `command_latency_steps`): it may already be that far along its
    /// fastest motion.
    AtMost(u32),
    /// Unbounded (a held or lost vehicle): it may already be at its reach.
    Unknown,
}

/// Whether `follower`, moving along `d` (it may turn there only at rest)
/// and never past `reach`, stays a grid behind `leader` whatever both
/// vehicles do: same lane, leader ahead and heading along it, and
/// [`keeps_distance`]. A stale leader state only makes the check stricter
/// (the leader can only be further on); a stale follower is taken as far
/// along as `stale` allows.
pub fn may_follow(
    map: &CoarseMap,
    follower: &AgvView,
    d: Dir,
    reach: GridId,
    leader: &AgvView,
    stale: Staleness,
) -> bool {
    if leader.heading != d || (follower.motion.velocity > 0 && follower.heading != d) {
        return false;
    }
    let f = LanePoint::of(map, follower.rear, follower.offset, d);
    let r = LanePoint::of(map, reach, 0, d);
    let l = LanePoint::of(map, leader.rear, leader.offset, d);
    if f.lane != l.lane || r.lane != l.lane || r.along < f.along {
        return false;
    }
    let mut fastest = Fastest {
        pos: f.along,
        v: follower.motion.velocity,
        limit: r.along,
    };
    match stale {
        Staleness::AtMost(k) => {
            for _ in 0..k {
                if fastest.advance().is_none() {
                    return false;
                }
            }
        }
        Staleness::Unknown => (fastest.pos, fastest.v) = (r.along, 0),
    }
    keeps_distance(
        fastest,
        Slowest {
            pos: l.along,
            v: leader.motion.velocity,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use hr_model::velocity_modes::{MVX, Motion, VelocityMode};

    const FRESH: Staleness = Staleness::AtMost(0);

    fn mvx(phase: u8) -> Motion {
        Motion {
            mode: VelocityMode::Mvx,
            phase,
            velocity: MVX[phase as usize],
        }
    }

    fn view(rear: GridId, offset: u32, motion: Motion) -> AgvView {
        AgvView {
            rear,
            heading: Dir::Right,
            offset,
            motion,
            stop_distance: motion.stop_distance(),
        }
    }

    #[test]
    fn the_bounds_are_the_hardest_brake_and_the_hardest_start() {
        let mut s = Slowest { pos: 3, v: 2 };
        let got: Vec<i64> = (0..9).map(|_| s.advance()).collect();
        assert_eq!(got, [4, 5, 6, 7, 8, 9, 10, 10, 10], "crawls to a center");
        let mut f = Fastest {
            pos: 0,
            v: 0,
            limit: 10,
        };
        let got: Vec<i64> = (0..7).map(|_| f.advance().unwrap()).collect();
        assert_eq!(got, [1, 3, 6, 8, 9, 10, 10]);
        let mut stuck = Fastest {
            pos: 8,
            v: 4,
            limit: 10,
        };
        assert_eq!(stuck.advance(), None, "cannot stop in 2 cells from 4");
    }

    #[test]
    fn a_follower_starts_three_steps_behind_an_mvx_leader() {
        let map = CoarseMap::new_free("t", 8, 2).unwrap();
        let at_rest = view(2, 0, Motion::REST);
        // Leader leaves grid 3 for 4; the follower on 2 wants 3.
        let offsets = [1, 3, 5, 7, 9];
        let ok: Vec<bool> = (1..=5)
            .map(|p| {
                may_follow(
                    &map,
                    &at_rest,
                    Dir::Right,
                    3,
                    &view(3, offsets[p - 1], mvx(p as u8)),
                    FRESH,
                )
            })
            .collect();
        assert_eq!(ok, [false, false, true, true, true]);
        // Not on the lane, not along it, or a leader heading elsewhere.
        let other_row = view(11, 5, mvx(3));
        assert!(!may_follow(
            &map,
            &at_rest,
            Dir::Right,
            3,
            &other_row,
            FRESH
        ));
        assert!(!may_follow(
            &map,
            &at_rest,
            Dir::Left,
            3,
            &view(3, 5, mvx(3)),
            FRESH
        ));
        let back = AgvView {
            heading: Dir::Left,
            ..view(4, 5, mvx(3))
        };
        assert!(!may_follow(&map, &at_rest, Dir::Left, 1, &back, FRESH));
    }

    #[test]
    fn a_resting_leader_is_followed_only_to_the_grid_behind_it() {
        let map = CoarseMap::new_free("t", 8, 1).unwrap();
        let f = view(1, 0, Motion::REST);
        let follows =
            |reach, leader: AgvView| may_follow(&map, &f, Dir::Right, reach, &leader, FRESH);
        assert!(follows(2, view(3, 0, Motion::REST)));
        assert!(!follows(3, view(3, 0, Motion::REST)));
        assert!(!follows(3, view(3, 1, mvx(1))));
    }

    use proptest::prelude::*;

    proptest! {
        /// Any legal motions of both (|dv| <= 1, v <= 5, no rest off a
        /// center, the follower never past its limit): once the rule admits
        /// a follower, the two never come within a grid.
        #[test]
        fn an_admitted_follower_never_comes_within_a_grid(
            lead in 10i64..40,
            lv in 0u8..=MAX_VELOCITY,
            grids in 1i64..3,
            fv in 0u8..=2,
            moves in proptest::collection::vec((-1i8..=1, -1i8..=1), 40),
        ) {
            let limit = grids * C;
            let leader = Slowest { pos: lead, v: lv };
            let follower = Fastest { pos: 0, v: fv, limit };
            prop_assume!(keeps_distance(follower, leader));
            let (mut lp, mut lv, mut fp, mut fv) = (lead, lv, 0i64, fv);
            for (dl, df) in moves {
                let mut nl = (i16::from(lv) + i16::from(dl)).clamp(0, MAX_VELOCITY as i16) as u8;
                if nl == 0 && (lp % C != 0 || lv > 1) {
                    nl = 1.max(lv.saturating_sub(1)); // no rest off a center
                }
                lv = nl;
                lp += i64::from(lv);
                let want = (i16::from(fv) + i16::from(df)).clamp(0, MAX_VELOCITY as i16) as u8;
                // The firmware: the fastest of want, slower ones, that can
                // still stop at the limit.
                fv = (fv.saturating_sub(1)..=want.max(fv.saturating_sub(1)))
                    .rev()
                    .find(|&v| fp + i64::from(v) + i64::from(min_stop_distance(v)) <= limit)
                    .unwrap_or(0);
                fp += i64::from(fv);
                prop_assert!(fp <= limit);
                prop_assert!(lp - fp >= C, "gap {} (leader {lp}, follower {fp})", lp - fp);
            }
        }
    }
}
