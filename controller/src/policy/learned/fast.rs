//! Allocation-free forward pass of the Macro-RL-Routing network (paper,
//! "Macro-RL-Routing Layer"; real-time budget of "Inference Efficiency
//! Optimization"): the same weights as [`super::model::PolicyNet`], evaluated
//! over a batch with buffers sized at construction.
//!
//! The window W is binary and sparse, so its first layer adds the weight rows
//! of the non-zero inputs only. The dense layers use a small register-blocked
//! matrix product and the gates a polynomial exp, with AVX2+FMA kernels when
//! the CPU has them (checked once at construction).

use super::model::{MASK_LOGIT, PolicyNet};
use crate::observe::{GUIDANCE_LEN, OBS_LEN, WINDOW_LEN};
use crate::policy::{ACTIONS, MacroAction};

/// Why weights cannot be turned into a [`FastNet`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FastError {
    /// A tensor could not be read as f32.
    #[error("tensor {0} is not readable as f32")]
    Read(&'static str),
    /// A tensor has an unexpected shape.
    #[error("tensor {name} has {got} values, expected {want}")]
    Shape {
        /// Tensor name.
        name: &'static str,
        /// Values found.
        got: usize,
        /// Values expected.
        want: usize,
    },
}

/// Layer sizes, read from the weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    /// Window encoder hidden width.
    pub w_hidden: usize,
    /// Window encoder output width.
    pub w_out: usize,
    /// Guidance encoder output width.
    pub u_out: usize,
    /// LSTM hidden size.
    pub hidden: usize,
}

impl Dims {
    fn x(&self) -> usize {
        self.w_out + self.u_out
    }
    fn gates(&self) -> usize {
        4 * self.hidden
    }
}

/// The network's weights as flat row-major `[d_in][d_out]` arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct FastWeights {
    dims: Dims,
    w1: Vec<f32>,
    b1: Vec<f32>,
    w2: Vec<f32>,
    b2: Vec<f32>,
    u1: Vec<f32>,
    bu: Vec<f32>,
    wx: Vec<f32>,
    bx: Vec<f32>,
    wh: Vec<f32>,
    bp: Vec<f32>,
    bv: Vec<f32>,
    /// Both heads side by side, `[hidden][HEAD_COLS]`: logits, value, zeros.
    whead: Vec<f32>,
}

/// Columns of the combined head matrix (logits, value, padding to a tile).
const HEAD_COLS: usize = 16;

fn head_matrix(wp: &[f32], wv: &[f32], hidden: usize) -> Vec<f32> {
    let mut m = vec![0.0; hidden * HEAD_COLS];
    for k in 0..hidden {
        m[k * HEAD_COLS..k * HEAD_COLS + ACTIONS]
            .copy_from_slice(&wp[k * ACTIONS..(k + 1) * ACTIONS]);
        m[k * HEAD_COLS + ACTIONS] = wv[k];
    }
    m
}

fn read_linear(
    lin: &burn::nn::Linear,
    name: &'static str,
    d_in: usize,
    d_out: usize,
) -> Result<(Vec<f32>, Vec<f32>), FastError> {
    let w = lin
        .weight
        .val()
        .into_data()
        .try_into_vec::<f32>()
        .map_err(|_| FastError::Read(name))?;
    check_len(name, w.len(), d_in * d_out)?;
    let b = match &lin.bias {
        Some(b) => b
            .val()
            .into_data()
            .try_into_vec::<f32>()
            .map_err(|_| FastError::Read(name))?,
        None => vec![0.0; d_out],
    };
    check_len(name, b.len(), d_out)?;
    Ok((w, b))
}

fn check_len(name: &'static str, got: usize, want: usize) -> Result<(), FastError> {
    if got == want {
        Ok(())
    } else {
        Err(FastError::Shape { name, got, want })
    }
}

