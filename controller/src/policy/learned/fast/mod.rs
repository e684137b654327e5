//! Allocation-free forward pass of the Macro-RL-Routing network (paper,
//! "Macro-RL-Routing Layer"; real-time budget of "Inference Efficiency
//! Optimization"): the same weights as [`super::model::PolicyNet`], evaluated
//! over a batch with buffers sized at construction.
//!
//! The window W is binary and sparse, so its first layer adds the weight rows
//! of the non-zero inputs only. The dense layers use a small register-blocked
//! matrix product and the gates a polynomial exp, with AVX2+FMA kernels when
//! the CPU has them (checked once at construction, or refused with
//! [`Kernels::Portable`]). Both kernels give bitwise-identical outputs, hence
//! identical decisions on every CPU (see `kernels`).
//!
//! Files: `weights` reads the network's tensors into flat arrays; this
//! file holds the batched evaluator; `kernels` the numeric kernels.

mod kernels;
#[cfg(test)]
mod parity;
mod weights;

pub use weights::{Dims, FastError, FastWeights};

use super::model::MASK_LOGIT;
use crate::observe::{OBS_LEN, WINDOW_LEN};
use crate::policy::{ACTIONS, MacroAction};
use crate::workers::{Disjoint, Workers};
use kernels::{
    Mat, Nonzeros, axpy, cell_update, gemm_acc, relu_in_place, simd_available, sparse_rows,
};
use weights::HEAD_COLS;

/// Per-AGV LSTM state (h, c), indexed by fleet index.
#[derive(Debug, Clone)]
pub struct StateTable {
    hidden: usize,
    h: Vec<f32>,
    c: Vec<f32>,
}

impl StateTable {
    /// Zero states for `agents` AGVs.
    pub fn new(agents: usize, hidden: usize) -> StateTable {
        StateTable {
            hidden,
            h: vec![0.0; agents * hidden],
            c: vec![0.0; agents * hidden],
        }
    }
    /// Number of AGVs.
    pub fn agents(&self) -> usize {
        self.h.len() / self.hidden.max(1)
    }
    /// Zeroes the state of `agv` (ignored when out of range).
    pub fn reset(&mut self, agv: usize) {
        if agv < self.agents() {
            let r = agv * self.hidden..(agv + 1) * self.hidden;
            self.h[r.clone()].fill(0.0);
            self.c[r].fill(0.0);
        }
    }
    /// Zeroes every state.
    pub fn reset_all(&mut self) {
        self.h.fill(0.0);
        self.c.fill(0.0);
    }
    /// (h, c) of `agv`.
    pub fn get(&self, agv: usize) -> (&[f32], &[f32]) {
        let r = agv * self.hidden..(agv + 1) * self.hidden;
        (&self.h[r.clone()], &self.c[r])
    }
    /// Every h and every c, AGV-major.
    pub fn get_all(&self) -> (&[f32], &[f32]) {
        (&self.h, &self.c)
    }
    /// Mutable (h, c) of `agv`.
    pub fn get_mut(&mut self, agv: usize) -> (&mut [f32], &mut [f32]) {
        let r = agv * self.hidden..(agv + 1) * self.hidden;
        (&mut self.h[r.clone()], &mut self.c[r])
    }
}

/// Which numeric kernels a [`FastNet`] runs. Both give bitwise-identical
/// outputs; the choice only changes speed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kernels {
    /// AVX2+FMA when the CPU has them, else portable.
    #[default]
    Fastest,
    /// The portable kernels on every CPU.
    Portable,
}

/// Batched allocation-free evaluator.
#[derive(Debug, Clone)]
pub struct FastNet {
    w: FastWeights,
    max_batch: usize,
    simd: bool,
    enc1: Vec<f32>,
    x: Vec<f32>,
    gates: Vec<f32>,
    h: Vec<f32>,
    c: Vec<f32>,
    logits: Vec<f32>,
    value: Vec<f32>,
    head: Vec<f32>,
}

