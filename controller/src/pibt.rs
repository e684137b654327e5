//! Priority inheritance with backtracking over the AGVs at rest (Okumura,
//! Machida, Défago and Tamura, "Priority inheritance with backtracking for
//! iterative multi-agent path finding", AIJ 2022), the rule by which HiRAD
//! resolves the macro moves of its decision points in crowds and corridors.
//!
//! Every HR-step the AGVs resting on a grid center are the *participants*.
//! In descending priority each one that is still undecided tries its
//! candidate grids in the order its macro policy ranks them (a neighbour
//! or its own grid). A candidate held by a resting, undecided participant
//! is taken by *pushing* it: the pushed AGV inherits the pusher's turn and
//! must move away (its own grid is now reserved), never onto its pusher's
//! grid; if it cannot, the pusher backtracks to its next candidate. An AGV
//! whose candidates all fail stays where it is.
//!
//! What the continuous world adds:
//! - Grids held by AGVs that do not take part (moving, held, faulted) are
//!   closed, except the grid a mover is *leaving* (its rear, behind it):
//!   that one is taken without a push, and its taker waits at rest until
//!   the claim is released or it may follow the mover into it
//!   ([`crate::follow`]). The caller says which grids are open, closed or
//!   leaving.
//! - A move onto the grid of a participant is a *wait* for that AGV to
//!   leave: nobody moves into a grid before it is empty. Discrete PIBT may
//!   rotate a cycle of agents at once; here a cycle of waits would never
//!   move, so an AGV only follows one whose own move does not wait.
//! - A push fails *cornered* when the pushed AGV has no way out but its
//!   pusher's grid (a dead-end pocket, or a chain of such). Its pusher then
//!   does not stay: it gives way if it can, so the cornered AGV can come
//!   out (PIBT would have the pusher wait for ever there).
//! - A decided move is only an intention: the micro layer still asks for
//!   the grid, and the exclusive claims ([`crate::claims`]) grant it only
//!   when nobody holds it, so safety never rests on this plan.
//!
//! Each participant is decided once per step (a failed AGV is assigned its
//! own grid at once; a cornered one is undecided again, to be tried by its
//! other neighbours, at most four), so one step costs O(participants x 5)
//! candidate checks, each O(1) on flat arrays indexed by grid id. The recursion of
//! the paper runs on an explicit stack sized at start-up: chains of pushes
//! as long as the fleet need no thread stack and allocate nothing.

use fixedbitset::FixedBitSet;
use hr_model::map::GridId;
use shm_types::NONE_ID;

/// Candidates per AGV: four neighbours and its own grid.
pub const CANDIDATES: usize = 5;

/// How a grid looks to a participant planning a move onto it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Free, or held by a participant (who may be pushed).
    Open,
    /// Being vacated by an AGV that does not take part: take it and wait.
    Leaving,
    /// An obstacle, off the map, or held by an AGV that does not take part.
    Closed,
}

/// What the planner asks about the world and the participants.
pub trait Ground {
    /// The grids `agv` would go to, best first (its own grid among them),
    /// [`NONE_ID`] in unused slots; `pusher` is the AGV pushing it
    /// ([`NONE_ID`] for one deciding on its own turn).
    fn candidates(&mut self, agv: u32, pusher: u32) -> [GridId; CANDIDATES];
    /// Whether `g`, not `agv`'s own grid, is open to `agv`.
    fn access(&self, agv: u32, g: GridId) -> Access;
}

#[derive(Debug, Clone, Copy)]
struct Frame {
    agv: u32,
    parent: u32,
    /// Next candidate to try.
    k: u8,
    cands: [GridId; CANDIDATES],
    /// Some candidate failed for a passing reason (reserved, closed, a
    /// wait rule, a push that failed elsewhere): not cornered.
    escape: bool,
    /// A pushed AGV could only leave through this one's grid: staying
    /// would keep both where they are.
    no_stay: bool,
}

/// How the frame just popped ended, for the frame below it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    Moved,
    /// Could not move; `cornered`: none of its grids but its pusher's
    /// could ever take it (a dead end behind its pusher).
    Failed {
        cornered: bool,
    },
}

