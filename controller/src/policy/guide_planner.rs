//! Following guide paths ([`super::guide_path`]), with their planning in
//! the step or on a thread of its own. An A* across a large site costs
//! the step milliseconds (random:160:0.1, 2,048 AGVs: step p99 3.5 ms on
//! the free-flow field, 9.6 ms with guide paths planned in the step), and
//! a path can wait: until it comes, the AGV descends the free-flow field.
//!
//! [`Guides`] keeps each AGV's path and finds it on it; only asking for a
//! path differs. In the step the planner runs at once, within the step's
//! expansion budget. Off the step the asks go over an `rtrb` ring to the
//! planner thread, which owns the traffic and runs every search to its
//! end, and paths come back over another ring; the step reads them before
//! the network runs and again before the greedy rows steer
//! ([`Guides::collect`]). Tickets tell an answer from a newer ask. Rings
//! and path buffers are sized at start-up, and an ask that finds its ring
//! full is asked again later: nothing is lost, and off the step
//! ([`Planning::OffStep`]) the step never waits. In lockstep
//! ([`Planning::OffStepInLockstep`]) it waits for the answers to its own
//! asks, so a run decides the same every time.
//!
//! Each row also tells the planner where it rests, waiting or just
//! stopped, and each step's start is a tick: the waits measured per grid
//! price the searches ([`GuidePaths::seen`]).
//!
//! A path is planned against the traffic of its moment, and an AGV that
//! meets a jam on it would keep it until pushed off. So the path of an
//! AGV that waited at rest since its last ask is planned again
//! `replan_after` HR-steps after that ask, against the traffic and the
//! waits of now (after Chen et al., whose guide paths are recomputed
//! periodically); it keeps following the old one until the new one
//! comes. Only AGVs that wait replan: on free floor a new path only adds
//! turns (every path every 32 HR-steps cost the shared MovingAI maps' cells of
//! 100 AGVs 5% of their makespan; README, "Re-planned guide paths").
//!
//! Each AGV's path also gives the network its waypoint
//! ([`Guides::waypoint`]): the grid a few entries ahead on it, where the
//! guidance vector u points.

use super::fallback::LAST_MILE;
use super::guide_path::{GIVE_UP_STALL, GuidePathConfig, GuidePaths, NONE, PATH_CAP, Planning};
use super::{BatchRow, MacroAction, Preference};
use hr_model::map::{CoarseMap, Dir, GridId};
use rtrb::{Consumer, Producer, RingBuffer};
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Entries ahead of its last known place on its path where an AGV is
/// looked for (it may pass several grid centers between two decisions).
const LOOK_AHEAD: usize = 24;

/// HR-steps before a goal the planner found no path to is asked again.
const RETRY_NO_PATH: u64 = 64;

/// How long an idle planner sleeps before it looks for asks again.
const IDLE: Duration = Duration::from_micros(200);

/// How long a step in lockstep sleeps before it looks for its answers
/// again.
const LOCKSTEP_POLL: Duration = Duration::from_micros(20);

/// What the step asks of the planner thread.
#[derive(Debug, Clone, Copy)]
enum Ask {
    /// A new path for `agv` (its old one leaves the traffic).
    Plan {
        agv: u32,
        ticket: u32,
        from: GridId,
        goal: GridId,
    },
    /// `agv` has passed the entries before `to` of path `ticket`.
    Passed { agv: u32, ticket: u32, to: u16 },
    /// `agv` follows no path any more.
    Drop { agv: u32 },
    /// An operator blocked or freed a grid.
    Blocked { grid: GridId, blocked: bool },
    /// An AGV decided on `grid`, after waiting there or on arrival.
    Seen { grid: GridId, waited: bool },
    /// An HR-step ended.
    Tick,
}

/// A path the planner thread found (`len` 0: none).
struct Planned {
    agv: u32,
    ticket: u32,
    len: u16,
    entries: [u32; PATH_CAP],
}

/// The step's end of the planner thread.
struct Planner {
    asks: Producer<Ask>,
    answers: Consumer<Planned>,
    thread: Option<JoinHandle<()>>,
    /// Wait in [`Guides::collect`] for the answers to every plan asked.
    lockstep: bool,
    /// Plans asked and answers taken so far.
    asked: u64,
    answered: u64,
}

enum Backend {
    InStep(Box<GuidePaths>),
    OffThread(Planner),
}

/// Whether `row` follows a guide path: beyond the last mile and not
/// stalled too long (then the field alone decides).
fn follows_path(row: &BatchRow) -> bool {
    row.dist > LAST_MILE && row.stall < GIVE_UP_STALL
}