/// Why a batch was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum BatchError {
    /// More rows than the buffers hold.
    #[error("batch of {rows} rows exceeds the maximum {max}")]
    TooLarge {
        /// Rows asked for.
        rows: usize,
        /// Capacity.
        max: usize,
    },
    /// Slices whose lengths do not fit the row count.
    #[error("batch inputs have inconsistent lengths")]
    Lengths,
    /// An AGV index outside the state table.
    #[error("AGV index {0} is outside the state table")]
    Agent(u32),
}

impl FastNet {
    /// An evaluator for batches of at most `max_batch` rows, on the fastest
    /// kernels of this CPU.
    pub fn new(w: FastWeights, max_batch: usize) -> FastNet {
        FastNet::with_kernels(w, max_batch, Kernels::Fastest)
    }

    /// An evaluator for batches of at most `max_batch` rows on `kernels`.
    pub fn with_kernels(w: FastWeights, max_batch: usize, kernels: Kernels) -> FastNet {
        let d = w.dims;
        let b = max_batch.max(1);
        FastNet {
            w,
            max_batch: b,
            simd: kernels == Kernels::Fastest && simd_available(),
            enc1: vec![0.0; b * d.w_hidden],
            x: vec![0.0; b * d.xh()],
            gates: vec![0.0; b * d.gates()],
            h: vec![0.0; b * d.hidden],
            c: vec![0.0; b * d.hidden],
            logits: vec![0.0; b * ACTIONS],
            value: vec![0.0; b],
            head: vec![0.0; b * HEAD_COLS],
        }
    }

    /// Whether the AVX2+FMA kernels are in use.
    pub fn uses_simd(&self) -> bool {
        self.simd
    }

    /// The weights in use.
    pub fn weights(&self) -> &FastWeights {
        &self.w
    }
    /// Largest batch.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }
    /// LSTM hidden size.
    pub fn hidden(&self) -> usize {
        self.w.dims.hidden
    }

    /// One decision step for `agvs.len()` rows: observations `obs`
    /// (`OBS_LEN` each) and masks `valid`; the LSTM state is read from and
    /// (when `commit`) written back to `table` at each AGV's index. Results are
    /// read with [`FastNet::logits`] and [`FastNet::value`].
    pub fn forward(
        &mut self,
        obs: &[f32],
        valid: &[[bool; ACTIONS]],
        agvs: &[u32],
        table: &mut StateTable,
        commit: bool,
    ) -> Result<(), BatchError> {
        self.forward_on(None, obs, valid, agvs, table, commit)
    }

    /// [`FastNet::forward`] with the rows split over `workers` (identical
    /// outputs; see [`crate::workers`]).
    pub fn forward_on(
        &mut self,
        workers: Option<&Workers>,
        obs: &[f32],
        valid: &[[bool; ACTIONS]],
        agvs: &[u32],
        table: &mut StateTable,
        commit: bool,
    ) -> Result<(), BatchError> {
        self.check(agvs.len(), obs, valid)?;
        self.run_rows(workers, ObsRows::all(obs), valid, agvs, table, commit)
    }

    /// [`FastNet::forward_on`] for rows that are some of `obs`'s: row `j`
    /// of the batch reads observation `pick[j]` (no copy of the rows).
    #[allow(clippy::too_many_arguments)]
    pub fn forward_picked(
        &mut self,
        workers: Option<&Workers>,
        obs: &[f32],
        pick: &[u32],
        valid: &[[bool; ACTIONS]],
        agvs: &[u32],
        table: &mut StateTable,
        commit: bool,
    ) -> Result<(), BatchError> {
        let n = agvs.len();
        self.check_size(n)?;
        let held = obs.len() / OBS_LEN;
        if pick.len() != n || valid.len() != n || pick.iter().any(|&k| k as usize >= held) {
            return Err(BatchError::Lengths);
        }
        let rows = ObsRows {
            obs: &obs[..held * OBS_LEN],
            pick: Some(pick),
        };
        self.run_rows(workers, rows, valid, agvs, table, commit)
    }