impl FastWeights {
    /// Copies the weights out of a burn network.
    pub fn from_net(net: &PolicyNet) -> Result<FastWeights, FastError> {
        let [_, w_hidden] = net.w1.weight.dims();
        let [_, w_out] = net.w2.weight.dims();
        let [_, u_out] = net.u1.weight.dims();
        let hidden = net.hidden();
        let dims = Dims {
            w_hidden,
            w_out,
            u_out,
            hidden,
        };
        let (w1, b1) = read_linear(&net.w1, "w1", WINDOW_LEN, w_hidden)?;
        let (w2, b2) = read_linear(&net.w2, "w2", w_hidden, w_out)?;
        let (u1, bu) = read_linear(&net.u1, "u1", GUIDANCE_LEN, u_out)?;
        let (wx, bx) = read_linear(&net.lstm_x, "lstm_x", dims.x(), dims.gates())?;
        let (wh, _) = read_linear(&net.lstm_h, "lstm_h", hidden, dims.gates())?;
        let (wp, bp) = read_linear(&net.pi, "pi", hidden, ACTIONS)?;
        let (wv, bv) = read_linear(&net.v, "v", hidden, 1)?;
        let whead = head_matrix(&wp, &wv, hidden);
        Ok(FastWeights {
            whead,
            dims,
            w1,
            b1,
            w2,
            b2,
            u1,
            bu,
            wx,
            bx,
            wh,
            bp,
            bv,
        })
    }