/// Plans the planner thread may have in hand when a replan is asked off
/// lockstep. A replan can wait and a search is the planner's dearest work
/// (random:160:0.1, 1,024 AGVs: 3,171 plans a run without replans, 5,900
/// with them): replans use the planner's spare time, and a planner
/// behind with the plans AGVs lack gets none (in lockstep it keeps up by
/// construction; in the step they share its expansion budget).
const REPLAN_BACKLOG: u64 = 16;

/// Unsent news of an AGV, sent again at the next step's start.
const UNSENT_PASSED: u8 = 1;
const UNSENT_DROP: u8 = 2;

/// The fleet's guide paths as the step follows them.
pub struct Guides {
    backend: Backend,
    grids: usize,
    /// `PATH_CAP` entries (A* states `4 grid + heading`) per AGV.
    paths: Vec<u32>,
    len: Vec<u16>,
    /// Index of the AGV's last known grid on its path.
    at: Vec<u16>,
    goal: Vec<GridId>,
    /// The latest ask's ticket, and whether its answer is still to come.
    ticket: Vec<u32>,
    waiting: Vec<bool>,
    /// HR-step before which the goal of a path not found is not asked.
    retry_at: Vec<u64>,
    unsent: Vec<u8>,
    backlog: bool,
    blocked_unsent: VecDeque<(GridId, bool)>,
    step: u64,
    /// HR-step of each AGV's latest ask, and whether it waited at rest
    /// since.
    asked_at: Vec<u64>,
    waited_since: Vec<bool>,
    replan_after: u64,
}

/// The guide paths as the step reads them: shared refs only, so the
/// request pass may read them from the workers
/// ([`MacroPolicy::routes`](super::MacroPolicy::routes)).
#[derive(Clone, Copy)]
pub struct Routes<'a> {
    paths: &'a [u32],
    len: &'a [u16],
    at: &'a [u16],
}

impl Routes<'_> {
    /// Grids `agv`'s guide path runs straight on along `d` from `from`
    /// (an entry within `LOOK_AHEAD` of its last known one), if any.
    pub fn straight_ahead(&self, agv: u32, from: GridId, d: Dir) -> Option<u32> {
        let a = agv as usize;
        let (at, len) = (*self.at.get(a)? as usize, self.len[a] as usize);
        let k0 = (at..len.min(at + LOOK_AHEAD)).find(|&k| self.grid(a, k) == from)?;
        let run = (k0..len - 1)
            .take_while(|&k| self.heading(a, k) == d)
            .count();
        (run > 0).then_some(run as u32)
    }

    /// Grid of path entry `k` of `a`.
    fn grid(&self, a: usize, k: usize) -> GridId {
        self.paths[a * PATH_CAP + k] / 4
    }

    /// Direction of the move from path entry `k` of `a` to entry `k + 1`.
    fn heading(&self, a: usize, k: usize) -> Dir {
        Dir::ALL[(self.paths[a * PATH_CAP + k + 1] % 4) as usize]
    }
}

impl Guides {
    /// Paths of `agents` AGVs on `map`, planned where `cfg.planning` says
    /// (if the system refuses a thread, in the step:
    /// [`off_thread`](Self::off_thread) tells).
    pub fn new(map: &CoarseMap, agents: usize, cfg: GuidePathConfig) -> Guides {
        let in_step = || Backend::InStep(Box::new(GuidePaths::new(map, agents, cfg)));
        let lockstep = cfg.planning == Planning::OffStepInLockstep;
        let backend = match cfg.planning {
            Planning::InStep => in_step(),
            _ => Planner::spawn(map, agents, cfg, lockstep)
                .map_or_else(|_| in_step(), Backend::OffThread),
        };
        Guides {
            backend,
            grids: map.len(),
            paths: vec![0; agents * PATH_CAP],
            len: vec![0; agents],
            at: vec![0; agents],
            goal: vec![NONE; agents],
            ticket: vec![0; agents],
            waiting: vec![false; agents],
            retry_at: vec![0; agents],
            unsent: vec![0; agents],
            backlog: false,
            blocked_unsent: VecDeque::with_capacity(1024),
            step: 0,
            asked_at: vec![0; agents],
            waited_since: vec![false; agents],
            replan_after: u64::from(cfg.replan_after),
        }
    }

    /// Whether these buffers fit `agents` AGVs on `map`.
    pub fn fits(&self, map: &CoarseMap, agents: usize) -> bool {
        self.grids == map.len() && self.len.len() >= agents
    }

    /// Whether planning runs on its own thread.
    pub fn off_thread(&self) -> bool {
        matches!(self.backend, Backend::OffThread(_))
    }