    fn run_rows(
        &mut self,
        workers: Option<&Workers>,
        obs: ObsRows<'_>,
        valid: &[[bool; ACTIONS]],
        agvs: &[u32],
        table: &mut StateTable,
        commit: bool,
    ) -> Result<(), BatchError> {
        if let Some(&bad) = agvs.iter().find(|&&a| a as usize >= table.agents()) {
            return Err(BatchError::Agent(bad));
        }
        self.gather(agvs, table);
        self.core_on(workers, agvs.len(), obs, valid);
        if commit {
            self.scatter(agvs, table);
        }
        Ok(())
    }

    /// Like [`FastNet::forward`] but from explicit states `h0`, `c0`
    /// (`hidden` floats per row); the new states are read with
    /// [`FastNet::state`].
    pub fn forward_from(
        &mut self,
        obs: &[f32],
        valid: &[[bool; ACTIONS]],
        h0: &[f32],
        c0: &[f32],
    ) -> Result<(), BatchError> {
        let n = valid.len();
        self.check(n, obs, valid)?;
        let hd = self.hidden();
        if h0.len() != n * hd || c0.len() != n * hd {
            return Err(BatchError::Lengths);
        }
        self.put_states(h0.chunks_exact(hd).zip(c0.chunks_exact(hd)));
        self.core_on(None, n, ObsRows::all(obs), valid);
        Ok(())
    }

    fn check_size(&self, n: usize) -> Result<(), BatchError> {
        if n > self.max_batch {
            return Err(BatchError::TooLarge {
                rows: n,
                max: self.max_batch,
            });
        }
        Ok(())
    }

    fn check(&self, n: usize, obs: &[f32], valid: &[[bool; ACTIONS]]) -> Result<(), BatchError> {
        self.check_size(n)?;
        if obs.len() != n * OBS_LEN || valid.len() != n {
            return Err(BatchError::Lengths);
        }
        Ok(())
    }

    /// Masked logits of row `i` of the last batch.
    pub fn logits(&self, i: usize) -> &[f32] {
        &self.logits[i * ACTIONS..(i + 1) * ACTIONS]
    }
    /// Value of row `i` of the last batch.
    pub fn value(&self, i: usize) -> f32 {
        self.value[i]
    }
    /// New (h, c) of row `i` of the last batch.
    pub fn state(&self, i: usize) -> (&[f32], &[f32]) {
        let hd = self.hidden();
        (&self.h[i * hd..(i + 1) * hd], &self.c[i * hd..(i + 1) * hd])
    }

    fn gather(&mut self, agvs: &[u32], table: &StateTable) {
        self.put_states(agvs.iter().map(|&a| table.get(a as usize)));
    }

