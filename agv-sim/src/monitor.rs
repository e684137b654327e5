//! Safety monitor: checks every HR-step transition of the whole fleet
//! against the rules of the paper's HR model ("High-Resolution
//! Spatiotemporal Modeling": AGVs occupy one grid, velocity = cells per
//! HR-step with |dv| <= 1; "Micro Velocity-Control Layer": v <= 5, rest and
//! turns only on grid centers).
//!
//! AGVs are discs one grid (c = 10 cells) across. During a step each center
//! moves linearly from its previous to its next position, so collisions and
//! obstacle or map-boundary violations are judged over the whole motion
//! t in [0, 1], not only at the end points: two AGVs passing through each
//! other within one step are caught.
//!
//! Positions and motions are `glam` integer vectors of cells (`I64Vec2`:
//! exact for every `i32` coordinate a state can carry, hostile ones too).
//!
//! Pairs are found through per-grid buckets (intrusive linked lists over a
//! flat per-grid head array, reset in O(fleet) after each step), so a check
//! costs O(fleet) for any map size; only implausible motions (off the map,
//! or more than [`MAX_VELOCITY`] cells along an axis) fall back to testing
//! against the whole fleet.

use glam::{I64Vec2, Vec2Swizzles};
use hr_model::map::{CoarseMap, Dir};
use shm_types::{AgvState, HR_RESOLUTION, MAX_VELOCITY, NONE_ID};

/// Violation records kept per step; counts are exact beyond that.
pub const MAX_RECORDED: usize = 16;

/// Two centers strictly closer than this (one disc diameter) collide.
const DIAMETER: i64 = HR_RESOLUTION as i64;

/// Bucket neighbourhood radius in grids. A legal motion moves a center at
/// most `MAX_VELOCITY` = 5 cells along each axis, so during the step each
/// center stays within L-inf distance 5 of where it started. A collision
/// needs Euclidean (hence L-inf) distance < 10 at some t, so the start
/// points are < 10 + 5 + 5 = 20 cells apart on each axis, i.e. at most
/// 19 cells, which spans at most 2 grid boundaries: start grids differ by
/// <= 2 in row and column. Motions breaking the 5-cell bound are "strays"
/// and are tested against everyone instead.
const NEIGHBOURHOOD: i32 = 2;

/// Bound on the samples walked along one implausibly long motion; a legal
/// one has at most `MAX_VELOCITY` + 1.
const MAX_PATH_SAMPLES: i64 = 1024;

/// What went wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ViolationKind {
    /// Two discs closer than one grid at some time in the step (counted
    /// for every step they overlap).
    Collision,
    /// A disc center inside a static obstacle grid.
    ObstacleHit,
    /// A disc center outside the map.
    OffMap,
    /// v > [`MAX_VELOCITY`].
    OverSpeed,
    /// |v(t+1) - v(t)| > 1.
    Acceleration,
    /// Displacement along the heading differs from the reported velocity.
    DisplacementMismatch,
    /// Motion with a component across the heading axis (or no valid heading).
    OffAxisMotion,
    /// Heading changed although the AGV was not at rest on a grid center.
    TurnWhileMoving,
    /// Came to rest (v = 0) off a grid center; counted on arrival at rest,
    /// not again for each step spent standing there.
    StopOffCenter,
    /// The two state slices do not describe the same AGVs.
    InputMismatch,
    /// Two discs that were at least the site's clearance apart came closer
    /// than it during the step (only with a clearance set).
    Clearance,
}

impl ViolationKind {
    /// True for the kinds counted as kinematic violations.
    pub fn is_kinematic(self) -> bool {
        use ViolationKind::*;
        matches!(
            self,
            OverSpeed
                | Acceleration
                | DisplacementMismatch
                | OffAxisMotion
                | TurnWhileMoving
                | StopOffCenter
        )
    }
}

/// One detected violation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Violation {
    /// HR-step of the transition's end state.
    pub step: u64,
    /// What went wrong.
    pub kind: ViolationKind,
    /// The AGV (the lower-indexed one of a collision pair).
    pub agv: u32,
    /// The other AGV of a collision, otherwise [`NONE_ID`].
    pub other: u32,
}