    /// Starts HR-step `step`: a new expansion budget in the step; off it,
    /// the news that could not be sent before.
    pub fn new_step(&mut self, step: u64) {
        self.step = step;
        let planner = match &mut self.backend {
            Backend::InStep(p) => {
                p.tick();
                p.new_step();
                return;
            }
            Backend::OffThread(p) => p,
        };
        // Off lockstep a tick lost to a full ring only lets the waits seen
        // fade later.
        planner.send(Ask::Tick);
        while let Some(&(grid, blocked)) = self.blocked_unsent.front() {
            if !planner.send(Ask::Blocked { grid, blocked }) {
                break;
            }
            self.blocked_unsent.pop_front();
        }
        if self.backlog {
            self.backlog = false;
            for a in 0..self.len.len() {
                if self.unsent[a] != 0 {
                    self.send_news(a);
                }
            }
        }
    }

    /// Takes in the paths the planner thread has found (in lockstep,
    /// after waiting for every one asked).
    pub fn collect(&mut self) {
        let Backend::OffThread(planner) = &mut self.backend else {
            return;
        };
        loop {
            let Ok(ans) = planner.answers.pop() else {
                // A planner that ended (it never does but by a bug) is
                // not waited for: the rows keep the field's ranking.
                let alive = !planner.answers.is_abandoned();
                if planner.lockstep && planner.answered < planner.asked && alive {
                    // Lockstep is for runs that must decide the same every
                    // time, not for the real-time loop: a short sleep
                    // leaves the cores to the planner and the drivers.
                    std::thread::sleep(LOCKSTEP_POLL);
                    continue;
                }
                break;
            };
            planner.answered += 1;
            let a = ans.agv as usize;
            if a >= self.len.len() || !self.waiting[a] || ans.ticket != self.ticket[a] {
                continue; // a newer ask, or a drop, overtook it
            }
            self.waiting[a] = false;
            let n = ans.len as usize;
            self.paths[a * PATH_CAP..][..n].copy_from_slice(&ans.entries[..n]);
            (self.len[a], self.at[a]) = (ans.len, 0);
            if n == 0 {
                self.retry_at[a] = self.step + RETRY_NO_PATH;
            }
        }
    }

    /// An operator blocked or freed `grid` (planning in the step reads the
    /// map it is given; the thread keeps a copy).
    pub fn map_changed(&mut self, grid: GridId, blocked: bool) {
        if let Backend::OffThread(p) = &mut self.backend
            && (!self.blocked_unsent.is_empty() || !p.send(Ask::Blocked { grid, blocked }))
        {
            self.blocked_unsent.push_back((grid, blocked));
        }
    }

    /// Forgets the path of `agv` (a new task, or none).
    pub fn reset(&mut self, agv: u32) {
        let a = agv as usize;
        if a < self.len.len() {
            self.drop_path(a);
        }
    }

