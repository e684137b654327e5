//! Operator interventions on a timer, for soak runs (`agv-sim demo
//! --operator-every N`): every N HR-steps of progress the demo sends the
//! controller one request through the operator service, as a site's
//! operator would, and undoes it N steps later. The requests rotate over
//! blocking a random free grid (maintenance), pausing one random AGV and
//! pausing the whole fleet. Answers are counted: refusals are expected
//! after a controller restart (the new controller starts with the map and
//! pauses of its configuration, so an undo may find nothing to undo),
//! timeouts while a controller restarts.

use hr_model::map::{CoarseMap, GridId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::link::LinkConfig;
use shm_types::link::operator::{OperatorClient, OperatorRequestError};
use shm_types::operator_op as op;
use std::time::Duration;

/// What is in force and must be undone next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pending {
    Blocked(GridId),
    Paused(u32),
    PausedAll,
}

/// The timer and its tallies.
pub struct OperatorTimer {
    every: u64,
    next: u64,
    link: LinkConfig,
    client: Option<OperatorClient>,
    free: Vec<GridId>,
    agents: u32,
    rng: ChaCha8Rng,
    pending: Option<Pending>,
    round: u64,
    /// Requests sent, answered OK, refused, and failed (no controller
    /// reachable, or no answer in time).
    pub sent: u64,
    /// Answered OK.
    pub ok: u64,
    /// Refused by the controller.
    pub refused: u64,
    /// Not answered.
    pub failed: u64,
}

impl OperatorTimer {
    /// A timer over `map`'s free grids and `agents` AGVs (`every == 0`:
    /// never acts).
    pub fn new(every: u64, link: &LinkConfig, map: &CoarseMap, agents: usize, seed: u64) -> Self {
        OperatorTimer {
            every,
            next: every,
            link: link.clone(),
            client: None,
            free: (0..map.len() as GridId)
                .filter(|&g| !map.is_blocked(g))
                .collect(),
            agents: agents as u32,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x0e7a),
            pending: None,
            round: 0,
            sent: 0,
            ok: 0,
            refused: 0,
            failed: 0,
        }
    }

    /// Acts when progress reached the next multiple of `every`.
    pub fn tick(&mut self, step: u64) {
        if self.every == 0 || step < self.next || self.free.is_empty() || self.agents == 0 {
            return;
        }
        self.next = step + self.every;
        let (code, target) = match self.pending.take() {
            Some(Pending::Blocked(g)) => (op::UNBLOCK_GRID, g),
            Some(Pending::Paused(a)) => (op::RESUME, a),
            Some(Pending::PausedAll) => (op::RESUME_ALL, 0),
            None => {
                self.round += 1;
                let p = match self.round % 3 {
                    0 => Pending::Blocked(self.free[self.rng.random_range(0..self.free.len())]),
                    1 => Pending::Paused(self.rng.random_range(0..self.agents)),
                    _ => Pending::PausedAll,
                };
                self.pending = Some(p);
                match p {
                    Pending::Blocked(g) => (op::BLOCK_GRID, g),
                    Pending::Paused(a) => (op::PAUSE, a),
                    Pending::PausedAll => (op::PAUSE_ALL, 0),
                }
            }
        };
        self.request(code, target);
    }

    fn request(&mut self, code: u8, target: u32) {
        self.sent += 1;
        if self.client.is_none() {
            self.client = OperatorClient::open(&self.link).ok();
        }
        let Some(client) = &self.client else {
            self.failed += 1;
            return;
        };
        match client.request(code, target, Duration::from_secs(1)) {
            Ok(_) => self.ok += 1,
            Err(OperatorRequestError::Refused(_)) => self.refused += 1,
            Err(_) => {
                self.failed += 1;
                // Reconnect next time (the controller may have restarted).
                self.client = None;
            }
        }
    }

    /// The tallies as JSON.
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "every": self.every,
            "sent": self.sent,
            "ok": self.ok,
            "refused": self.refused,
            "failed": self.failed,
        })
    }
}