impl Violation {
    const EMPTY: Violation = Violation {
        step: 0,
        kind: ViolationKind::InputMismatch,
        agv: NONE_ID,
        other: NONE_ID,
    };
}

/// Violation counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counts {
    /// Colliding pairs, each pair once per step.
    pub collisions: u64,
    /// AGV-steps with the center inside an obstacle grid.
    pub obstacle_hits: u64,
    /// AGV-steps with the center outside the map.
    pub off_map: u64,
    /// (AGV, kinematic rule) pairs broken.
    pub kinematic_violations: u64,
    /// Slice length or AGV order mismatches between prev and next.
    pub input_errors: u64,
    /// Pairs that came inside the clearance margin, each once per step.
    pub clearance: u64,
}

impl Counts {
    /// Sum of all counts.
    pub fn total(&self) -> u64 {
        self.collisions
            + self.obstacle_hits
            + self.off_map
            + self.kinematic_violations
            + self.input_errors
            + self.clearance
    }
    /// True when nothing was counted.
    pub fn is_clean(&self) -> bool {
        self.total() == 0
    }
    fn add(&mut self, o: &Counts) {
        self.collisions += o.collisions;
        self.obstacle_hits += o.obstacle_hits;
        self.off_map += o.off_map;
        self.kinematic_violations += o.kinematic_violations;
        self.input_errors += o.input_errors;
        self.clearance += o.clearance;
    }
    fn bump(&mut self, kind: ViolationKind) {
        match kind {
            ViolationKind::Collision => self.collisions += 1,
            ViolationKind::ObstacleHit => self.obstacle_hits += 1,
            ViolationKind::OffMap => self.off_map += 1,
            ViolationKind::InputMismatch => self.input_errors += 1,
            ViolationKind::Clearance => self.clearance += 1,
            _ => self.kinematic_violations += 1,
        }
    }
}

/// Result of checking one transition: exact counts plus the first
/// [`MAX_RECORDED`] violations. Fixed size, so checking never allocates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepReport {
    /// Exact counts for this step.
    pub counts: Counts,
    records: [Violation; MAX_RECORDED],
    len: usize,
}

impl Default for StepReport {
    fn default() -> Self {
        StepReport {
            counts: Counts::default(),
            records: [Violation::EMPTY; MAX_RECORDED],
            len: 0,
        }
    }
}

impl StepReport {
    /// The recorded violations (at most [`MAX_RECORDED`]).
    pub fn violations(&self) -> &[Violation] {
        &self.records[..self.len]
    }
    /// True when the step broke no rule.
    pub fn is_clean(&self) -> bool {
        self.counts.is_clean()
    }
    /// Number of violations of `kind` among the recorded ones.
    pub fn recorded(&self, kind: ViolationKind) -> usize {
        self.violations().iter().filter(|v| v.kind == kind).count()
    }
    fn push(&mut self, v: Violation) {
        self.counts.bump(v.kind);
        if self.len < MAX_RECORDED {
            self.records[self.len] = v;
            self.len += 1;
        }
    }
}

/// One center's straight motion during a step, in cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Seg {
    from: I64Vec2,
    to: I64Vec2,
}

impl Seg {
    fn of(prev: &AgvState, next: &AgvState) -> Seg {
        Seg {
            from: cell(prev),
            to: cell(next),
        }
    }
    fn still(s: &AgvState) -> Seg {
        Seg::of(s, s)
    }
    /// Standing at the motion's start.
    fn at_start(&self) -> Seg {
        Seg {
            from: self.from,
            to: self.from,
        }
    }
    fn delta(&self) -> I64Vec2 {
        self.to - self.from
    }
}

/// A state's center in cells.
fn cell(s: &AgvState) -> I64Vec2 {
    I64Vec2::new(s.x_cells as i64, s.y_cells as i64)
}