    /// The guide path of `agv` from its last known grid on.
    #[cfg(test)]
    fn path(&self, agv: u32) -> impl Iterator<Item = GridId> + '_ {
        let a = agv as usize;
        (self.at[a] as usize..self.len[a] as usize).map(move |k| self.grid(a, k))
    }

    fn grid(&self, a: usize, k: usize) -> GridId {
        self.routes().grid(a, k)
    }

    fn heading(&self, a: usize, k: usize) -> Dir {
        self.routes().heading(a, k)
    }

    /// Keeps `row`'s path up to date (once per row and step): drops it
    /// within the last mile or after a long stall, drops what is behind,
    /// and asks for a new one where it is missing, stale, left behind or
    /// due again after waits (planned at once in the step; off it, it
    /// comes with a later [`collect`](Self::collect)).
    pub fn ask_ahead(&mut self, map: &CoarseMap, row: &BatchRow) {
        let a = row.agv as usize;
        if a >= self.len.len() {
            return;
        }
        self.see(row);
        if !follows_path(row) {
            self.drop_path(a);
            return;
        }
        self.waited_since[a] |= row.waited > 0;
        match self.find(row) {
            // While a new path is on its way the planner owns the old
            // one no more: passes on it are not news.
            Some(k) if k > self.at[a] as usize => {
                self.at[a] = k as u16;
                if !self.waiting[a] {
                    self.unsent[a] |= UNSENT_PASSED;
                    self.send_news(a);
                }
            }
            Some(_) => {}
            None => return self.ask(map, a, row.pos, row.goal),
        }
        let due = self.asked_at[a] + self.replan_after;
        if self.replan_after > 0
            && self.waited_since[a]
            && self.step >= due
            && self.planner_has_room()
        {
            self.ask(map, a, row.pos, row.goal);
        }
    }

    /// Whether a replan may be asked now ([`REPLAN_BACKLOG`]).
    fn planner_has_room(&self) -> bool {
        match &self.backend {
            Backend::InStep(_) => true,
            Backend::OffThread(p) => p.lockstep || p.asked - p.answered < REPLAN_BACKLOG,
        }
    }

    /// Tells the planner that `row` rests on its grid, waiting there or
    /// just stopped ([`GuidePaths::seen`]). Off the step a sample is
    /// dropped while the ring is more than half full: the plans keep their
    /// room. In lockstep none is dropped ([`Planner::send`]).
    fn see(&mut self, row: &BatchRow) {
        let (grid, waited) = (row.pos, row.waited > 0);
        match &mut self.backend {
            Backend::InStep(p) => p.seen(grid, waited),
            Backend::OffThread(p) => {
                if p.lockstep || 2 * p.asks.slots() > p.asks.buffer().capacity() {
                    p.send(Ask::Seen { grid, waited });
                }
            }
        }
    }

    /// `row`'s index on its path, with a next grid after it.
    fn find(&self, row: &BatchRow) -> Option<usize> {
        let a = row.agv as usize;
        if a >= self.len.len() || self.goal[a] != row.goal {
            return None;
        }
        let (at, len) = (self.at[a] as usize, self.len[a] as usize);
        (at..len.min(at + LOOK_AHEAD))
            .find(|&k| self.grid(a, k) == row.pos)
            .filter(|&k| k + 1 < len)
    }

    /// The paths as the step reads them ([`Routes`]).
    pub fn routes(&self) -> Routes<'_> {
        Routes {
            paths: &self.paths,
            len: &self.len,
            at: &self.at,
        }
    }

    /// Ranks the next grid of `row`'s guide path first in `p` (and sets
    /// `out` to it). Masked moves stay masked.
    pub fn steer(&self, row: &BatchRow, out: &mut MacroAction, p: &mut Preference) {
        if !follows_path(row) {
            return;
        }
        let Some(at) = self.find(row) else {
            return;
        };
        let next = MacroAction::from_dir(self.heading(row.agv as usize, at));
        let i = next as usize;
        if p[i] == f32::NEG_INFINITY {
            return;
        }
        let best = (0..p.len())
            .filter(|&k| k != i)
            .map(|k| p[k])
            .fold(f32::NEG_INFINITY, f32::max);
        if p[i] <= best {
            p[i] = best + 0.5;
        }
        *out = next;
    }

    /// The grid `ahead` entries on along `row`'s guide path (its last one
    /// nearer the end); `None` without one.
    pub fn waypoint(&self, row: &BatchRow, ahead: usize) -> Option<GridId> {
        if !follows_path(row) {
            return None;
        }
        let at = self.find(row)?;
        let a = row.agv as usize;
        Some(self.grid(a, (at + ahead).min(self.len[a] as usize - 1)))
    }

    /// A new path for `a`: planned at once in the step (within its
    /// budget), asked of the planner thread off it.
    fn ask(&mut self, map: &CoarseMap, a: usize, from: GridId, goal: GridId) {
        let same_goal = self.goal[a] == goal;
        if same_goal && (self.waiting[a] || self.step < self.retry_at[a]) {
            return; // asked already, or found no path lately
        }
        let replan = same_goal && self.len[a] > 0;
        self.goal[a] = goal;
        self.unsent[a] = 0;
        self.asked_at[a] = self.step;
        self.waited_since[a] = false;
        // Off the step a replan (same goal, a path in hand) keeps following
        // the old path until the new one comes; in the step it comes now.
        if !replan || matches!(self.backend, Backend::InStep(_)) {
            (self.len[a], self.at[a]) = (0, 0);
        }
        match &mut self.backend {
            Backend::InStep(p) => {
                if p.plan(map, a, from, goal) {
                    let e = p.entries(a);
                    self.paths[a * PATH_CAP..][..e.len()].copy_from_slice(e);
                    self.len[a] = e.len() as u16;
                }
            }
            Backend::OffThread(p) => {
                let ticket = self.ticket[a].wrapping_add(1);
                let plan = Ask::Plan {
                    agv: a as u32,
                    ticket,
                    from,
                    goal,
                };
                if p.send(plan) {
                    p.asked += 1;
                    self.ticket[a] = ticket;
                    self.waiting[a] = true;
                } else if !replan {
                    self.goal[a] = NONE; // asked again next time
                }
            }
        }
    }

    /// Takes `a`'s path out of the traffic.
    fn drop_path(&mut self, a: usize) {
        let had = self.len[a] > 0 || self.waiting[a] || self.goal[a] != NONE;
        (self.len[a], self.at[a], self.goal[a]) = (0, 0, NONE);
        self.waiting[a] = false;
        self.retry_at[a] = 0;
        if had {
            self.unsent[a] = UNSENT_DROP;
            self.send_news(a);
        }
    }

    /// Sends `a`'s unsent news (a backlog when the ring is full).
    fn send_news(&mut self, a: usize) {
        let ask = if self.unsent[a] & UNSENT_DROP != 0 {
            Ask::Drop { agv: a as u32 }
        } else if self.unsent[a] & UNSENT_PASSED != 0 {
            Ask::Passed {
                agv: a as u32,
                ticket: self.ticket[a],
                to: self.at[a],
            }
        } else {
            return;
        };
        let sent = match &mut self.backend {
            Backend::InStep(p) => {
                match ask {
                    Ask::Drop { .. } => p.reset(a as u32),
                    _ => p.passed(a, self.at[a] as usize),
                }
                true
            }
            Backend::OffThread(p) => p.send(ask),
        };
        if sent {
            self.unsent[a] = 0;
        } else {
            self.backlog = true;
        }
    }
}

