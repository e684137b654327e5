//! The step's phase clock: how long each of [`Controller::step`]'s calls
//! took, for people benchmarking deadlines (`cargo bench -p benches
//! --bench deadline` prints it). Off by default
//! ([`super::ControllerConfig::phase_clock`]); off, the step reads no
//! clock. On, it reads the monotonic clock once per phase (13 reads, a
//! fraction of a microsecond; no allocation, no lock).
//!
//! ```
//! use controller::dvc::{Controller, STEP_PHASES};
//! use hr_model::map::CoarseMap;
//! use shm_types::{AgvCommand, AgvState, state_flags};
//!
//! let map = CoarseMap::new_free("demo", 8, 8).unwrap();
//! let mut ctl = Controller::builder(map, 1).phase_clock(true).build().unwrap();
//! ctl.set_goal(0, 7).unwrap();
//! let states = [AgvState { agv_id: 0, x_cells: 5, y_cells: 5, flags: state_flags::LOCALIZED, ..Default::default() }];
//! let mut cmds = [AgvCommand::default()];
//! let stats = ctl.step(0, &states, &mut cmds).unwrap();
//! for (name, ns) in STEP_PHASES.iter().zip(stats.phase_ns) {
//!     println!("{name}: {ns} ns");
//! }
//! ```

use super::StepStats;
use std::time::Instant;

/// The step's calls in order, as [`StepStats::phase_ns`] holds them.
pub const STEP_PHASES: [&str; 12] = [
    "guidance",
    "decode",
    "anchors",
    "claims",
    "parked walls",
    "keys and zones",
    "inference",
    "coordination",
    "requests",
    "priorities",
    "grants",
    "emit",
];

/// Laps of one step: each [`lap`](Self::lap) ends the next phase of
/// [`STEP_PHASES`], writing the time since the last lap into its slot.
pub(super) struct PhaseClock {
    last: Option<Instant>,
    phase: usize,
}

impl PhaseClock {
    /// Starts the clock, or a clock that reads nothing when `on` is false.
    pub(super) fn start(on: bool) -> PhaseClock {
        PhaseClock {
            last: on.then(Instant::now),
            phase: 0,
        }
    }

    /// Ends the current phase.
    pub(super) fn lap(&mut self, stats: &mut StepStats) {
        if let (Some(t), Some(slot)) = (self.last, stats.phase_ns.get_mut(self.phase)) {
            let now = Instant::now();
            *slot = u32::try_from(now.duration_since(t).as_nanos()).unwrap_or(u32::MAX);
            self.last = Some(now);
        }
        self.phase += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dvc::Controller;
    use hr_model::map::CoarseMap;
    use shm_types::{AgvCommand, AgvState, state_flags};

    fn run(clock: bool) -> (StepStats, u128) {
        let map = CoarseMap::new_free("t", 12, 12).unwrap();
        let mut ctl = Controller::builder(map, 4)
            .phase_clock(clock)
            .build()
            .unwrap();
        let states: Vec<AgvState> = (0..4)
            .map(|i| AgvState {
                agv_id: i,
                x_cells: 5 + 30 * i as i32,
                y_cells: 5,
                flags: state_flags::LOCALIZED,
                ..Default::default()
            })
            .collect();
        for i in 0..4 {
            ctl.set_goal(i, 140 - i).unwrap();
        }
        let mut cmds = vec![AgvCommand::default(); 4];
        let t0 = Instant::now();
        let stats = ctl.step(0, &states, &mut cmds).unwrap();
        (stats, t0.elapsed().as_nanos())
    }

    #[test]
    fn the_phases_add_up_to_at_most_the_step_and_are_zero_when_off() {
        let (on, wall) = run(true);
        let sum: u128 = on.phase_ns.iter().map(|&ns| ns as u128).sum();
        assert!(sum > 0, "a step takes time: {:?}", on.phase_ns);
        assert!(sum <= wall, "phases {sum} ns, whole step {wall} ns");
        let (off, _) = run(false);
        assert_eq!(off.phase_ns, [0; STEP_PHASES.len()]);
        // The clock changes no decision.
        assert_eq!(
            StepStats {
                phase_ns: [0; STEP_PHASES.len()],
                ..on
            },
            off
        );
    }
}