/// `a . b` in i128: the products of hostile coordinates (differences up
/// to 2^34) overflow i64.
fn dot_wide(a: I64Vec2, b: I64Vec2) -> i128 {
    a.x as i128 * b.x as i128 + a.y as i128 * b.y as i128
}

/// True when the two linear motions come strictly closer than `dist` at
/// some t in [0, 1]. Exact integer arithmetic: with relative start `p` and
/// relative displacement `d`, the squared distance |p + t d|^2 is minimal
/// at t* = -p.d / d.d, clamped to [0, 1]; in the interior case
/// min = |p|^2 - (p.d)^2 / d.d, compared after multiplying by d.d.
fn come_closer_than(a: &Seg, b: &Seg, dist: i64) -> bool {
    let (p, d) = (a.from - b.from, a.delta() - b.delta());
    let r2 = (dist as i128) * (dist as i128);
    let (pp, pd, dd) = (dot_wide(p, p), dot_wide(p, d), dot_wide(d, d));
    if dd == 0 || pd >= 0 {
        pp < r2
    } else if -pd >= dd {
        let e = p + d;
        dot_wide(e, e) < r2
    } else {
        pp * dd - pd * pd < r2 * dd
    }
}

/// Checks fleet transitions; keeps cumulative totals.
#[derive(Debug, Clone)]
pub struct SafetyMonitor {
    /// Map width and height in grids.
    size: I64Vec2,
    blocked: Vec<bool>,
    /// First AGV index in each grid's bucket, or `NONE_ID`.
    head: Vec<u32>,
    /// Next AGV index in the same bucket, or `NONE_ID`.
    link: Vec<u32>,
    segs: Vec<Seg>,
    stray: Vec<bool>,
    strays: Vec<u32>,
    totals: Counts,
    steps: u64,
    /// Clearance margin in cells beyond the disc diameter (0: none).
    clearance: i64,
}

impl SafetyMonitor {
    /// A monitor for `map`, with scratch preallocated for `n_agents`.
    pub fn new(map: &CoarseMap, n_agents: usize) -> SafetyMonitor {
        SafetyMonitor {
            size: I64Vec2::new(map.width() as i64, map.height() as i64),
            blocked: map.blocked_mask().to_vec(),
            head: vec![NONE_ID; map.len()],
            link: Vec::with_capacity(n_agents),
            segs: Vec::with_capacity(n_agents),
            stray: Vec::with_capacity(n_agents),
            strays: Vec::with_capacity(n_agents),
            totals: Counts::default(),
            steps: 0,
            clearance: 0,
        }
    }

    /// The same monitor, also reporting pairs that come closer than one
    /// disc diameter plus `cells` ([`ViolationKind::Clearance`]).
    pub fn with_clearance(mut self, cells: u32) -> SafetyMonitor {
        self.set_clearance(cells);
        self
    }

    /// See [`SafetyMonitor::with_clearance`].
    pub fn set_clearance(&mut self, cells: u32) {
        self.clearance = cells as i64;
    }

    /// Totals over every checked step.
    pub fn totals(&self) -> Counts {
        self.totals
    }

    /// Number of transitions checked.
    pub fn steps_checked(&self) -> u64 {
        self.steps
    }

    /// Checks the transition `prev` -> `next` (same AGVs, same order).
    pub fn check(&mut self, prev: &[AgvState], next: &[AgvState]) -> StepReport {
        self.check_observed(prev, next, &[])
    }