impl Planner {
    /// Sends `ask`; whether it went. In lockstep a full ring is waited
    /// on, so what the planner sees never depends on the thread timing:
    /// the planner sleeps while its ring is empty, and an unpaced run of
    /// steps without plans fills the ring meanwhile (51 AGVs on a 25 x 25
    /// map lost sightings, and two runs of it differed, 1 in 40). Off
    /// lockstep a full ring refuses it (the caller asks again, or loses a
    /// sighting).
    fn send(&mut self, mut ask: Ask) -> bool {
        loop {
            match self.asks.push(ask) {
                Ok(()) => return true,
                Err(rtrb::PushError::Full(back)) => {
                    if !self.lockstep || self.asks.is_abandoned() {
                        return false;
                    }
                    ask = back;
                    std::thread::sleep(LOCKSTEP_POLL);
                }
            }
        }
    }

    fn spawn(
        map: &CoarseMap,
        agents: usize,
        cfg: GuidePathConfig,
        lockstep: bool,
    ) -> std::io::Result<Planner> {
        // Per AGV and step at most a sighting, a drop or a pass, and an
        // ask; room for two steps of everything, answers for every AGV at
        // once.
        let (asks, asks_rx) = RingBuffer::new(6 * agents + 1024);
        let (answers_tx, answers) = RingBuffer::new(agents + 64);
        let mut map = map.clone();
        // One expansion per A* state: every search ends, within buffers
        // sized here (no allocation on this thread either).
        let states = u32::try_from(4 * map.len()).unwrap_or(u32::MAX);
        let cfg = GuidePathConfig {
            expansions_per_step: states,
            ..cfg
        };
        // Built here, so the thread allocates nothing once it runs.
        let mut core = GuidePaths::new(&map, agents, cfg);
        let tickets = vec![NONE; agents];
        let ready = Arc::new(AtomicBool::new(false));
        let started = Arc::clone(&ready);
        let thread = std::thread::Builder::new()
            .name("hirad-guide-paths".into())
            .spawn(move || {
                if !lockstep {
                    yield_to_the_step();
                }
                started.store(true, Ordering::Release);
                plan_forever(&mut core, &mut map, tickets, asks_rx, answers_tx)
            })?;
        // The thread's own start-up allocates; let it be over before the
        // first step, which must see no allocation on any thread.
        while !ready.load(Ordering::Acquire) {
            std::thread::sleep(IDLE);
        }
        Ok(Planner {
            asks,
            answers,
            thread: Some(thread),
            lockstep,
            asked: 0,
            answered: 0,
        })
    }
}