/// Reservations of one HR-step, every buffer sized at construction.
pub struct Inheritance {
    /// Grid a participant rests on, per AGV ([`NONE_ID`]: not taking part).
    pos: Vec<GridId>,
    /// Decided next grid per AGV ([`NONE_ID`]: undecided).
    next: Vec<GridId>,
    /// The pusher of each AGV this step.
    pushed_by: Vec<u32>,
    /// Whether an AGV's decided move waits on another participant (its
    /// target is that one's grid): such an AGV is not followed, so that
    /// waits never close a cycle (a rotation cannot be driven).
    waits: Vec<bool>,
    /// Participant resting on each grid.
    occupant: Vec<u32>,
    /// Participant that reserved each grid.
    reserved: Vec<u32>,
    /// Grids with an occupant or a reservation (listed in `touched`); one
    /// bit per grid, so the common answer (neither) is read from cache.
    touched_bits: FixedBitSet,
    touched: Vec<GridId>,
    members: Vec<u32>,
    stack: Vec<Frame>,
    /// (cornered AGV, its pusher) of this step's cornered pushes.
    cornered: Vec<(u32, u32)>,
}

impl Inheritance {
    /// Buffers for a map of `grids` grids and a fleet of `agents`.
    pub fn new(grids: usize, agents: usize) -> Inheritance {
        Inheritance {
            pos: vec![NONE_ID; agents],
            next: vec![NONE_ID; agents],
            pushed_by: vec![NONE_ID; agents],
            waits: vec![false; agents],
            occupant: vec![NONE_ID; grids],
            reserved: vec![NONE_ID; grids],
            touched_bits: FixedBitSet::with_capacity(grids),
            touched: Vec::with_capacity(2 * agents),
            members: Vec::with_capacity(agents),
            stack: Vec::with_capacity(agents),
            cornered: Vec::with_capacity(agents),
        }
    }

    fn touch(&mut self, g: GridId) {
        self.touched_bits.insert(g as usize);
        self.touched.push(g);
    }
    /// Occupant of `g` or [`NONE_ID`], read under its bit.
    fn occ(&self, g: GridId) -> u32 {
        if self.touched_bits.contains(g as usize) {
            self.occupant[g as usize]
        } else {
            NONE_ID
        }
    }
    /// Reserver of `g` or [`NONE_ID`], read under its bit.
    fn res(&self, g: GridId) -> u32 {
        if self.touched_bits.contains(g as usize) {
            self.reserved[g as usize]
        } else {
            NONE_ID
        }
    }

    /// Forgets the last step in O(its participants).
    pub fn clear(&mut self) {
        for &g in &self.touched {
            self.occupant[g as usize] = NONE_ID;
            self.reserved[g as usize] = NONE_ID;
            self.touched_bits.remove(g as usize);
        }
        self.touched.clear();
        for &i in &self.members {
            let i = i as usize;
            self.pos[i] = NONE_ID;
            self.next[i] = NONE_ID;
            self.pushed_by[i] = NONE_ID;
            self.waits[i] = false;
        }
        self.members.clear();
        self.cornered.clear();
    }

    /// Adds AGV `agv`, at rest on `at`, as a participant.
    pub fn join(&mut self, agv: u32, at: GridId) {
        debug_assert_eq!(self.occ(at), NONE_ID, "two AGVs rest on {at}");
        self.pos[agv as usize] = at;
        self.occupant[at as usize] = agv;
        self.touch(at);
        self.members.push(agv);
    }

    /// The participant resting on `g`, if any.
    pub fn occupant(&self, g: GridId) -> Option<u32> {
        let o = self.occ(g);
        (o != NONE_ID).then_some(o)
    }

    /// The grid `agv` decided to go to (its own grid to stay), if decided.
    pub fn next(&self, agv: u32) -> Option<GridId> {
        let n = self.next[agv as usize];
        (n != NONE_ID).then_some(n)
    }

    /// The AGV whose move pushed `agv` this step, if any.
    pub fn pushed_by(&self, agv: u32) -> Option<u32> {
        let p = self.pushed_by[agv as usize];
        (p != NONE_ID).then_some(p)
    }

    /// This step's pushes that failed cornered: (the cornered AGV, its
    /// pusher), so that the caller can lift the cornered one above its
    /// pusher until it is out (it inherits the pusher's priority for more
    /// than the one step of PIBT: otherwise the pusher, given way to, comes
    /// straight back and the two shuttle for ever).
    pub fn cornered(&self) -> &[(u32, u32)] {
        &self.cornered
    }

    /// The participant that reserved `g` this step, if any.
    pub fn reserved_by(&self, g: GridId) -> Option<u32> {
        let r = self.res(g);
        (r != NONE_ID).then_some(r)
    }