    /// [`SafetyMonitor::check`] where `observed[i] == false` marks an AGV
    /// whose motion during the step was not seen (its driver was lost, or
    /// it just rejoined): it is still checked for collisions, obstacles and
    /// the map along `prev[i] -> next[i]`, but not for the kinematic rules,
    /// which need two consecutive observations. Missing entries count as
    /// observed.
    pub fn check_observed(
        &mut self,
        prev: &[AgvState],
        next: &[AgvState],
        observed: &[bool],
    ) -> StepReport {
        let mut report = StepReport::default();
        let n = prev.len().min(next.len());
        if prev.len() != next.len() {
            let step = next.first().map_or(0, |s| s.step);
            report.push(single(step, ViolationKind::InputMismatch, NONE_ID));
        }
        self.segs.clear();
        for (i, (p, q)) in prev[..n].iter().zip(&next[..n]).enumerate() {
            let seg = if p.agv_id == q.agv_id {
                if observed.get(i).copied().unwrap_or(true) {
                    check_kinematics(p, q, &mut report);
                }
                Seg::of(p, q)
            } else {
                report.push(single(q.step, ViolationKind::InputMismatch, q.agv_id));
                Seg::still(q)
            };
            self.check_path(&seg, q, &mut report);
            self.segs.push(seg);
        }
        self.check_collisions(&next[..n], &mut report);
        self.totals.add(&report.counts);
        self.steps += 1;
        report
    }

    /// Grid (column, row) holding cell `p`, on the map or not.
    fn grid_cell(p: I64Vec2) -> I64Vec2 {
        p.div_euclid(I64Vec2::splat(HR_RESOLUTION as i64))
    }

    /// Grid id holding cell `p`, or None off the map.
    fn grid_of(&self, p: I64Vec2) -> Option<usize> {
        let g = Self::grid_cell(p);
        let inside = g.cmpge(I64Vec2::ZERO).all() && g.cmplt(self.size).all();
        inside.then(|| (g.y * self.size.x + g.x) as usize)
    }

    /// Off-map and obstacle test over every cell the center passes; each
    /// counted at most once per AGV and step.
    fn check_path(&self, seg: &Seg, q: &AgvState, report: &mut StepReport) {
        let d = seg.delta();
        let n = d.abs().max_element().clamp(1, MAX_PATH_SAMPLES);
        let (mut off, mut hit) = (false, false);
        for k in 0..=n {
            match self.grid_of(seg.from + round_div(d * k, n)) {
                None => off = true,
                Some(g) => hit |= self.blocked[g],
            }
        }
        if off {
            report.push(single(q.step, ViolationKind::OffMap, q.agv_id));
        }
        if hit {
            report.push(single(q.step, ViolationKind::ObstacleHit, q.agv_id));
        }
    }

    /// Buckets every plausible motion by its start grid, tests neighbouring
    /// pairs, then tests the strays against everyone.
    fn check_collisions(&mut self, next: &[AgvState], report: &mut StepReport) {
        self.fill_buckets();
        for i in 0..self.segs.len() {
            if !self.stray[i] {
                self.test_neighbourhood(i, next, report);
            }
        }
        for k in 0..self.strays.len() {
            let s = self.strays[k] as usize;
            for j in 0..self.segs.len() {
                let counted_elsewhere = self.stray[j] && j <= s;
                if !counted_elsewhere {
                    self.test_pair(s, j, next, report);
                }
            }
        }
        self.clear_buckets();
    }

    fn fill_buckets(&mut self) {
        let n = self.segs.len();
        self.link.clear();
        self.link.resize(n, NONE_ID);
        self.stray.clear();
        self.strays.clear();
        for i in 0..n {
            let s = self.segs[i];
            let max_step = I64Vec2::splat(MAX_VELOCITY as i64);
            let fast = s.delta().abs().cmpgt(max_step).any();
            let grid = self.grid_of(s.from).filter(|_| !fast);
            self.stray.push(grid.is_none());
            match grid {
                Some(g) => {
                    self.link[i] = self.head[g];
                    self.head[g] = i as u32;
                }
                None => self.strays.push(i as u32),
            }
        }
    }

    /// Resets only the heads that were set: O(fleet), not O(map).
    fn clear_buckets(&mut self) {
        for i in 0..self.segs.len() {
            if !self.stray[i]
                && let Some(g) = self.grid_of(self.segs[i].from)
            {
                self.head[g] = NONE_ID;
            }
        }
    }

