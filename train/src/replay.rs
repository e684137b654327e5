//! Replay of failed worlds (after Jiang, Grefenstette and Rocktäschel,
//! "Prioritized Level Replay", ICML 2021): the worlds where a greedy lane
//! missed its goal are kept by seed and started again, so the imitation term
//! sees the rare concave pockets the deployed policy loops in far more often
//! than fresh worlds show them. A world leaves the queue when it is drawn;
//! failing again puts it back at the end.

use std::collections::VecDeque;

/// Seeds of worlds a greedy lane failed, oldest first.
#[derive(Debug, Clone)]
pub struct FailedWorlds {
    seeds: VecDeque<u64>,
    capacity: usize,
    /// Probability that a new episode replays a failed world.
    share: f64,
}

impl FailedWorlds {
    /// Keeps at most `capacity` seeds; `share` of new episodes replay one
    /// while any is kept (0 turns replay off).
    pub fn new(capacity: usize, share: f64) -> FailedWorlds {
        FailedWorlds {
            seeds: VecDeque::with_capacity(capacity),
            capacity,
            share: share.clamp(0.0, 1.0),
        }
    }

    /// Remembers a failed world, forgetting the oldest when full.
    pub fn failed(&mut self, seed: u64) {
        if self.capacity == 0 || self.share == 0.0 {
            return;
        }
        if self.seeds.len() == self.capacity {
            self.seeds.pop_front();
        }
        self.seeds.push_back(seed);
    }

    /// The world to replay next, if `draw` (uniform in [0, 1)) falls in
    /// the replay share and a failed world is kept.
    pub fn next(&mut self, draw: f64) -> Option<u64> {
        if draw < self.share {
            self.seeds.pop_front()
        } else {
            None
        }
    }

    /// Forgets every kept world (the worlds changed).
    pub fn clear(&mut self) {
        self.seeds.clear();
    }

    /// Failed worlds kept.
    pub fn len(&self) -> usize {
        self.seeds.len()
    }

    /// Whether none is kept.
    pub fn is_empty(&self) -> bool {
        self.seeds.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_worlds_come_back_oldest_first_within_the_share() {
        let mut f = FailedWorlds::new(2, 0.5);
        assert_eq!(f.next(0.0), None);
        f.failed(1);
        f.failed(2);
        f.failed(3);
        assert_eq!(f.len(), 2);
        assert_eq!(
            f.next(0.7),
            None,
            "outside the share a fresh world is drawn"
        );
        assert_eq!(f.next(0.2), Some(2));
        assert_eq!(f.next(0.2), Some(3));
        assert!(f.is_empty());
    }

    #[test]
    fn a_zero_share_keeps_nothing() {
        let mut f = FailedWorlds::new(8, 0.0);
        f.failed(1);
        assert!(f.is_empty());
        assert_eq!(f.next(0.0), None);
    }
}
