//! How long each AGV has waited and stalled (not in the paper, which
//! reports endurance limits instead). Waiting at rest ages an AGV upwards
//! in the paper's priority ([`crate::priority::AGING_QUANTUM`]) among the
//! moving ones; a stalled AGV (no new best distance to its goal for long)
//! is routed by the greedy heuristic instead of the learned policy
//! ([`crate::policy::fallback`]). Coordination of the AGVs at rest is
//! [`crate::pibt`].

/// Per-AGV waiting time and stall time.
///
/// `waited` counts HR-steps at rest short of the goal (reset by any move);
/// `stall` counts HR-steps since the AGV last got closer to its goal than
/// ever before on this task (not reset by detours).
pub struct WaitTracker {
    waited: Vec<u32>,
    stall: Vec<u32>,
    best: Vec<u32>,
}

impl WaitTracker {
    /// For `n` AGVs.
    pub fn new(n: usize) -> WaitTracker {
        WaitTracker {
            waited: vec![0; n],
            stall: vec![0; n],
            best: vec![u32::MAX; n],
        }
    }
    /// HR-steps AGV `i` has waited at rest short of its goal.
    pub fn waited(&self, i: usize) -> u32 {
        self.waited[i]
    }
    /// HR-steps since `i` last reached a new best distance to its goal.
    pub fn stall(&self, i: usize) -> u32 {
        self.stall[i]
    }
    /// Whether `i` has stood on its goal since it got it (it may have been
    /// pushed off since).
    pub fn arrived(&self, i: usize) -> bool {
        self.best[i] == 0
    }
    /// Updates `i`'s stall from its current goal distance (`u32::MAX` when it
    /// has no goal, 0 at the goal).
    pub fn progress(&mut self, i: usize, dist: u32) {
        if dist == 0 || dist == u32::MAX || dist < self.best[i] {
            self.best[i] = dist;
            self.stall[i] = 0;
        } else {
            self.stall[i] = self.stall[i].saturating_add(1);
        }
    }
    /// Forgets `i`'s waiting and progress (new goal).
    pub fn reset(&mut self, i: usize) {
        self.waited[i] = 0;
        self.stall[i] = 0;
        self.best[i] = u32::MAX;
    }
    /// Updates `i` after its command: waiting grows only for an AGV at rest
    /// that did not move and is not exempt (at its goal, no task, moving).
    pub fn record(&mut self, i: usize, moved: bool, exempt: bool) {
        self.waited[i] = if moved || exempt {
            0
        } else {
            self.waited[i].saturating_add(1)
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waiting_grows_only_when_not_exempt() {
        let mut w = WaitTracker::new(2);
        w.record(0, false, false);
        w.record(0, false, false);
        w.record(1, false, true);
        assert_eq!((w.waited(0), w.waited(1)), (2, 0));
        w.record(0, true, false);
        assert_eq!(w.waited(0), 0);
    }

    #[test]
    fn stall_counts_from_the_best_distance_and_survives_detours() {
        let mut w = WaitTracker::new(1);
        w.progress(0, 10);
        w.progress(0, 9);
        assert_eq!(w.stall(0), 0);
        w.progress(0, 10); // detour
        w.progress(0, 9); // back, but no new best
        assert_eq!(w.stall(0), 2);
        w.progress(0, 8);
        assert_eq!(w.stall(0), 0);
        w.reset(0);
        w.progress(0, 30);
        assert_eq!(w.stall(0), 0);
    }

    #[test]
    fn arrival_is_remembered_until_a_new_goal() {
        let mut w = WaitTracker::new(1);
        w.progress(0, 2);
        assert!(!w.arrived(0));
        w.progress(0, 0);
        w.progress(0, 1); // pushed off
        assert!(w.arrived(0));
        w.reset(0);
        assert!(!w.arrived(0));
    }

    /// A resting AGV whose goal's field is still being computed (off the
    /// loop, a big map) does not stall: the wait is the controller's.
    #[test]
    fn the_stall_clock_stands_while_the_field_is_coming() {
        use crate::dvc::{Controller, ControllerConfig};
        use hr_model::map::CoarseMap;
        use shm_types::{AgvCommand, AgvState, state_flags};
        let map = CoarseMap::new_free("big", 1500, 1500).unwrap();
        let config = ControllerConfig {
            guidance_off_thread: true,
            ..Default::default()
        };
        let mut ctl = Controller::builder(map, 1).config(config).build().unwrap();
        ctl.set_goal(0, 1499 * 1500 + 1499).unwrap();
        let mut rest = [AgvState {
            agv_id: 0,
            x_cells: 5,
            y_cells: 5,
            flags: state_flags::LOCALIZED,
            ..Default::default()
        }];
        let mut cmds = [AgvCommand::default()];
        let mut pending_steps = 0;
        for t in 0..60_000 {
            rest[0].step = t;
            ctl.step(t, &rest, &mut cmds).unwrap();
            std::thread::sleep(std::time::Duration::from_millis(1));
            if !ctl.awaiting_guidance(0) {
                break;
            }
            pending_steps += 1;
            assert_eq!(
                ctl.stall(0),
                0,
                "HR-step {t}: stalled while the field is coming"
            );
        }
        assert!(
            pending_steps > 1,
            "a 2.25 M-grid field comes in later than one step"
        );
        assert!(!ctl.awaiting_guidance(0), "the field came in");
    }
}