    /// The rows' LSTM states in: h straight into the h part of each row of
    /// the fused input [x, h] (where the gate product reads it), c into `c`.
    fn put_states<'a>(&mut self, states: impl Iterator<Item = (&'a [f32], &'a [f32])>) {
        let d = self.w.dims;
        let (hd, xd, ld) = (d.hidden, d.x(), d.xh());
        for ((xh, c), (h0, c0)) in self
            .x
            .chunks_exact_mut(ld)
            .zip(self.c.chunks_exact_mut(hd))
            .zip(states)
        {
            xh[xd..].copy_from_slice(h0);
            c.copy_from_slice(c0);
        }
    }

    fn scatter(&self, agvs: &[u32], table: &mut StateTable) {
        let hd = self.hidden();
        for (i, &a) in agvs.iter().enumerate() {
            let (h, c) = table.get_mut(a as usize);
            h.copy_from_slice(&self.h[i * hd..(i + 1) * hd]);
            c.copy_from_slice(&self.c[i * hd..(i + 1) * hd]);
        }
    }

    /// The network over rows `0..n`, split into chunks of [`CHUNK_ROWS`]
    /// over `workers` when there are enough rows. Every row's arithmetic is
    /// the same either way (rows never mix), so are its outputs.
    fn core_on(
        &mut self,
        workers: Option<&Workers>,
        n: usize,
        obs: ObsRows<'_>,
        valid: &[[bool; ACTIONS]],
    ) {
        let d = self.w.dims;
        let (w, simd) = (&self.w, self.simd);
        let workers = workers.filter(|w| w.helpers() > 0 && n >= 2 * CHUNK_ROWS);
        let Some(workers) = workers else {
            let rows = Rows {
                enc1: &mut self.enc1[..n * d.w_hidden],
                x: &mut self.x[..n * d.xh()],
                gates: &mut self.gates[..n * d.gates()],
                h: &mut self.h[..n * d.hidden],
                c: &mut self.c[..n * d.hidden],
                logits: &mut self.logits[..n * ACTIONS],
                value: &mut self.value[..n],
                head: &mut self.head[..n * HEAD_COLS],
            };
            core(w, simd, obs.range(0, n), &valid[..n], rows);
            return;
        };
        let parts = [
            (Disjoint::new(&mut self.enc1[..n * d.w_hidden]), d.w_hidden),
            (Disjoint::new(&mut self.x[..n * d.xh()]), d.xh()),
            (Disjoint::new(&mut self.gates[..n * d.gates()]), d.gates()),
            (Disjoint::new(&mut self.h[..n * d.hidden]), d.hidden),
            (Disjoint::new(&mut self.c[..n * d.hidden]), d.hidden),
            (Disjoint::new(&mut self.logits[..n * ACTIONS]), ACTIONS),
            (Disjoint::new(&mut self.value[..n]), 1),
            (Disjoint::new(&mut self.head[..n * HEAD_COLS]), HEAD_COLS),
        ];
        workers.run(n.div_ceil(CHUNK_ROWS), &|k| {
            // SAFETY: `run` calls each chunk index once.
            // Each buffer is cut once per chunk.
            let part = |i: usize| unsafe { parts[i].0.chunk(k, CHUNK_ROWS * parts[i].1).1 };
            let rows = Rows {
                enc1: part(0),
                x: part(1),
                gates: part(2),
                h: part(3),
                c: part(4),
                logits: part(5),
                value: part(6),
                head: part(7),
            };
            let lo = k * CHUNK_ROWS;
            let hi = (lo + CHUNK_ROWS).min(n);
            core(w, simd, obs.range(lo, hi), &valid[lo..hi], rows);
        });
    }
}

/// The observations of a run of batch rows: consecutive rows of `obs`, or
/// the rows `pick` names (checked to be in `obs` before any is read).
#[derive(Clone, Copy)]
struct ObsRows<'a> {
    obs: &'a [f32],
    pick: Option<&'a [u32]>,
}

impl<'a> ObsRows<'a> {
    fn all(obs: &'a [f32]) -> ObsRows<'a> {
        ObsRows { obs, pick: None }
    }

    /// Batch rows `lo..hi`.
    fn range(self, lo: usize, hi: usize) -> ObsRows<'a> {
        match self.pick {
            Some(p) => ObsRows {
                obs: self.obs,
                pick: Some(&p[lo..hi]),
            },
            None => ObsRows::all(&self.obs[lo * OBS_LEN..hi * OBS_LEN]),
        }
    }

    /// Observation of batch row `j` (of this run).
    #[inline(always)]
    fn row(&self, j: usize) -> &'a [f32] {
        let k = self.pick.map_or(j, |p| p[j] as usize);
        &self.obs[k * OBS_LEN..(k + 1) * OBS_LEN]
    }
}

/// Rows per chunk when the forward pass is split over workers.
pub const CHUNK_ROWS: usize = 32;

/// The evaluator's buffers for a run of rows (each `rows x width`).
struct Rows<'a> {
    enc1: &'a mut [f32],
    x: &'a mut [f32],
    gates: &'a mut [f32],
    h: &'a mut [f32],
    c: &'a mut [f32],
    logits: &'a mut [f32],
    value: &'a mut [f32],
    head: &'a mut [f32],
}