    /// Tests `i` against every higher-indexed bucketed AGV in the grids
    /// within [`NEIGHBOURHOOD`] of its start grid (each pair once).
    fn test_neighbourhood(&self, i: usize, next: &[AgvState], report: &mut StepReport) {
        let g = Self::grid_cell(self.segs[i].from);
        // A margin of c cells widens the reach by c cells (see NEIGHBOURHOOD).
        let reach = NEIGHBOURHOOD as i64 + (self.clearance + DIAMETER - 1) / DIAMETER;
        let r = I64Vec2::splat(reach);
        let lo = (g - r).max(I64Vec2::ZERO);
        let hi = (g + r).min(self.size - I64Vec2::ONE);
        for nr in lo.y..=hi.y {
            for nc in lo.x..=hi.x {
                let mut j = self.head[(nr * self.size.x + nc) as usize];
                while j != NONE_ID {
                    if j as usize > i {
                        self.test_pair(i, j as usize, next, report);
                    }
                    j = self.link[j as usize];
                }
            }
        }
    }

    fn test_pair(&self, i: usize, j: usize, next: &[AgvState], report: &mut StepReport) {
        if i == j {
            return;
        }
        let (si, sj) = (&self.segs[i], &self.segs[j]);
        let margin = DIAMETER + self.clearance;
        let kind = if come_closer_than(si, sj, DIAMETER) {
            ViolationKind::Collision
        } else if self.clearance > 0
            && come_closer_than(si, sj, margin)
            && !come_closer_than(&Seg::at_start(si), &Seg::at_start(sj), margin)
        {
            ViolationKind::Clearance
        } else {
            return;
        };
        let (a, b) = (i.min(j), i.max(j));
        report.push(Violation {
            step: next[a].step,
            kind,
            agv: next[a].agv_id,
            other: next[b].agv_id,
        });
    }
}

fn single(step: u64, kind: ViolationKind, agv: u32) -> Violation {
    Violation {
        step,
        kind,
        agv,
        other: NONE_ID,
    }
}

/// `a / b` rounded to the nearest integer, per component (b > 0).
fn round_div(a: I64Vec2, b: i64) -> I64Vec2 {
    (a * 2 + b).div_euclid(I64Vec2::splat(2 * b))
}

/// The per-AGV motion rules of the HR model.
fn check_kinematics(p: &AgvState, q: &AgvState, report: &mut StepReport) {
    let mut flag = |kind| report.push(single(q.step, kind, q.agv_id));
    if q.velocity > MAX_VELOCITY {
        flag(ViolationKind::OverSpeed);
    }
    if q.velocity.abs_diff(p.velocity) > 1 {
        flag(ViolationKind::Acceleration);
    }
    let at_rest_before = p.velocity == 0 && p.at_grid_center();
    if q.heading != p.heading && !at_rest_before {
        flag(ViolationKind::TurnWhileMoving);
    }
    if let Some(kind) = displacement_error(p, q) {
        flag(kind);
    }
    let stayed_put = p.velocity == 0 && p.x_cells == q.x_cells && p.y_cells == q.y_cells;
    if q.velocity == 0 && !q.at_grid_center() && !stayed_put {
        flag(ViolationKind::StopOffCenter);
    }
}

/// The displacement must be exactly `velocity` cells along the heading.
fn displacement_error(p: &AgvState, q: &AgvState) -> Option<ViolationKind> {
    let moved = cell(q) - cell(p);
    let Some(dir) = Dir::from_code(q.heading) else {
        let moved = moved != I64Vec2::ZERO || q.velocity != 0;
        return moved.then_some(ViolationKind::OffAxisMotion);
    };
    let (dr, dc) = dir.delta();
    let heading = I64Vec2::new(dc as i64, dr as i64);
    let along = moved.dot(heading);
    // Headings are axis-aligned: the swapped components are the cross axis.
    let across = moved.dot(heading.yx());
    if across != 0 {
        Some(ViolationKind::OffAxisMotion)
    } else if along != q.velocity as i64 {
        Some(ViolationKind::DisplacementMismatch)
    } else {
        None
    }
}

#[cfg(test)]
mod tests;
