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
//! after its leader instead of 7.
//!
//! **Turning in behind** ([`may_turn_in_behind`]): the same bounds let a
//! follower resting beside grid g take it while a leader still leaves it
//! at right angles, the move of every pushed AGV that steps aside in a
//! crowd (PIBT's chains, [`crate::pibt`]) and of every queue round a
//! corner. Their centers are `hypot(leader past g, follower short of g)`
//! apart, which grows with both, so the leader's slowest and the
//! follower's fastest motion bound it from below at every instant; both
//! move linearly within a step, and the minimum of that quadratic over the
//! step is checked exactly ([`clears_corner`]). The follower's grant ends
//! on g. Behind an Mvx leader it starts 2 HR-steps before the leader
//! reaches its next center.
//!
//! The rule is off with a clearance margin,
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

/// Whether squared distances `x^2 + y^2` stay at least one grid's square
/// while `x` and `y` move linearly from `x0, y0` to `x1, y1` within one
/// HR-step: the exact minimum of that convex quadratic over the step.
fn apart_throughout(x0: i64, x1: i64, y0: i64, y1: i64) -> bool {
    let (dx, dy) = (x1 - x0, y1 - y0);
    let a = dx * dx + dy * dy;
    let b = 2 * (x0 * dx + y0 * dy);
    let c = x0 * x0 + y0 * y0;
    let ends = c >= C * C && x1 * x1 + y1 * y1 >= C * C;
    // Interior minimum at s = -b / 2a when 0 < s < 1: c - b^2 / 4a.
    let inside = a > 0 && b < 0 && -b < 2 * a;
    ends && (!inside || 4 * a * c - b * b >= 4 * a * C * C)
}

/// Whether a follower turning in behind its leader stays a grid away from
/// it: the leader leaves grid `g` along one lane (`leader.pos` is how far
/// past `g`'s center it is), the follower comes to `g` along the lane at
/// right angles and stops on `g`'s center at the latest (`follower.limit`).
/// Their distance is `hypot(leader past g, follower short of g)`, which
/// grows with both, so the leader's slowest and the follower's fastest
/// motion bound it from below at every instant (linear within a step on
/// each lane, checked exactly by `apart_throughout`).
pub fn clears_corner(follower: Fastest, leader: Slowest) -> bool {
    let (mut f, mut l) = (follower, leader);
    if l.pos < 0 || f.pos + i64::from(min_stop_distance(f.v)) > f.limit {
        return false;
    }
    for _ in 0..HORIZON {
        if f.v == 0 && f.pos == f.limit {
            return l.pos >= C; // the follower is done and the leader never backs
        }
        let (x0, y0) = (l.pos, f.limit - f.pos);
        let Some(fp) = f.advance() else { return false };
        if !apart_throughout(x0, l.advance(), y0, f.limit - fp) {
            return false;
        }
    }
    false
}

/// Whether `follower`, at rest or moving along `d` and stopping on `g`'s
/// center at the latest, stays a grid from `leader`, which leaves `g` at
/// right angles to `d` ([`clears_corner`]): a pushed AGV stepping aside
/// and its pusher taking its grid. Staleness as for [`may_follow`].
pub fn may_turn_in_behind(
    map: &CoarseMap,
    follower: &AgvView,
    d: Dir,
    g: GridId,
    leader: &AgvView,
    stale: Staleness,
) -> bool {
    let dl = leader.heading;
    if (d != dl.left() && d != dl.right())
        || (follower.motion.velocity > 0 && follower.heading != d)
    {
        return false;
    }
    let (f, r) = (
        LanePoint::of(map, follower.rear, follower.offset, d),
        LanePoint::of(map, g, 0, d),
    );
    let (l, at) = (
        LanePoint::of(map, leader.rear, leader.offset, dl),
        LanePoint::of(map, g, 0, dl),
    );
    if f.lane != r.lane || r.along < f.along || l.lane != at.lane || l.along < at.along {
        return false;
    }
    let Some(fastest) = stale_fastest(f.along, follower.motion.velocity, r.along, stale) else {
        return false;
    };
    clears_corner(
        fastest,
        Slowest {
            pos: l.along - at.along,
            v: leader.motion.velocity,
        },
    )
}

