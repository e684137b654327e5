//! A task source's complete state, as a journal snapshot records it
//! (`crate::journal`): what a replay needs to continue exactly, checked on
//! restore so that a state of another scenario is refused, not guessed at.

use super::{Active, Board, Completion, GridId, LifelongTasks, OneShotTasks, Task};

/// Which completions a source keeps for [`TaskSource::completed`]; the
/// count in the ledger is always exact.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Retain {
    /// Every completion (the in-process runner's makespan and flowtime).
    All,
    /// Only each AGV's first (at most one per AGV, preallocated): what the
    /// controller process needs, bounded over a lifelong run.
    FirstPerAgv,
}

/// Position of the lifelong stream's seeded generator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RngState {
    /// ChaCha key.
    pub seed: [u8; 32],
    /// Stream number.
    pub stream: u64,
    /// Offset in the stream, in 32-bit words.
    pub word_pos: u128,
}

/// A source's complete state (journal snapshots): restoring it into a
/// source of the same scenario continues exactly as the original would.
/// Busy stations are not part of it: they follow from the active tasks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceState {
    /// Fleet size.
    pub agents: usize,
    /// Tasks issued (the lifelong stream's next task id).
    pub issued: u64,
    /// Tasks completed.
    pub completed: u64,
    /// Which completions are kept.
    pub retain: Retain,
    /// The lifelong stream's generator (None for one-shot sources).
    pub rng: Option<RngState>,
    /// (AGV, its task in flight), by AGV.
    pub active: Vec<(u32, Active)>,
    /// Kept completions, in completion order.
    pub done: Vec<Completion>,
}

impl Board {
    /// Keeps each AGV's first completion only, in room reserved now.
    pub(super) fn retain_first(&mut self) {
        let kept = &mut self.kept;
        kept.fill(false);
        self.completions
            .retain(|c| !std::mem::replace(&mut kept[c.agv as usize], true));
        self.completions.reserve(self.active.len());
        self.retain = Retain::FirstPerAgv;
    }

    pub(super) fn state(&self, rng: Option<RngState>) -> SourceState {
        SourceState {
            agents: self.active.len(),
            issued: self.issued,
            completed: self.completed,
            retain: self.retain,
            rng,
            active: (0..self.active.len() as u32)
                .filter_map(|i| self.active[i as usize].map(|a| (i, a)))
                .collect(),
            done: self.completions.clone(),
        }
    }

    /// The board of `s`, checked to be one this board could have become;
    /// `fits` checks a task of an AGV against the source's points.
    pub(super) fn restored(
        &self,
        s: &SourceState,
        fits: impl Fn(u32, &Task) -> Result<(), String>,
    ) -> Result<Board, String> {
        let n = self.active.len();
        if s.agents != n {
            return Err(format!("snapshot of {} AGVs, this fleet has {n}", s.agents));
        }
        if s.retain != self.retain {
            return Err(format!(
                "snapshot keeps {:?} completions, this source {:?}",
                s.retain, self.retain
            ));
        }
        if s.completed + s.active.len() as u64 != s.issued {
            return Err(format!(
                "issued {} != completed {} + {} in progress",
                s.issued,
                s.completed,
                s.active.len()
            ));
        }
        let mut b = Board::new(n);
        b.retain = s.retain;
        (b.issued, b.completed) = (s.issued, s.completed);
        for &(agv, a) in &s.active {
            let slot = b.active.get_mut(agv as usize);
            let slot = slot.ok_or_else(|| format!("AGV {agv} is not in the fleet"))?;
            if slot.replace(a).is_some() {
                return Err(format!("AGV {agv} has two active tasks"));
            }
            if a.task.id as u64 >= s.issued || a.picked_at.is_some() && a.task.pickup.is_none() {
                return Err(format!(
                    "AGV {agv}: task {} is not one in flight",
                    a.task.id
                ));
            }
            fits(agv, &a.task).map_err(|e| format!("AGV {agv}: {e}"))?;
        }
        let all = s.retain == Retain::All;
        if all && s.done.len() as u64 != s.completed || s.done.len() as u64 > s.completed {
            return Err(format!(
                "{} completions kept of {}",
                s.done.len(),
                s.completed
            ));
        }
        for c in &s.done {
            let kept = b.kept.get_mut(c.agv as usize);
            let kept = kept.ok_or_else(|| format!("AGV {} is not in the fleet", c.agv))?;
            if std::mem::replace(kept, true) && !all {
                return Err(format!("two first completions of AGV {}", c.agv));
            }
            fits(c.agv, &c.task).map_err(|e| format!("AGV {}: {e}", c.agv))?;
        }
        b.completions.reserve(if all { 0 } else { n });
        b.completions.extend_from_slice(&s.done);
        Ok(b)
    }
}

impl OneShotTasks {
    /// [`TaskSource::restore`].
    pub(super) fn restore_state(&mut self, s: &SourceState) -> Result<(), String> {
        if s.rng.is_some() {
            return Err("snapshot of a lifelong stream, this is a one-shot run".into());
        }
        let board = self.board.restored(s, |agv, t| {
            let want = (agv, None, self.goals[agv as usize]);
            if (t.id, t.pickup, t.goal) == want {
                Ok(())
            } else {
                Err(format!("task {t:?} is not its one-shot task"))
            }
        })?;
        // One task per AGV, so every completion is kept: handed = active
        // or done.
        let mut handed = vec![false; self.len()];
        for (agv, _) in &s.active {
            handed[*agv as usize] = true;
        }
        for c in &s.done {
            if std::mem::replace(&mut handed[c.agv as usize], true) {
                return Err(format!("AGV {} has more than its one task", c.agv));
            }
        }
        if s.done.len() as u64 != s.completed {
            return Err("one-shot completions missing".into());
        }
        (self.board, self.handed) = (board, handed);
        Ok(())
    }
}

impl LifelongTasks {
    /// Where the seeded generator stands.
    pub(super) fn rng_state(&self) -> RngState {
        RngState {
            seed: self.rng.get_seed(),
            stream: self.rng.get_stream(),
            word_pos: self.rng.get_word_pos(),
        }
    }

    /// [`TaskSource::restore`].
    pub(super) fn restore_state(&mut self, s: &SourceState) -> Result<(), String> {
        let Some(r) = s.rng else {
            return Err("snapshot of a one-shot run, this is a lifelong stream".into());
        };
        if r.seed != self.rng.get_seed() {
            return Err("snapshot of a stream with another seed".into());
        }
        if s.issued > self.total as u64 {
            return Err(format!("{} tasks issued of {}", s.issued, self.total));
        }
        let board = self.board.restored(s, |_, t| {
            let is = |g: Option<GridId>, points: &[GridId]| g.is_some_and(|g| points.contains(&g));
            if is(t.pickup, &self.pickups) && is(Some(t.goal), &self.dropoffs) {
                Ok(())
            } else {
                Err(format!("task {t:?} is not between this stream's stations"))
            }
        })?;
        self.board = board;
        self.rng.set_stream(r.stream);
        self.rng.set_word_pos(r.word_pos);
        self.busy.clear();
        for a in self.board.active.clone().iter().flatten() {
            if let (Some(p), None) = (a.task.pickup, a.picked_at) {
                self.mark(p);
            }
            self.mark(a.task.goal);
        }
        Ok(())
    }
}
