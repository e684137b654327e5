//! Velocity modes of the Micro Velocity-Control Layer (paper, section
//! "Micro Velocity-Control Layer", and appendix proof of Theorem
//! "HRS-Continuous Equivalence"), for c = 10, in HR-cells per HR-step.
//!
//! A velocity is the number of cells moved during one HR-step. Each profile
//! lists the velocity of successive HR-steps; index 0 is the step before the
//! motion (at rest or already cruising). The phase carried in states and
//! commands is the index of the velocity just executed.
//!
//! Decision points inside the profiles: a resting AGV (v = 0 at a center)
//! picks a mode; an `Mvv` AGV reaching a center at v = 4 (phase 4) or v = 5
//! (phase 6) either keeps cruising or starts to stop, which relabels the rest
//! of the motion as `Mxx` (from phase 5) or `Mvz` (from phase 1). Every path
//! through these choices ends at v = 0 exactly on a grid center.

use shm_types::{MAX_VELOCITY, velocity_mode as code};

/// Cells per grid.
pub const GRID_CELLS: u32 = shm_types::HR_RESOLUTION as u32;

/// Move to next grid.
pub const MVX: [u8; 8] = [0, 1, 2, 2, 2, 2, 1, 0];
/// Move to second grid.
pub const MXX: [u8; 10] = [0, 1, 2, 3, 4, 4, 3, 2, 1, 0];
/// Continuous motion: phases 5 and 6 repeat while cruising.
pub const MVV: [u8; 7] = [0, 1, 2, 3, 4, 5, 5];
/// Move to zero from cruise speed.
pub const MVZ: [u8; 6] = [5, 4, 3, 2, 1, 0];

/// Mvv phase at which the AGV reaches the first grid center at v = 4.
pub const MVV_ACCEL_DONE: u8 = 4;
/// Mvv phase at which a cruising AGV sits on a grid center at v = 5.
pub const MVV_CRUISE_CENTER: u8 = 6;

/// The velocity modes, plus rest and the vehicle's own braking.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum VelocityMode {
    /// At rest on a grid center.
    Idle = code::IDLE,
    /// Move to next grid.
    Mvx = code::MVX,
    /// Continuous motion.
    Mvv = code::MVV,
    /// Move to zero from cruise.
    Mvz = code::MVZ,
    /// Move to second grid.
    Mxx = code::MXX,
    /// Braking planned by [`brake_velocity`] (watchdog, stop command).
    Brake = code::BRAKE,
}

impl VelocityMode {
    /// Parses a wire code.
    pub fn from_code(c: u8) -> Option<VelocityMode> {
        use VelocityMode::*;
        [Idle, Mvx, Mvv, Mvz, Mxx, Brake]
            .into_iter()
            .find(|m| *m as u8 == c)
    }
    /// Wire code.
    pub fn code(self) -> u8 {
        self as u8
    }
    /// The profile of this mode (empty for `Idle` and `Brake`).
    pub fn profile(self) -> &'static [u8] {
        match self {
            VelocityMode::Mvx => &MVX,
            VelocityMode::Mxx => &MXX,
            VelocityMode::Mvv => &MVV,
            VelocityMode::Mvz => &MVZ,
            VelocityMode::Idle | VelocityMode::Brake => &[],
        }
    }
}

/// Where an AGV is within its velocity profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Motion {
    /// The mode being executed.
    pub mode: VelocityMode,
    /// Index of the velocity just executed.
    pub phase: u8,
    /// Velocity just executed (cells in the last HR-step).
    pub velocity: u8,
}

/// What the micro layer decides at a decision point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeChoice {
    /// Stay at rest.
    Hold,
    /// From rest: one grid.
    Mvx,
    /// From rest: two grids and stop.
    Mxx,
    /// From rest: accelerate and keep going; or, at a cruise center, keep going.
    Mvv,
    /// At a cruise center: stop at the next grid.
    Stop,
}

/// The kind of decision an AGV faces this HR-step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecisionPoint {
    /// v = 0 on a center: direction (macro) and mode (micro) are open.
    AtRest,
    /// On a center at speed: only "keep going or stop at the next grid".
    Cruising,
    /// Inside a profile: nothing to decide.
    None,
}

impl Motion {
    /// At rest on a center.
    pub const REST: Motion = Motion {
        mode: VelocityMode::Idle,
        phase: 0,
        velocity: 0,
    };

    /// Which decision this motion state allows (position must be a center for
    /// `AtRest` and `Cruising`; the caller checks that).
    pub fn decision_point(&self) -> DecisionPoint {
        match (self.mode, self.phase) {
            _ if self.velocity == 0 => DecisionPoint::AtRest,
            (VelocityMode::Mvv, MVV_ACCEL_DONE) | (VelocityMode::Mvv, MVV_CRUISE_CENTER) => {
                DecisionPoint::Cruising
            }
            _ => DecisionPoint::None,
        }
    }