/// The follower's fastest motion from a state that may be `stale`.
fn stale_fastest(pos: i64, v: u8, limit: i64, stale: Staleness) -> Option<Fastest> {
    let mut fastest = Fastest { pos, v, limit };
    match stale {
        Staleness::AtMost(k) => {
            for _ in 0..k {
                fastest.advance()?;
            }
        }
        Staleness::Unknown => (fastest.pos, fastest.v) = (limit, 0),
    }
    Some(fastest)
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
    let Some(fastest) = stale_fastest(f.along, follower.motion.velocity, r.along, stale) else {
        return false;
    };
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

    #[test]
    fn a_follower_turns_in_behind_an_mvx_leader_two_steps_before_it_arrives() {
        // 3 x 3: the leader leaves the middle grid 4 for 5 (Right); the
        // follower rests below it on 7 and wants 4 (Up).
        let map = CoarseMap::new_free("t", 3, 3).unwrap();
        let below = AgvView {
            heading: Dir::Up,
            ..view(7, 0, Motion::REST)
        };
        let turns_in =
            |f: &AgvView, d, leader: &AgvView| may_turn_in_behind(&map, f, d, 4, leader, FRESH);
        let offsets = [1, 3, 5, 7, 9];
        let ok: Vec<bool> = (1..=5)
            .map(|p| turns_in(&below, Dir::Up, &view(4, offsets[p - 1], mvx(p as u8))))
            .collect();
        assert_eq!(ok, [false, false, false, true, true]);
        let leaving = view(4, 7, mvx(4));
        // A leader leaving the other way at right angles is as good.
        let leftwards = AgvView {
            heading: Dir::Left,
            ..leaving
        };
        assert!(turns_in(&below, Dir::Up, &leftwards));
        // Not at right angles, a leader still coming to the grid, a
        // follower moving another way or off the lane through the grid.
        let coming = view(3, 7, mvx(4));
        assert!(!turns_in(&below, Dir::Up, &coming));
        let along = AgvView {
            heading: Dir::Down,
            ..view(1, 7, mvx(4))
        };
        assert!(!turns_in(&below, Dir::Up, &along));
        let sideways = AgvView {
            heading: Dir::Right,
            ..view(7, 1, mvx(1))
        };
        assert!(!turns_in(&sideways, Dir::Up, &leaving));
        let off_lane = AgvView {
            heading: Dir::Up,
            ..view(6, 0, Motion::REST)
        };
        assert!(!turns_in(&off_lane, Dir::Up, &leaving));
        // A follower whose state may be any age counts as on the grid.
        assert!(!may_turn_in_behind(
            &map,
            &below,
            Dir::Up,
            4,
            &leaving,
            Staleness::Unknown
        ));
    }

    /// The least of `x^2 + y^2` while both move linearly from `(x0, y0)`
    /// to `(x1, y1)`, sampled finely (an independent estimate).
    fn sampled_min(x0: i64, x1: i64, y0: i64, y1: i64) -> f64 {
        (0..=4096)
            .map(|k| {
                let s = k as f64 / 4096.0;
                let (x, y) = (
                    x0 as f64 + s * (x1 - x0) as f64,
                    y0 as f64 + s * (y1 - y0) as f64,
                );
                x * x + y * y
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// The next velocity of a vehicle that wants `dv` from `v` at `pos`
    /// and may not rest off a center.
    fn legal_leader(pos: i64, v: u8, dv: i8) -> u8 {
        let n = (i16::from(v) + i16::from(dv)).clamp(0, MAX_VELOCITY as i16) as u8;
        match n == 0 && (pos % C != 0 || v > 1) {
            true => 1.max(v.saturating_sub(1)),
            false => n,
        }
    }

    /// The firmware: the fastest of the wanted velocity and slower ones
    /// (|dv| <= 1) that can still stop at `limit`.
    fn legal_follower(pos: i64, v: u8, dv: i8, limit: i64) -> u8 {
        let want = (i16::from(v) + i16::from(dv)).clamp(0, MAX_VELOCITY as i16) as u8;
        (v.saturating_sub(1)..=want.max(v.saturating_sub(1)))
            .rev()
            .find(|&w| pos + i64::from(w) + i64::from(min_stop_distance(w)) <= limit)
            .unwrap_or(0)
    }

    use proptest::prelude::*;

    proptest! {
        /// The exact minimum agrees with a fine sampling of the step.
        #[test]
        fn the_exact_minimum_over_a_step_is_what_sampling_finds(
            x0 in -20i64..=20, x1 in -20i64..=20, y0 in -20i64..=20, y1 in -20i64..=20,
        ) {
            let m = sampled_min(x0, x1, y0, y1);
            let exact = apart_throughout(x0, x1, y0, y1);
            // Sampling overestimates the minimum by at most a hair.
            if m < (C * C) as f64 - 0.01 {
                prop_assert!(!exact, "min {m} but apart");
            }
            if m >= (C * C) as f64 + 0.01 {
                prop_assert!(exact, "min {m} but not apart");
            }
        }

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
                lv = legal_leader(lp, lv, dl);
                lp += i64::from(lv);
                fv = legal_follower(fp, fv, df, limit);
                fp += i64::from(fv);
                prop_assert!(fp <= limit);
                prop_assert!(lp - fp >= C, "gap {} (leader {lp}, follower {fp})", lp - fp);
            }
        }

        /// The same at right angles: the leader `past` cells beyond the
        /// shared grid's center on its lane, the follower `short` cells
        /// before it on the crossing lane and stopping there; their
        /// centers stay a grid apart throughout every HR-step.
        #[test]
        fn a_follower_turned_in_behind_never_comes_within_a_grid(
            past in 0i64..=12,
            lv in 0u8..=MAX_VELOCITY,
            short in 0i64..=10,
            fv in 0u8..=3,
            moves in proptest::collection::vec((-1i8..=1, -1i8..=1), 40),
        ) {
            let leader = Slowest { pos: past, v: lv };
            let follower = Fastest { pos: -short, v: fv, limit: 0 };
            prop_assume!(clears_corner(follower, leader));
            let (mut lp, mut lv, mut fp, mut fv) = (past, lv, -short, fv);
            for (dl, df) in moves {
                let (l0, f0) = (lp, fp);
                lv = legal_leader(lp, lv, dl);
                lp += i64::from(lv);
                fv = legal_follower(fp, fv, df, 0);
                fp += i64::from(fv);
                prop_assert!(fp <= 0);
                let m = sampled_min(l0, lp, f0, fp);
                prop_assert!(m >= (C * C) as f64, "distance^2 {m}: leader {l0}->{lp}, follower {f0}->{fp}");
            }
        }
    }
}