    /// Decides `root` and everyone it pushes. Call for every participant in
    /// descending priority; decided ones are skipped.
    pub fn solve(&mut self, root: u32, ground: &mut impl Ground) {
        if self.pos[root as usize] == NONE_ID || self.next[root as usize] != NONE_ID {
            return;
        }
        self.stack.clear();
        let first = self.frame(root, NONE_ID, ground);
        self.stack.push(first);
        let mut child: Option<Outcome> = None;
        while let Some(mut top) = self.stack.last().copied() {
            let i = top.agv as usize;
            match child.take() {
                Some(Outcome::Moved) => {
                    self.stack.pop();
                    child = Some(Outcome::Moved);
                    continue;
                }
                Some(Outcome::Failed { cornered }) => {
                    if cornered {
                        top.no_stay = true;
                    } else {
                        top.escape = true;
                    }
                    // Backtrack: the pushed AGV could not leave.
                    let v = self.next[i];
                    if self.res(v) == top.agv {
                        self.reserved[v as usize] = NONE_ID;
                    }
                    let o = self.occ(v);
                    if o != NONE_ID && self.pushed_by[o as usize] == top.agv {
                        self.pushed_by[o as usize] = NONE_ID;
                    }
                    if cornered && o != NONE_ID {
                        // Capacity is the fleet: a repeat beyond it adds nothing.
                        if self.cornered.len() < self.cornered.capacity() {
                            self.cornered.push((o, top.agv));
                        }
                        // Undecided again: it may follow its pusher out
                        // on its own turn.
                        self.next[o as usize] = NONE_ID;
                        if self.res(v) == o {
                            self.reserved[v as usize] = NONE_ID;
                        }
                    }
                    self.next[i] = NONE_ID;
                    self.waits[i] = false;
                }
                None => {}
            }
            let parent_pos = match top.parent {
                NONE_ID => NONE_ID,
                p => self.pos[p as usize],
            };
            let mut k = top.k as usize;
            let mut pushed = None;
            let mut chosen = false;
            while k < CANDIDATES {
                let v = top.cands[k];
                k += 1;
                let own = v == self.pos[i];
                if v == NONE_ID || v == parent_pos || (own && top.no_stay) {
                    continue;
                }
                if self.res(v) != NONE_ID {
                    top.escape |= !own;
                    continue;
                }
                let o = self.occ(v);
                let decided = !own && o != NONE_ID && self.next[o as usize] != NONE_ID;
                // Following is only behind an AGV whose own move does not
                // wait: no swap, rotation or other cycle of waits.
                if decided && (self.next[o as usize] == self.pos[i] || self.waits[o as usize]) {
                    top.escape = true;
                    continue;
                }
                if !own && ground.access(top.agv, v) == Access::Closed {
                    top.escape = true;
                    continue;
                }
                self.reserve(v, top.agv);
                self.next[i] = v;
                self.waits[i] = !own && o != NONE_ID;
                if !own && o != NONE_ID && !decided {
                    self.pushed_by[o as usize] = top.agv;
                    pushed = Some(o);
                }
                chosen = true;
                break;
            }
            top.k = k as u8;
            if let Some(f) = self.stack.last_mut() {
                *f = top;
            }
            match (chosen, pushed) {
                (true, Some(o)) => {
                    let child = self.frame(o, top.agv, ground);
                    self.stack.push(child);
                }
                (true, None) => {
                    self.stack.pop();
                    child = Some(Outcome::Moved);
                }
                (false, _) => {
                    // Nothing works: stay (over a pusher's reservation).
                    let here = self.pos[i];
                    self.reserve(here, top.agv);
                    self.next[i] = here;
                    self.waits[i] = false;
                    self.stack.pop();
                    child = Some(Outcome::Failed {
                        cornered: !top.escape,
                    });
                }
            }
        }
    }

    /// A new frame for `agv`, pushed by `parent`, with its candidates.
    fn frame(&self, agv: u32, parent: u32, ground: &mut impl Ground) -> Frame {
        Frame {
            agv,
            parent,
            k: 0,
            cands: ground.candidates(agv, parent),
            escape: false,
            no_stay: false,
        }
    }

    fn reserve(&mut self, g: GridId, agv: u32) {
        if self.occ(g) == NONE_ID && self.res(g) == NONE_ID {
            self.touch(g);
        }
        self.reserved[g as usize] = agv;
    }
}

#[cfg(test)]
mod tests;