    /// Layer sizes.
    pub fn dims(&self) -> Dims {
        self.dims
    }
}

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
    /// An evaluator for batches of at most `max_batch` rows.
    pub fn new(w: FastWeights, max_batch: usize) -> FastNet {
        let d = w.dims;
        let b = max_batch.max(1);
        FastNet {
            w,
            max_batch: b,
            simd: simd_available(),
            enc1: vec![0.0; b * d.w_hidden],
            x: vec![0.0; b * d.x()],
            gates: vec![0.0; b * d.gates()],
            h: vec![0.0; b * d.hidden],
            c: vec![0.0; b * d.hidden],
            logits: vec![0.0; b * ACTIONS],
            value: vec![0.0; b],
            head: vec![0.0; b * HEAD_COLS],
        }
    }

    /// Uses the portable kernels even when the CPU has AVX2 (for tests).
    pub fn force_portable(&mut self) {
        self.simd = false;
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
        let n = agvs.len();
        self.check(n, obs, valid)?;
        if let Some(&bad) = agvs.iter().find(|&&a| a as usize >= table.agents()) {
            return Err(BatchError::Agent(bad));
        }
        self.gather(agvs, table);
        self.core(n, obs, valid);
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
        self.h[..n * hd].copy_from_slice(h0);
        self.c[..n * hd].copy_from_slice(c0);
        self.core(n, obs, valid);
        Ok(())
    }

    fn check(&self, n: usize, obs: &[f32], valid: &[[bool; ACTIONS]]) -> Result<(), BatchError> {
        if n > self.max_batch {
            return Err(BatchError::TooLarge {
                rows: n,
                max: self.max_batch,
            });
        }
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
        let hd = self.hidden();
        for (i, &a) in agvs.iter().enumerate() {
            let (h, c) = table.get(a as usize);
            self.h[i * hd..(i + 1) * hd].copy_from_slice(h);
            self.c[i * hd..(i + 1) * hd].copy_from_slice(c);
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

    fn core(&mut self, n: usize, obs: &[f32], valid: &[[bool; ACTIONS]]) {
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: the CPU supports AVX2 and FMA (checked by `simd_available`).
            unsafe { self.core_avx2(n, obs, valid) };
            return;
        }
        self.core_body(n, obs, valid);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn core_avx2(&mut self, n: usize, obs: &[f32], valid: &[[bool; ACTIONS]]) {
        self.core_body(n, obs, valid);
    }

    #[inline(always)]
    fn core_body(&mut self, n: usize, obs: &[f32], valid: &[[bool; ACTIONS]]) {
        self.encode_window(n, obs);
        self.encode_rest(n, obs);
        self.lstm(n);
        self.heads(n, valid);
    }

    /// enc1 = relu(b1 + sum over non-zero inputs of x_i w1[i]).
    #[inline(always)]
    fn encode_window(&mut self, n: usize, obs: &[f32]) {
        let wh = self.w.dims.w_hidden;
        let mut nz = [(0u16, 0.0f32); WINDOW_LEN];
        for (row, out) in obs
            .chunks_exact(OBS_LEN)
            .zip(self.enc1.chunks_exact_mut(wh))
            .take(n)
        {
            let count = nonzeros(self.simd, &row[..WINDOW_LEN], &mut nz);
            sparse_rows(self.simd, &nz[..count], &self.w.w1, &self.w.b1, out);
            relu_in_place(out);
        }
    }

    /// x = [relu(enc1 w2 + b2), relu(u u1 + bu)].
    #[inline(always)]
    fn encode_rest(&mut self, n: usize, obs: &[f32]) {
        let d = self.w.dims;
        let xd = d.x();
        for (row, x) in obs
            .chunks_exact(OBS_LEN)
            .zip(self.x.chunks_exact_mut(xd))
            .take(n)
        {
            x[..d.w_out].copy_from_slice(&self.w.b2);
            let ue = &mut x[d.w_out..];
            ue.copy_from_slice(&self.w.bu);
            for (wrow, &v) in self.w.u1.chunks_exact(d.u_out).zip(&row[WINDOW_LEN..]) {
                axpy(v, wrow, ue);
            }
            relu_in_place(ue);
        }
        gemm_acc(
            self.simd,
            Mat::new(&self.enc1, n, d.w_hidden, d.w_hidden),
            &self.w.w2,
            d.w_out,
            &mut self.x,
            xd,
        );
        for x in self.x.chunks_exact_mut(xd).take(n) {
            relu_in_place(&mut x[..d.w_out]);
        }
    }

    /// gates = x wx + bx + h wh; then the cell update in place.
    #[inline(always)]
    fn lstm(&mut self, n: usize) {
        let d = self.w.dims;
        let (g, hd) = (d.gates(), d.hidden);
        for row in self.gates.chunks_exact_mut(g).take(n) {
            row.copy_from_slice(&self.w.bx);
        }
        gemm_acc(
            self.simd,
            Mat::new(&self.x, n, d.x(), d.x()),
            &self.w.wx,
            g,
            &mut self.gates,
            g,
        );
        gemm_acc(
            self.simd,
            Mat::new(&self.h, n, hd, hd),
            &self.w.wh,
            g,
            &mut self.gates,
            g,
        );
        for ((gr, h), c) in self
            .gates
            .chunks_exact(g)
            .zip(self.h.chunks_exact_mut(hd))
            .zip(self.c.chunks_exact_mut(hd))
            .take(n)
        {
            cell_update(gr, h, c);
        }
    }

    #[inline(always)]
    fn heads(&mut self, n: usize, valid: &[[bool; ACTIONS]]) {
        let hd = self.hidden();
        self.head[..n * HEAD_COLS].fill(0.0);
        gemm_acc(
            self.simd,
            Mat::new(&self.h, n, hd, hd),
            &self.w.whead,
            HEAD_COLS,
            &mut self.head,
            HEAD_COLS,
        );
        for (((hrow, out), v), ok) in self
            .head
            .chunks_exact(HEAD_COLS)
            .zip(self.logits.chunks_exact_mut(ACTIONS))
            .zip(self.value.iter_mut())
            .zip(valid)
            .take(n)
        {
            for (((l, &x), &b), &ok) in out.iter_mut().zip(hrow).zip(&self.w.bp).zip(ok) {
                *l = if ok { x + b } else { MASK_LOGIT };
            }
            *v = hrow[ACTIONS] + self.w.bv[0];
        }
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

/// exp(x) by range reduction and a degree-6 polynomial (relative error
/// about 2e-7), branch free so that it vectorises.
#[inline(always)]
fn exp_approx(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let x = x.clamp(-87.0, 88.0);
    let k = (x * LOG2E + 0.5).floor();
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let bits = ((k as i32).wrapping_add(127) as u32).wrapping_shl(23);
    p * f32::from_bits(bits)
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp_approx(-x))
}

#[inline(always)]
fn tanh(x: f32) -> f32 {
    2.0 / (1.0 + exp_approx(-2.0 * x)) - 1.0
}

/// LSTM cell update from gate pre-activations (i, f, g, o) in place.
#[inline(always)]
fn cell_update(gates: &[f32], h: &mut [f32], c: &mut [f32]) {
    let hd = h.len();
    let (gi, rest) = gates.split_at(hd);
    let (gf, rest) = rest.split_at(hd);
    let (gg, go) = rest.split_at(hd);
    for (((((h, c), &i), &f), &g), &o) in h
        .iter_mut()
        .zip(c.iter_mut())
        .zip(gi)
        .zip(gf)
        .zip(gg)
        .zip(go)
    {
        *c = sigmoid(f) * *c + sigmoid(i) * tanh(g);
        *h = sigmoid(o) * tanh(*c);
    }
}

#[inline(always)]
fn relu_in_place(v: &mut [f32]) {
    for x in v {
        *x = x.max(0.0);
    }
}

#[inline(always)]
fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Writes the (index, value) pairs of the non-zero (or NaN) entries of `row`
/// into `out` (at least as long as `row`) and returns their number.
#[inline(always)]
fn nonzeros(simd: bool, row: &[f32], out: &mut [(u16, f32)]) -> usize {
    if out.len() < row.len() {
        return 0;
    }
    let mut count = 0;
    let mut start = 0;
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: AVX2 present; `out` holds `row.len()` pairs (checked).
        (count, start) = unsafe { kernels::nonzeros(row, out) };
    }
    let _ = simd;
    for (i, &v) in row.iter().enumerate().skip(start) {
        if v != 0.0 {
            out[count] = (i as u16, v);
            count += 1;
        }
    }
    count
}

/// out = bias + sum over `nz` of v * w[i] (rows of width `out.len()`).
#[inline(always)]
fn sparse_rows(simd: bool, nz: &[(u16, f32)], w: &[f32], bias: &[f32], out: &mut [f32]) {
    let width = out.len();
    out.copy_from_slice(bias);
    #[cfg(target_arch = "x86_64")]
    if simd
        && width.is_multiple_of(64)
        && nz.iter().all(|&(i, _)| (i as usize + 1) * width <= w.len())
    {
        for j in (0..width).step_by(64) {
            // SAFETY: AVX2/FMA present; every row slice is in bounds (checked).
            unsafe { kernels::sparse_tile(nz, w, width, j, out) };
        }
        return;
    }
    let _ = simd;
    for &(i, v) in nz {
        let i = i as usize;
        if let Some(row) = w.get(i * width..(i + 1) * width) {
            axpy(v, row, out);
        }
    }
}

/// A row-major matrix view: `rows` x `cols`, row stride `ld`.
#[derive(Clone, Copy)]
struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    ld: usize,
}