    /// The motion of the next HR-step. `choice` matters only at decision
    /// points; elsewhere the profile runs on. `Brake` motions are not handled
    /// here (see [`brake_velocity`]).
    pub fn next(&self, choice: ModeChoice) -> Motion {
        use VelocityMode::*;
        let at = |mode: VelocityMode, phase: u8| Motion {
            mode,
            phase,
            velocity: mode.profile()[phase as usize],
        };
        match self.decision_point() {
            DecisionPoint::AtRest => match choice {
                ModeChoice::Hold | ModeChoice::Stop => Motion::REST,
                ModeChoice::Mvx => at(Mvx, 1),
                ModeChoice::Mxx => at(Mxx, 1),
                ModeChoice::Mvv => at(Mvv, 1),
            },
            DecisionPoint::Cruising => match (choice, self.phase) {
                (ModeChoice::Mvv, _) => at(Mvv, 5),
                (_, MVV_ACCEL_DONE) => at(Mxx, 5),
                _ => at(Mvz, 1),
            },
            DecisionPoint::None => {
                let p = self.mode.profile();
                let next = self.phase as usize + 1;
                if next < p.len() {
                    at(self.mode, next as u8)
                } else if self.mode == Mvv {
                    at(Mvv, 5)
                } else {
                    Motion::REST
                }
            }
        }
    }

    /// Cells still to travel if every remaining decision is "stop": the
    /// distance to the grid center where this AGV can come to rest at the
    /// earliest. Its claims must always reach that far.
    pub fn stop_distance(&self) -> u32 {
        use VelocityMode::*;
        let rest_of = |p: &[u8], from: usize| p[from..].iter().map(|&v| v as u32).sum::<u32>();
        let ph = self.phase as usize;
        match self.mode {
            _ if self.velocity == 0 => 0,
            Mvx | Mxx | Mvz => rest_of(self.mode.profile(), ph + 1),
            // Accelerating: reach the first center, then stop like Mxx.
            Mvv if ph <= MVV_ACCEL_DONE as usize => rest_of(&MXX, ph + 1),
            // Cruising at the boundary: one half grid to the center, then Mvz.
            Mvv if ph == 5 => 5 + rest_of(&MVZ, 1),
            Mvv => rest_of(&MVZ, 1),
            Idle | Brake => min_stop_distance(self.velocity),
        }
    }
}

/// Shortest distance in which velocity `v` can reach 0 with |dv| <= 1 per
/// step: (v-1) + (v-2) + ... + 0.
pub fn min_stop_distance(v: u8) -> u32 {
    let v = v as u32;
    v * v.saturating_sub(1) / 2
}

/// Distance from offset `offset` (cells past the last center, 0..10) to the
/// first grid center at which velocity `v` can stop.
pub fn brake_stop_distance(v: u8, offset: u32) -> u32 {
    let need = min_stop_distance(v);
    let mut d = (GRID_CELLS - offset % GRID_CELLS) % GRID_CELLS;
    while d < need {
        d += GRID_CELLS;
    }
    d
}