fn core(w: &FastWeights, simd: bool, obs: ObsRows<'_>, valid: &[[bool; ACTIONS]], b: Rows<'_>) {
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: the CPU supports AVX2 and FMA (checked by `simd_available`).
        unsafe { core_avx2(w, obs, valid, b) };
        return;
    }
    core_body(w, simd, obs, valid, b);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn core_avx2(w: &FastWeights, obs: ObsRows<'_>, valid: &[[bool; ACTIONS]], b: Rows<'_>) {
    core_body(w, true, obs, valid, b);
}

#[inline(always)]
fn core_body(
    w: &FastWeights,
    simd: bool,
    obs: ObsRows<'_>,
    valid: &[[bool; ACTIONS]],
    b: Rows<'_>,
) {
    let n = valid.len();
    encode_window(w, simd, n, obs, b.enc1);
    encode_rest(w, simd, n, obs, b.enc1, b.x);
    lstm(w, simd, n, b.x, b.gates, b.h, b.c);
    heads(w, simd, n, valid, b.h, b.head, b.logits, b.value);
}

/// enc1 = relu(b1 + sum over non-zero inputs of x_i w1[i]).
#[inline(always)]
fn encode_window(w: &FastWeights, simd: bool, n: usize, obs: ObsRows<'_>, enc1: &mut [f32]) {
    let wh = w.dims.w_hidden;
    let mut nz = Nonzeros::<WINDOW_LEN>::new();
    for (j, out) in enc1.chunks_exact_mut(wh).take(n).enumerate() {
        let row = obs.row(j);
        nz.read(simd, &row[..WINDOW_LEN]);
        sparse_rows(simd, &nz, &w.w1, &w.b1, out);
        relu_in_place(out);
    }
}

/// x = [relu(enc1 w2 + b2), relu(u u1 + bu)], in rows of the LSTM's fused
/// input [x, h] (h is put there by [`FastNet::put_states`]).
#[inline(always)]
fn encode_rest(
    w: &FastWeights,
    simd: bool,
    n: usize,
    obs: ObsRows<'_>,
    enc1: &[f32],
    xs: &mut [f32],
) {
    let d = w.dims;
    let (xd, ld) = (d.x(), d.xh());
    for (j, x) in xs.chunks_exact_mut(ld).take(n).enumerate() {
        let row = obs.row(j);
        x[..d.w_out].copy_from_slice(&w.b2);
        let ue = &mut x[d.w_out..xd];
        ue.copy_from_slice(&w.bu);
        for (wrow, &v) in w.u1.chunks_exact(d.u_out).zip(&row[WINDOW_LEN..]) {
            axpy(v, wrow, ue);
        }
        relu_in_place(ue);
    }
    gemm_acc(
        simd,
        Mat::new(enc1, n, d.w_hidden, d.w_hidden),
        &w.w2,
        d.w_out,
        xs,
        ld,
    );
    for x in xs.chunks_exact_mut(ld).take(n) {
        relu_in_place(&mut x[..d.w_out]);
    }
}