impl<'a> Mat<'a> {
    fn new(data: &'a [f32], rows: usize, cols: usize, ld: usize) -> Mat<'a> {
        Mat {
            data,
            rows,
            cols,
            ld,
        }
    }
    fn fits(&self) -> bool {
        self.rows == 0 || (self.rows - 1) * self.ld + self.cols <= self.data.len()
    }
}

/// C[..a.rows, ..n] += A B with B row-major `a.cols` x `n` and C row stride
/// `ldc`. Does nothing when the shapes do not fit the slices.
#[inline(always)]
fn gemm_acc(simd: bool, a: Mat<'_>, b: &[f32], n: usize, c: &mut [f32], ldc: usize) {
    let c_fits = a.rows == 0 || (a.rows - 1) * ldc + n <= c.len();
    if !(a.fits() && a.cols * n <= b.len() && c_fits && n <= ldc) {
        debug_assert!(false, "gemm shapes");
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: AVX2/FMA present; shapes checked above.
        unsafe { kernels::gemm(a, b, n, c, ldc) };
        return;
    }
    let _ = simd;
    gemm_scalar(a, b, n, c, ldc);
}

fn gemm_scalar(a: Mat<'_>, b: &[f32], n: usize, c: &mut [f32], ldc: usize) {
    for i in 0..a.rows {
        let arow = &a.data[i * a.ld..i * a.ld + a.cols];
        let crow = &mut c[i * ldc..i * ldc + n];
        for (brow, &av) in b.chunks_exact(n).zip(arow) {
            axpy(av, brow, crow);
        }
    }
}

/// AVX2 + FMA kernels. Callers check shapes and CPU features.
#[cfg(target_arch = "x86_64")]
mod kernels {
    use super::Mat;
    use std::arch::x86_64::*;