/// Next velocity that stops exactly after `remaining` cells from velocity
/// `v`, braking as late as possible (never accelerating). Requires
/// `remaining >= min_stop_distance(v)`; returns None otherwise.
pub fn brake_velocity(v: u8, remaining: u32) -> Option<u8> {
    if remaining < min_stop_distance(v) {
        return None;
    }
    if remaining == 0 {
        return Some(0);
    }
    // Largest of {v, v - 1} (at least 1) that leaves a stoppable remainder.
    (v.saturating_sub(1).max(1)..=v.clamp(1, MAX_VELOCITY))
        .rev()
        .find(|&n| n as u32 <= remaining && remaining - n as u32 >= min_stop_distance(n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const C: u32 = GRID_CELLS;

    fn sum(p: &[u8]) -> u32 {
        p.iter().map(|&v| v as u32).sum()
    }

    #[test]
    fn profiles_are_the_papers() {
        assert_eq!(sum(&MVX), C);
        assert_eq!(sum(&MXX), 2 * C);
        assert_eq!(sum(&MVV[..=4]), C);
        assert_eq!(sum(&MVV[5..]), C);
        assert_eq!(sum(&MVZ[1..]), C);
        assert_eq!(MVX.len() - 1, 7, "Mvx takes 7 HR-steps");
    }

    #[test]
    fn profiles_respect_acceleration_limit() {
        for p in [&MVX[..], &MXX[..], &MVV[..], &MVZ[..]] {
            for w in p.windows(2) {
                assert!(w[0].abs_diff(w[1]) <= 1, "{p:?}");
            }
            assert!(p.iter().all(|&v| v <= MAX_VELOCITY));
        }
        // The cruise loop 6 -> 5 and the switches keep |dv| <= 1.
        assert!(MVV[6].abs_diff(MVV[5]) <= 1);
        assert!(MVV[4].abs_diff(MXX[5]) <= 1);
        assert!(MVV[6].abs_diff(MVZ[1]) <= 1);
    }

    /// Runs a motion with a decision rule, returns (positions, velocities).
    fn run(choices: &mut dyn FnMut(usize) -> ModeChoice, steps: usize) -> (Vec<u32>, Vec<u8>) {
        let mut m = Motion::REST;
        let mut pos = 0;
        let (mut ps, mut vs) = (vec![0], vec![0]);
        for t in 0..steps {
            m = m.next(choices(t));
            pos += m.velocity as u32;
            ps.push(pos);
            vs.push(m.velocity);
        }
        (ps, vs)
    }

    #[test]
    fn mvv_at_cruise_is_on_center_or_boundary() {
        let (ps, vs) = run(&mut |_| ModeChoice::Mvv, 40);
        for (p, v) in ps.iter().zip(&vs) {
            if *v == 5 {
                assert_eq!(
                    p % (C / 2),
                    0,
                    "at speed 5, position {p} is not center/boundary"
                );
            }
        }
        assert_eq!(ps[4], C, "Mvv reaches the first center after 4 steps");
    }

    #[test]
    fn mxx_is_accelerate_then_stop() {
        let mut first = true;
        let (ps, vs) = run(
            &mut |_| {
                if first {
                    first = false;
                    ModeChoice::Mvv
                } else {
                    ModeChoice::Stop
                }
            },
            12,
        );
        assert_eq!(&vs[..10], &MXX[..]);
        assert_eq!(ps[9], 2 * C);
    }

    #[test]
    fn brake_velocity_stops_exactly() {
        for v in 0..=MAX_VELOCITY {
            for extra in 0..30 {
                let mut rem = min_stop_distance(v) + extra;
                let mut cur = v;
                let mut n = 0;
                while rem > 0 || cur > 0 {
                    let nv = brake_velocity(cur, rem).expect("feasible");
                    assert!(nv <= cur && cur - nv <= 1 || cur == 0 && nv <= 1);
                    rem -= nv as u32;
                    cur = nv;
                    n += 1;
                    assert!(n < 200);
                }
            }
        }
        assert_eq!(brake_velocity(5, 5), None);
    }

    fn choice() -> impl Strategy<Value = ModeChoice> {
        prop_oneof![
            Just(ModeChoice::Hold),
            Just(ModeChoice::Mvx),
            Just(ModeChoice::Mxx),
            Just(ModeChoice::Mvv),
            Just(ModeChoice::Stop),
        ]
    }

    proptest! {
        /// Any sequence of choices: |dv| <= 1, rests only on centers, every
        /// finished profile covers whole grids, the stop distance is always
        /// reachable (position + stop distance is a center).
        #[test]
        fn every_choice_sequence_is_kinematically_valid(cs in proptest::collection::vec(choice(), 1..120)) {
            let mut m = Motion::REST;
            let mut pos = 0u32;
            for c in cs {
                let n = m.next(c);
                prop_assert!(n.velocity.abs_diff(m.velocity) <= 1);
                prop_assert!(n.velocity <= MAX_VELOCITY);
                pos += n.velocity as u32;
                if n.velocity == 0 {
                    prop_assert_eq!(pos % C, 0, "stopped off a grid center");
                }
                if n.velocity == 5 {
                    prop_assert_eq!(pos % (C / 2), 0);
                }
                prop_assert_eq!((pos + n.stop_distance()) % C, 0);
                if n.decision_point() != DecisionPoint::None {
                    prop_assert_eq!(pos % C, 0, "decision point off center");
                }
                m = n;
            }
        }

        /// Braking from any reachable state stops on a center no later than
        /// the state's stop distance allows.
        #[test]
        fn braking_from_any_state_stops_within_stop_distance(cs in proptest::collection::vec(choice(), 1..60)) {
            let mut m = Motion::REST;
            let mut pos = 0u32;
            for c in cs {
                m = m.next(c);
                pos += m.velocity as u32;
            }
            let d = brake_stop_distance(m.velocity, pos % C);
            prop_assert!(d <= m.stop_distance() || m.velocity == 0);
            let (mut v, mut rem) = (m.velocity, d);
            while rem > 0 || v > 0 {
                v = brake_velocity(v, rem).unwrap();
                rem -= v as u32;
            }
        }
    }
}