/// gates = bx + [x, h] [wx; wh], one fused product (h is already in each
/// row, put there by [`FastNet::put_states`]); then the cell update, the
/// new h and c into `h` and `c`.
#[inline(always)]
fn lstm(
    w: &FastWeights,
    simd: bool,
    n: usize,
    xh: &mut [f32],
    gates: &mut [f32],
    h: &mut [f32],
    c: &mut [f32],
) {
    let d = w.dims;
    let (g, hd, ld) = (d.gates(), d.hidden, d.xh());
    for row in gates.chunks_exact_mut(g).take(n) {
        row.copy_from_slice(&w.bx);
    }
    gemm_acc(simd, Mat::new(xh, n, ld, ld), &w.wxh, g, gates, g);
    for ((gr, h), c) in gates
        .chunks_exact(g)
        .zip(h.chunks_exact_mut(hd))
        .zip(c.chunks_exact_mut(hd))
        .take(n)
    {
        cell_update(gr, h, c);
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn heads(
    w: &FastWeights,
    simd: bool,
    n: usize,
    valid: &[[bool; ACTIONS]],
    h: &[f32],
    head: &mut [f32],
    logits: &mut [f32],
    value: &mut [f32],
) {
    let hd = w.dims.hidden;
    head[..n * HEAD_COLS].fill(0.0);
    gemm_acc(
        simd,
        Mat::new(h, n, hd, hd),
        &w.whead,
        HEAD_COLS,
        head,
        HEAD_COLS,
    );
    for (((hrow, out), v), ok) in head
        .chunks_exact(HEAD_COLS)
        .zip(logits.chunks_exact_mut(ACTIONS))
        .zip(value.iter_mut())
        .zip(valid)
        .take(n)
    {
        for (((l, &x), &b), &ok) in out.iter_mut().zip(hrow).zip(&w.bp).zip(ok) {
            *l = if ok { x + b } else { MASK_LOGIT };
        }
        *v = hrow[ACTIONS] + w.bv[0];
    }
}

/// The valid action with the largest logit (the first on ties, and the first
/// valid one when logits are NaN); `Stay` when nothing is valid.
pub fn masked_argmax(logits: &[f32], valid: &[bool; ACTIONS]) -> MacroAction {
    let mut best: Option<(usize, f32)> = None;
    for (a, (&l, &ok)) in logits.iter().zip(valid.iter()).enumerate() {
        if ok && best.is_none_or(|(_, b)| l > b) {
            best = Some((a, l));
        }
    }
    best.map_or(MacroAction::Stay, |(a, _)| MacroAction::from_index(a))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::learned::{DEFAULT_WEIGHTS, net_from_bytes};
    use burn::tensor::Device;
    use rand::seq::SliceRandom;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn picked_rows_give_what_their_copies_give() {
        let net = net_from_bytes(DEFAULT_WEIGHTS, &Device::flex()).unwrap();
        let w = FastWeights::from_net(&net).unwrap();
        let (held, n) = (150, 100);
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let obs: Vec<f32> = (0..held * OBS_LEN)
            .map(|k| match k % OBS_LEN {
                k if k < WINDOW_LEN => f32::from(rng.random_bool(0.2)),
                _ => rng.random_range(-1.0..1.0),
            })
            .collect();
        let mut pick: Vec<u32> = (0..held as u32).collect();
        pick.shuffle(&mut rng);
        pick.truncate(n);
        let copied: Vec<f32> = pick
            .iter()
            .flat_map(|&k| obs[k as usize * OBS_LEN..(k as usize + 1) * OBS_LEN].to_vec())
            .collect();
        let valid = vec![[true; ACTIONS]; n];
        let agvs: Vec<u32> = (0..n as u32).rev().collect();
        // Enough rows for chunks over a helper, and on one thread.
        let workers = Workers::new(1).unwrap();
        for on in [None, Some(&workers)] {
            let (mut a, mut b) = (FastNet::new(w.clone(), n), FastNet::new(w.clone(), n));
            let hd = a.hidden();
            let (mut ta, mut tb) = (StateTable::new(n, hd), StateTable::new(n, hd));
            for _ in 0..3 {
                a.forward_on(on, &copied, &valid, &agvs, &mut ta, true)
                    .unwrap();
                b.forward_picked(on, &obs, &pick, &valid, &agvs, &mut tb, true)
                    .unwrap();
                for i in 0..n {
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(a.logits(i)), bits(b.logits(i)), "row {i}");
                    assert_eq!(bits(a.state(i).0), bits(b.state(i).0), "row {i}");
                }
            }
        }
        let mut far = pick.clone();
        far[7] = held as u32;
        let mut net = FastNet::new(w, n);
        let mut table = StateTable::new(n, net.hidden());
        assert_eq!(
            net.forward_picked(None, &obs, &far, &valid, &agvs, &mut table, true),
            Err(BatchError::Lengths),
            "a pick past the observations is refused"
        );
    }
}