    /// Non-zero pairs of the first `8 * (row.len() / 8)` entries: returns their
    /// number and the first entry not examined.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn nonzeros(row: &[f32], out: &mut [(u16, f32)]) -> (usize, usize) {
        let mut count = 0;
        let blocks = row.len() / 8;
        // SAFETY: loads stay within `row`; at most row.len() pairs are
        // written and `out` holds that many (checked by the caller).
        unsafe {
            let zero = _mm256_setzero_ps();
            for b in 0..blocks {
                let v = _mm256_loadu_ps(row.as_ptr().add(8 * b));
                let mut bits = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(v, zero)) as u32;
                while bits != 0 {
                    let i = 8 * b + bits.trailing_zeros() as usize;
                    *out.get_unchecked_mut(count) = (i as u16, *row.get_unchecked(i));
                    count += 1;
                    bits &= bits - 1;
                }
            }
        }
        (count, 8 * blocks)
    }

    /// out[j..j + 64] += sum over `nz` of v * w[i * width + j..][..64].
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn sparse_tile(
        nz: &[(u16, f32)],
        w: &[f32],
        width: usize,
        j: usize,
        out: &mut [f32],
    ) {
        // SAFETY (whole body): the caller checked (i + 1) * width <= w.len()
        // for every i in nz, j + 64 <= width = out.len().
        unsafe {
            let op = out.as_mut_ptr().add(j);
            let mut acc = [_mm256_setzero_ps(); 8];
            for (q, a) in acc.iter_mut().enumerate() {
                *a = _mm256_loadu_ps(op.add(8 * q));
            }
            for &(i, v) in nz {
                let wp = w.as_ptr().add(i as usize * width + j);
                let vv = _mm256_set1_ps(v);
                for (q, a) in acc.iter_mut().enumerate() {
                    *a = _mm256_fmadd_ps(vv, _mm256_loadu_ps(wp.add(8 * q)), *a);
                }
            }
            for (q, a) in acc.iter().enumerate() {
                _mm256_storeu_ps(op.add(8 * q), *a);
            }
        }
    }

    /// C += A B in 4 x 16 register tiles (see `super::gemm_acc`).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm(a: Mat<'_>, b: &[f32], n: usize, c: &mut [f32], ldc: usize) {
        let mut i = 0;
        while i + 4 <= a.rows {
            // SAFETY: shapes checked by the caller.
            unsafe { rows::<4>(a, i, b, n, c, ldc) };
            i += 4;
        }
        while i < a.rows {
            // SAFETY: as above.
            unsafe { rows::<1>(a, i, b, n, c, ldc) };
            i += 1;
        }
    }

    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn rows<const R: usize>(
        a: Mat<'_>,
        i: usize,
        b: &[f32],
        n: usize,
        c: &mut [f32],
        ldc: usize,
    ) {
        let k = a.cols;
        // SAFETY (whole body): rows i..i + R of A (k values each, stride ld),
        // k rows of B (n values each) and rows i..i + R of C (n values each,
        // stride ldc) are in bounds, as the caller checked.
        unsafe {
            let ap = a.data.as_ptr().add(i * a.ld);
            let bp = b.as_ptr();
            let cp = c.as_mut_ptr().add(i * ldc);
            let mut j = 0;
            while j + 16 <= n {
                let mut acc = [[_mm256_setzero_ps(); 2]; R];
                for p in 0..k {
                    let b0 = _mm256_loadu_ps(bp.add(p * n + j));
                    let b1 = _mm256_loadu_ps(bp.add(p * n + j + 8));
                    for (r, ar) in acc.iter_mut().enumerate() {
                        let av = _mm256_set1_ps(*ap.add(r * a.ld + p));
                        ar[0] = _mm256_fmadd_ps(av, b0, ar[0]);
                        ar[1] = _mm256_fmadd_ps(av, b1, ar[1]);
                    }
                }
                for (r, ar) in acc.iter().enumerate() {
                    let cr = cp.add(r * ldc + j);
                    _mm256_storeu_ps(cr, _mm256_add_ps(_mm256_loadu_ps(cr), ar[0]));
                    _mm256_storeu_ps(cr.add(8), _mm256_add_ps(_mm256_loadu_ps(cr.add(8)), ar[1]));
                }
                j += 16;
            }
            for r in 0..R {
                for jj in j..n {
                    let mut s = 0.0;
                    for p in 0..k {
                        s += *ap.add(r * a.ld + p) * *bp.add(p * n + jj);
                    }
                    *cp.add(r * ldc + jj) += s;
                }
            }
        }
    }
}