impl Drop for Planner {
    fn drop(&mut self) {
        // Dropping the ask producer abandons the ring; the thread sees it
        // and ends after its current search.
        let (tx, _) = RingBuffer::new(1);
        drop(std::mem::replace(&mut self.asks, tx));
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Puts the planner thread under `SCHED_IDLE`: it runs only on a core
/// the step and its helpers leave free. Off the step nothing waits for a
/// path (the AGV descends the free-flow field until it comes), and a
/// planner at normal priority took a whole core in lockstep runs, so a
/// helper thread lost its core in the middle of a chunk (2,048 AGVs with
/// one helper on this 2-core machine: step p99 7.9 ms, 2.1 ms with the
/// planner idle). Lowering one's own class needs no permission; where the
/// OS refuses it anyway the planner runs as before.
fn yield_to_the_step() {
    use thread_priority::{
        NormalThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let _ = set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle),
    );
}

/// The planner thread: asks in, paths out, until the step's end goes.
fn plan_forever(
    core: &mut GuidePaths,
    map: &mut CoarseMap,
    mut tickets: Vec<u32>,
    mut asks: Consumer<Ask>,
    mut answers: Producer<Planned>,
) {
    let agents = tickets.len();
    loop {
        // A step's end that is gone wants no more paths: asks still queued
        // are dropped, so a controller stops at once (it waited for a
        // backlog of searches, 6 s at 2,048 AGVs after 350 HR-steps).
        if asks.is_abandoned() {
            return;
        }
        let Ok(ask) = asks.pop() else {
            std::thread::sleep(IDLE);
            continue;
        };
        match ask {
            Ask::Plan {
                agv,
                ticket,
                from,
                goal,
            } => {
                let a = agv as usize;
                if a >= agents {
                    continue;
                }
                core.new_step();
                core.plan(map, a, from, goal);
                tickets[a] = ticket;
                let e = core.entries(a);
                let mut ans = Planned {
                    agv,
                    ticket,
                    len: e.len() as u16,
                    entries: [0; PATH_CAP],
                };
                ans.entries[..e.len()].copy_from_slice(e);
                while let Err(rtrb::PushError::Full(back)) = answers.push(ans) {
                    if answers.is_abandoned() {
                        return;
                    }
                    ans = back;
                    std::thread::sleep(IDLE);
                }
            }
            Ask::Passed { agv, ticket, to } => {
                let a = agv as usize;
                if a < agents && tickets[a] == ticket {
                    core.passed(a, to as usize);
                }
            }
            Ask::Drop { agv } => {
                if (agv as usize) < agents {
                    core.reset(agv);
                    tickets[agv as usize] = NONE;
                }
            }
            Ask::Blocked { grid, blocked } => {
                if (grid as usize) < map.len() {
                    map.set_blocked(grid, blocked);
                }
            }
            Ask::Seen { grid, waited } => core.seen(grid, waited),
            Ask::Tick => core.tick(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(agv: u32, pos: GridId, goal: GridId) -> BatchRow {
        BatchRow {
            agv,
            pos,
            goal,
            dist: 99,
            waited: 0,
            stall: 0,
            valid: [true; 5],
        }
    }

    fn guides(m: &CoarseMap, agents: usize, planning: Planning) -> Guides {
        let cfg = GuidePathConfig {
            planning,
            ..GuidePathConfig::default()
        };
        Guides::new(m, agents, cfg)
    }

    /// Guides that plan a waiting AGV's path again `after` HR-steps on.
    fn replanning(m: &CoarseMap, agents: usize, planning: Planning, after: u32) -> Guides {
        let cfg = GuidePathConfig {
            planning,
            replan_after: after,
            ..GuidePathConfig::default()
        };
        Guides::new(m, agents, cfg)
    }

    fn traffic(g: &Guides) -> &GuidePaths {
        match &g.backend {
            Backend::InStep(p) => p,
            Backend::OffThread(_) => unreachable!("in the step"),
        }
    }

    /// One HR-step of `rows`: asks, answers, then each row steered.
    fn step(g: &mut Guides, m: &CoarseMap, t: u64, rows: &[BatchRow]) -> Vec<MacroAction> {
        g.new_step(t);
        for r in rows {
            g.ask_ahead(m, r);
        }
        g.collect();
        rows.iter()
            .map(|r| {
                let (mut out, mut p) = (MacroAction::Stay, [0.0; 5]);
                g.steer(r, &mut out, &mut p);
                out
            })
            .collect()
    }

    #[test]
    fn straight_ahead_counts_the_path_grids_before_its_turn() {
        let m = CoarseMap::new_free("t", 6, 6).unwrap();
        let mut gp = guides(&m, 1, Planning::InStep);
        gp.new_step(0);
        gp.ask_ahead(&m, &row(0, 0, 35));
        let p: Vec<_> = gp.path(0).collect();
        let first = gp.heading(0, 0);
        let run = (0..p.len() - 1)
            .take_while(|&k| gp.heading(0, k) == first)
            .count();
        assert_eq!(gp.routes().straight_ahead(0, 0, first), Some(run as u32));
        // From the turn on, the other way; never back, nor off the path.
        let turn = p[run];
        let second = gp.heading(0, run);
        assert_eq!(
            gp.routes().straight_ahead(0, turn, second),
            Some((p.len() - 1 - run) as u32)
        );
        assert_eq!(gp.routes().straight_ahead(0, turn, first), None);
        assert_eq!(gp.routes().straight_ahead(0, 0, first.reverse()), None);
        assert_eq!(
            gp.routes().straight_ahead(0, 7, first),
            None,
            "(1, 1) is off the L"
        );
        assert_eq!(
            gp.routes().straight_ahead(0, 35, second),
            None,
            "the goal ends it"
        );
        assert_eq!(gp.routes().straight_ahead(1, 0, first), None, "no such AGV");
    }

    #[test]
    fn steer_ranks_the_next_path_grid_first_and_replans_off_the_path() {
        let m = CoarseMap::new_free("t", 6, 6).unwrap();
        let mut gp = guides(&m, 1, Planning::InStep);
        gp.new_step(0);
        gp.ask_ahead(&m, &row(0, 0, 35));
        let mut out = MacroAction::Stay;
        let mut p = [0.0, 0.0, 0.0, 0.0, 1.0];
        gp.steer(&row(0, 0, 35), &mut out, &mut p);
        assert_eq!(out, MacroAction::from_dir(gp.heading(0, 0)));
        assert_eq!(p[out as usize], 1.5);
        // One grid on: the same path, its first grid out of the traffic.
        let next = gp.path(0).nth(1).unwrap();
        step(&mut gp, &m, 1, &[row(0, next, 35)]);
        let t = traffic(&gp);
        assert_eq!((t.load(0), t.load(next), t.counts()), (0, 1, (1, 0)));
        // Pushed to (1, 1), off either L-shaped path: a new one from there.
        step(&mut gp, &m, 2, &[row(0, 7, 35)]);
        let new: Vec<_> = gp.path(0).collect();
        assert_eq!((new[0], new.len(), traffic(&gp).counts()), (7, 9, (2, 0)));
        let t = traffic(&gp);
        assert!((0..36).all(|g| t.load(g) == u16::from(new.contains(&g))));
        // Within the last mile, or stalled too long: no path, no traffic.
        for (k, r) in [
            BatchRow {
                dist: LAST_MILE,
                ..row(0, 7, 35)
            },
            BatchRow {
                stall: GIVE_UP_STALL,
                ..row(0, 7, 35)
            },
        ]
        .into_iter()
        .enumerate()
        {
            step(&mut gp, &m, 10 + 2 * k as u64, &[row(0, 7, 35)]);
            assert_eq!(gp.path(0).count(), 9);
            let mut q = [0.0, 0.0, 0.0, 0.0, 1.0];
            gp.new_step(11 + 2 * k as u64);
            gp.ask_ahead(&m, &r);
            gp.steer(&r, &mut out, &mut q);
            assert_eq!((gp.path(0).count(), q), (0, [0.0, 0.0, 0.0, 0.0, 1.0]));
            assert!((0..36).all(|g| traffic(&gp).load(g) == 0));
        }
    }

    #[test]
    fn the_waypoint_lies_ahead_on_the_path_and_at_most_at_its_end() {
        let m = CoarseMap::new_free("corridor", 20, 1).unwrap();
        let mut gp = guides(&m, 1, Planning::InStep);
        step(&mut gp, &m, 0, &[row(0, 0, 19)]);
        assert_eq!(gp.waypoint(&row(0, 0, 19), 2), Some(2));
        step(&mut gp, &m, 1, &[row(0, 5, 19)]);
        assert_eq!(gp.waypoint(&row(0, 5, 19), 30), Some(19));
        let last_mile = BatchRow {
            dist: LAST_MILE,
            ..row(0, 11, 19)
        };
        assert_eq!(gp.waypoint(&last_mile, 2), None);
    }

    /// In lockstep the planner thread decides as the step would, step by
    /// step: the same paths, passes and drops reach its traffic.
    #[test]
    fn the_planner_thread_in_lockstep_finds_the_paths_the_step_would() {
        let m = CoarseMap::new_free("t", 9, 5).unwrap();
        let (l, r) = (2 * 9, 2 * 9 + 8);
        let mut on = guides(&m, 2, Planning::InStep);
        let mut off = guides(&m, 2, Planning::OffStepInLockstep);
        assert!(off.off_thread() && !on.off_thread());
        let mut rows = [row(0, l, r), row(1, r, l)];
        for t in 0..4 {
            let (a, b) = (step(&mut on, &m, t, &rows), step(&mut off, &m, t, &rows));
            assert_eq!(a, b, "HR-step {t}");
            for agv in 0..2 {
                let (x, y): (Vec<_>, Vec<_>) = (on.path(agv).collect(), off.path(agv).collect());
                assert!(!x.is_empty());
                assert_eq!(x, y, "HR-step {t}, AGV {agv}");
            }
            // Each AGV one grid on along its path.
            for (agv, row) in rows.iter_mut().enumerate() {
                row.pos = on.path(agv as u32).nth(1).unwrap();
            }
        }
        // The two streams took different rows (contraflow was seen).
        assert_ne!(
            on.path(0).nth(1).map(|g| g / 9),
            on.path(1).nth(1).map(|g| g / 9)
        );
        // AGV 0 leaves; a new path for AGV 1 sees no traffic but its own.
        on.reset(0);
        off.reset(0);
        rows[1].pos = 4 * 9 + 4;
        assert_eq!(
            step(&mut on, &m, 9, &rows[1..]),
            step(&mut off, &m, 9, &rows[1..])
        );
        assert_eq!(
            on.path(1).collect::<Vec<_>>(),
            off.path(1).collect::<Vec<_>>()
        );
    }

    /// The waits the step sees reach the planner thread in lockstep as
    /// they reach the step's own planner: a path then goes round the grid
    /// where an AGV stood waiting, the same in both.
    #[test]
    fn waits_seen_in_the_step_steer_the_planner_thread_as_the_step() {
        let m = CoarseMap::new_free("t", 9, 5).unwrap();
        let (l, mid, r) = (2 * 9, 2 * 9 + 4, 2 * 9 + 8);
        let mut on = guides(&m, 2, Planning::InStep);
        let mut off = guides(&m, 2, Planning::OffStepInLockstep);
        // AGV 1 stands on `mid` for 20 HR-steps, its goal straight below.
        let mut waiting = row(1, mid, 4 * 9 + 4);
        for t in 0..20 {
            waiting.waited = t as u32;
            let (a, b) = (
                step(&mut on, &m, t, &[waiting]),
                step(&mut off, &m, t, &[waiting]),
            );
            assert_eq!(a, b, "HR-step {t}");
        }
        let rows = [row(0, l, r)];
        assert_eq!(step(&mut on, &m, 20, &rows), step(&mut off, &m, 20, &rows));
        let (x, y): (Vec<_>, Vec<_>) = (on.path(0).collect(), off.path(0).collect());
        assert_eq!(x, y);
        assert!(x.ends_with(&[r]) && !x.contains(&mid), "{x:?}");
    }

    /// AGV 0 is planned straight through `mid` and waits at its start;
    /// AGV 1 then stands waiting on `mid`. `replan_after` HR-steps after
    /// its ask AGV 0's path is planned again, round `mid`; unless AGV 0
    /// never waited, and then it keeps its path. The step's planner and
    /// the thread in lockstep agree.
    #[test]
    fn a_waiting_agvs_path_is_planned_again_round_the_waits_seen_since() {
        let m = CoarseMap::new_free("t", 9, 5).unwrap();
        let (l, mid, r) = (2 * 9, 2 * 9 + 4, 2 * 9 + 8);
        let after = 32;
        for (planning, waits) in [
            (Planning::InStep, true),
            (Planning::OffStepInLockstep, true),
            (Planning::InStep, false),
        ] {
            let mut g = replanning(&m, 2, planning, after as u32);
            let mut rows = [row(0, l, r), row(1, mid, 4 * 9 + 4)];
            step(&mut g, &m, 0, &rows[..1]);
            assert!(g.path(0).any(|x| x == mid), "the first path is straight");
            for t in 1..=after {
                rows[0].waited = if waits { t as u32 } else { 0 };
                rows[1].waited = t as u32;
                step(&mut g, &m, t, &rows);
                let through = g.path(0).any(|x| x == mid);
                let replanned = waits && t == after;
                assert_eq!(through, !replanned, "{planning:?}, HR-step {t}");
            }
            assert!(g.path(0).last() == Some(r));
        }
    }

    /// Off the step a path planned again keeps being followed until the
    /// new one comes.
    #[test]
    fn off_the_step_the_old_path_is_followed_until_the_new_one_comes() {
        let m = CoarseMap::new_free("t", 30, 30).unwrap();
        let mut off = replanning(&m, 1, Planning::OffStep, 32);
        let mut r = row(0, 0, 899);
        let mut t = 0;
        let poll = |g: &mut Guides, r: &BatchRow, t: &mut u64, until: &dyn Fn(&Guides) -> bool| {
            while !until(g) {
                assert!(*t < 100_000, "no answer after {t} polls");
                std::thread::sleep(Duration::from_millis(1));
                *t += 1;
                g.new_step(*t);
                g.ask_ahead(&m, r);
                g.collect();
            }
        };
        off.new_step(0);
        off.ask_ahead(&m, &r);
        poll(&mut off, &r, &mut t, &|g| g.path(0).count() > 0);
        let old: Vec<_> = off.path(0).collect();
        // Waiting on its start until the replan is due: asked, still kept.
        r.waited = 1;
        t += 32;
        off.new_step(t);
        off.ask_ahead(&m, &r);
        assert!(off.waiting[0], "a new path was asked");
        assert_eq!(off.path(0).collect::<Vec<_>>(), old);
        assert_eq!(off.waypoint(&r, 2), Some(old[2]));
        r.waited = 0;
        poll(&mut off, &r, &mut t, &|g| !g.waiting[0]);
        assert!(off.path(0).count() > 0 && off.path(0).last() == Some(899));
    }

    /// Off the step, unwaited: a path comes a step or more later.
    #[test]
    fn off_the_step_a_path_comes_later_and_the_step_does_not_wait() {
        let m = CoarseMap::new_free("t", 30, 30).unwrap();
        let mut off = guides(&m, 1, Planning::OffStep);
        let mut on = guides(&m, 1, Planning::InStep);
        let r = row(0, 0, 899);
        step(&mut on, &m, 0, &[r]);
        off.new_step(0);
        off.ask_ahead(&m, &r);
        let mut t = 1;
        while off.path(0).count() == 0 {
            assert!(t < 100_000, "no path after {t} polls");
            std::thread::sleep(Duration::from_millis(1));
            off.new_step(t);
            off.ask_ahead(&m, &r);
            off.collect();
            t += 1;
        }
        assert_eq!(
            on.path(0).collect::<Vec<_>>(),
            off.path(0).collect::<Vec<_>>()
        );
    }
}
