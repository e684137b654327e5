//! Numeric kernels of the forward pass (paper, "Inference Efficiency
//! Optimization": decisions within the HR-step): the gates' polynomial exp,
//! the sparse first layer, a register-blocked matrix product, each portable
//! and, on x86_64, as AVX2+FMA kernels chosen once at construction.
//!
//! Both kernels give bitwise-identical outputs, so a fleet replayed on another
//! CPU takes the same decisions. Each output element is one fixed sequence of
//! IEEE operations that both follow:
//! - a product element (dense or sparse) starts from what is already in C
//!   (the bias, or a previous product) and adds the terms a[p] b[p] in
//!   increasing p, each by one fused multiply-add (one rounding). The AVX2
//!   tiles split the work over rows and columns only, never over p; the
//!   portable loops do the same element by element with [`fma`].
//! - everything else (exp, gates, ReLU, guidance encoder, head biases) is one
//!   shared source of plain multiplies and adds. Rust never fuses or reorders
//!   float operations, so vectorising it changes no bit.
//!
//! Why FMA rather than none: without it the AVX2 product needs a multiply and
//! an add per term, half the arithmetic throughput on the hot path. The
//! portable path stays exact on CPUs without FMA: [`fma`] is `f32::mul_add`
//! where the target has the instruction (aarch64, x86_64 built with `fma`)
//! and otherwise an exact emulation in f64 with round-to-odd (Boldo and
//! Melquiond), with no libm call. That emulation is the price: on x86_64
//! without FMA the portable step is about 8x slower than with plain
//! multiply-adds (181 against 23 us per row), still within the HR-step for
//! fleets of a hundred or so; CPUs with AVX2+FMA or aarch64 do not pay it.

/// a * b + c rounded once, as the FMA instruction does.
#[inline(always)]
pub(super) fn fma(a: f32, b: f32, c: f32) -> f32 {
    #[cfg(any(target_arch = "aarch64", target_feature = "fma"))]
    {
        a.mul_add(b, c)
    }
    #[cfg(not(any(target_arch = "aarch64", target_feature = "fma")))]
    {
        fma_round_to_odd(a, b, c)
    }
}

/// Exact f32 fused multiply-add without the instruction: the product of two
/// f32 is exact in f64 (24 + 24 bits of 53); the sum is rounded to odd in f64
/// (truncated, last bit set when inexact), and rounding that to f32 equals
/// rounding the exact sum once, since 53 >= 24 + 2 (Boldo and Melquiond,
/// "Emulation of FMA and correctly rounded sums", 2008).
#[inline(always)]
pub(super) fn fma_round_to_odd(a: f32, b: f32, c: f32) -> f32 {
    let p = f64::from(a) * f64::from(b);
    let c = f64::from(c);
    let s = p + c;
    // TwoSum: s + err == p + c exactly.
    let t = s - p;
    let err = (p - (s - t)) + (c - t);
    let inexact = err != 0.0 && s.is_finite();
    // s rounded away from zero: the truncation is its neighbour one bit
    // pattern closer to zero (same sign; s is not zero, so no wrap, and
    // wrapping arithmetic keeps the loop free of overflow checks, hence
    // vectorised).
    let away = inexact && ((err < 0.0) != (s < 0.0));
    let odd = s.to_bits().wrapping_sub(u64::from(away)) | u64::from(inexact);
    f64::from_bits(odd) as f32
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
    p * two_to_the(k)
}

/// 2^k for an integer k in -126..=127 (exp's range after the clamp), from
/// k's bits: adding 1.5 * 2^23 puts k in the low mantissa bits, exactly.
/// Plain float and integer lanes, so it vectorises; a saturating
/// `k as i32` did not and cost a scalar conversion per element.
#[inline(always)]
fn two_to_the(k: f32) -> f32 {
    const SHIFTER: f32 = 12_582_912.0;
    let ki = (k + SHIFTER).to_bits().wrapping_sub(SHIFTER.to_bits());
    f32::from_bits(ki.wrapping_add(127).wrapping_shl(23))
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
pub(super) fn cell_update(gates: &[f32], h: &mut [f32], c: &mut [f32]) {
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

/// max(x, 0) by a comparison: +0 for -0 and NaN on every CPU (`f32::max`
/// leaves the sign of a zero unspecified).
#[inline(always)]
pub(super) fn relu_in_place(v: &mut [f32]) {
    for x in v {
        *x = if *x > 0.0 { *x } else { 0.0 };
    }
}

/// y += a x, a multiply and an add per element (the guidance encoder).
#[inline(always)]
pub(super) fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// y = fma(a, x, y) per element: one term of a product (see the header).
#[inline(always)]
fn axpy_fused(a: f32, x: &[f32], y: &mut [f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = fma(a, x, *y);
    }
}

pub(super) fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The non-zero (or NaN) entries of a row, in increasing index: the input
/// of the sparse first layer.
pub(super) struct Nonzeros<const N: usize> {
    idx: [u32; N],
    val: [f32; N],
    count: usize,
}

impl<const N: usize> Nonzeros<N> {
    pub(super) fn new() -> Nonzeros<N> {
        Nonzeros {
            idx: [0; N],
            val: [0.0; N],
            count: 0,
        }
    }

    /// Takes the non-zero entries of `row` (at most `N` long; longer rows
    /// keep none).
    #[inline(always)]
    pub(super) fn read(&mut self, simd: bool, row: &[f32]) {
        self.count = 0;
        if row.len() > N {
            return;
        }
        let mut start = 0;
        #[cfg(target_arch = "x86_64")]
        if simd {
            // SAFETY: AVX2 present; both arrays hold N >= row.len() entries.
            (self.count, start) = unsafe { avx2::nonzeros(row, &mut self.idx, &mut self.val) };
        }
        let _ = simd;
        for (i, &v) in row.iter().enumerate().skip(start) {
            if v != 0.0 {
                self.idx[self.count] = i as u32;
                self.val[self.count] = v;
                self.count += 1;
            }
        }
    }

    fn idx(&self) -> &[u32] {
        &self.idx[..self.count]
    }

    fn val(&self) -> &[f32] {
        &self.val[..self.count]
    }
}

/// out = bias + sum over `nz` of v * w[i] (rows of width `out.len()`), one
/// FMA per term in increasing i.
#[inline(always)]
pub(super) fn sparse_rows<const N: usize>(
    simd: bool,
    nz: &Nonzeros<N>,
    w: &[f32],
    bias: &[f32],
    out: &mut [f32],
) {
    let width = out.len();
    out.copy_from_slice(bias);
    let (idx, val) = (nz.idx(), nz.val());
    #[cfg(target_arch = "x86_64")]
    if simd
        && width.is_multiple_of(64)
        && idx
            .last()
            .is_none_or(|&i| (i as usize + 1) * width <= w.len())
    {
        for j in (0..width).step_by(64) {
            // SAFETY: AVX2/FMA present; indices increase, so the last row
            // slice in bounds (checked) means every one is.
            unsafe { avx2::sparse_tile(idx, val, w, width, j, out) };
        }
        return;
    }
    let _ = simd;
    for (&i, &v) in idx.iter().zip(val) {
        let i = i as usize;
        if let Some(row) = w.get(i * width..(i + 1) * width) {
            axpy_fused(v, row, out);
        }
    }
}

/// A row-major matrix view: `rows` x `cols`, row stride `ld`.
#[derive(Clone, Copy)]
pub(super) struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    ld: usize,
}

impl<'a> Mat<'a> {
    pub(super) fn new(data: &'a [f32], rows: usize, cols: usize, ld: usize) -> Mat<'a> {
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
/// `ldc`, each element by FMAs from its C value in increasing p. Does nothing
/// when the shapes do not fit the slices.
#[inline(always)]
pub(super) fn gemm_acc(simd: bool, a: Mat<'_>, b: &[f32], n: usize, c: &mut [f32], ldc: usize) {
    let c_fits = a.rows == 0 || (a.rows - 1) * ldc + n <= c.len();
    if !(a.fits() && a.cols * n <= b.len() && c_fits && n <= ldc) {
        debug_assert!(false, "gemm shapes");
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: AVX2/FMA present; shapes checked above.
        unsafe { avx2::gemm(a, b, n, c, ldc) };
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
            axpy_fused(av, brow, crow);
        }
    }
}

/// AVX2 + FMA kernels. Callers check shapes and CPU features.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Mat;
    use std::arch::x86_64::*;

    /// The positions of the set bits of each 8-bit mask, packed 4 bits
    /// each (lowest first; the unused nibbles 0): the lane permutation that
    /// moves a block's non-zero lanes to its front.
    const PACK: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut m = 0;
        while m < 256 {
            let (mut k, mut n) = (0, 0);
            while k < 8 {
                if m >> k & 1 == 1 {
                    t[m] |= (k as u32) << (4 * n);
                    n += 1;
                }
                k += 1;
            }
            m += 1;
        }
        t
    };

    /// Non-zero entries of the first `8 * (row.len() / 8)` entries, a block
    /// of 8 at a time: its non-zero lanes are packed to the front by one
    /// permutation and all 8 lanes stored, `count` advancing by the
    /// non-zero ones (no branch per entry). Returns their number and the
    /// first entry not examined.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn nonzeros(row: &[f32], idx: &mut [u32], val: &mut [f32]) -> (usize, usize) {
        let mut count = 0;
        let blocks = row.len() / 8;
        // SAFETY: loads stay within `row`. The stores cover count..count + 8
        // with count <= 8 * b, so they end by 8 * blocks <= row.len(), which
        // both outputs hold (checked by the caller).
        unsafe {
            let zero = _mm256_setzero_ps();
            let shifts = _mm256_setr_epi32(0, 4, 8, 12, 16, 20, 24, 28);
            let nibble = _mm256_set1_epi32(0xF);
            for b in 0..blocks {
                let v = _mm256_loadu_ps(row.as_ptr().add(8 * b));
                let m = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(v, zero)) as usize;
                let packed = _mm256_set1_epi32(PACK[m] as i32);
                let perm = _mm256_and_si256(_mm256_srlv_epi32(packed, shifts), nibble);
                let ids = _mm256_add_epi32(perm, _mm256_set1_epi32(8 * b as i32));
                _mm256_storeu_ps(
                    val.as_mut_ptr().add(count),
                    _mm256_permutevar8x32_ps(v, perm),
                );
                _mm256_storeu_si256(idx.as_mut_ptr().add(count).cast(), ids);
                count += m.count_ones() as usize;
            }
        }
        (count, 8 * blocks)
    }

    /// out[j..j + 64] += sum over the entries of v * w[i * width + j..][..64].
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn sparse_tile(
        idx: &[u32],
        val: &[f32],
        w: &[f32],
        width: usize,
        j: usize,
        out: &mut [f32],
    ) {
        // SAFETY (whole body): the caller checked (i + 1) * width <= w.len()
        // for every i in idx, j + 64 <= width = out.len().
        unsafe {
            let op = out.as_mut_ptr().add(j);
            let mut acc = [_mm256_setzero_ps(); 8];
            for (q, a) in acc.iter_mut().enumerate() {
                *a = _mm256_loadu_ps(op.add(8 * q));
            }
            for (&i, &v) in idx.iter().zip(val) {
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

    /// C += A B in TILE_ROWS x 16 register tiles (see `super::gemm_acc`): each lane
    /// holds one C element and adds its terms in increasing p, as the
    /// portable loop does. Column strips are the outer loop so that a strip
    /// of B (k x 16 floats, 9 KB at k = 144) stays in L1 while every row
    /// tile passes over it; rows outer would stream all of B from L2 once
    /// per tile.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm(a: Mat<'_>, b: &[f32], n: usize, c: &mut [f32], ldc: usize) {
        let mut j = 0;
        while j + 16 <= n {
            let mut i = 0;
            while i + TILE_ROWS <= a.rows {
                // SAFETY: shapes checked by the caller; j + 16 <= n.
                unsafe { strip::<TILE_ROWS>(a, i, b, n, c, ldc, j) };
                i += TILE_ROWS;
            }
            while i < a.rows {
                // SAFETY: as above.
                unsafe { strip::<1>(a, i, b, n, c, ldc, j) };
                i += 1;
            }
            j += 16;
        }
        if j < n {
            // SAFETY: as above; columns j..n.
            unsafe { tail(a, b, n, c, ldc, j) };
        }
    }

    /// Rows per register tile (4 x 2 accumulators). Six rows fit the 16 ymm
    /// registers too but measured 4% slower at batch 64 and no faster at 512.
    const TILE_ROWS: usize = 4;

    /// Rows i..i + R, columns j..j + 16 of C += A B.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn strip<const R: usize>(
        a: Mat<'_>,
        i: usize,
        b: &[f32],
        n: usize,
        c: &mut [f32],
        ldc: usize,
        j: usize,
    ) {
        // SAFETY (whole body): rows i..i + R of A (k values each, stride ld),
        // columns j..j + 16 of the k rows of B (n values each) and of rows
        // i..i + R of C (stride ldc) are in bounds, as the callers checked.
        unsafe {
            let ap = a.data.as_ptr().add(i * a.ld);
            let bp = b.as_ptr().add(j);
            let cp = c.as_mut_ptr().add(i * ldc + j);
            let mut acc = [[_mm256_setzero_ps(); 2]; R];
            for (r, ar) in acc.iter_mut().enumerate() {
                let cr = cp.add(r * ldc);
                *ar = [_mm256_loadu_ps(cr), _mm256_loadu_ps(cr.add(8))];
            }
            for p in 0..a.cols {
                let b0 = _mm256_loadu_ps(bp.add(p * n));
                let b1 = _mm256_loadu_ps(bp.add(p * n + 8));
                for (r, ar) in acc.iter_mut().enumerate() {
                    let av = _mm256_set1_ps(*ap.add(r * a.ld + p));
                    ar[0] = _mm256_fmadd_ps(av, b0, ar[0]);
                    ar[1] = _mm256_fmadd_ps(av, b1, ar[1]);
                }
            }
            for (r, ar) in acc.iter().enumerate() {
                let cr = cp.add(r * ldc);
                _mm256_storeu_ps(cr, ar[0]);
                _mm256_storeu_ps(cr.add(8), ar[1]);
            }
        }
    }

    /// Columns j..n (fewer than 16) of every row; `mul_add` is the FMA
    /// instruction in this function (compiled with `fma`).
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tail(a: Mat<'_>, b: &[f32], n: usize, c: &mut [f32], ldc: usize, j: usize) {
        // SAFETY (whole body): as in `strip`, for columns j..n.
        unsafe {
            let (ap, bp, cp) = (a.data.as_ptr(), b.as_ptr(), c.as_mut_ptr());
            for r in 0..a.rows {
                for jj in j..n {
                    let cr = cp.add(r * ldc + jj);
                    let mut s = *cr;
                    for p in 0..a.cols {
                        s = (*ap.add(r * a.ld + p)).mul_add(*bp.add(p * n + jj), s);
                    }
                    *cr = s;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn two_to_the_k_is_what_the_conversion_gave() {
        // Every k exp can reach (x clamped to -87..=88), and the
        // conversion's own construction of 2^k.
        for k in -126..=127 {
            let by_conversion = f32::from_bits((((k as f32) as i32 + 127) as u32) << 23);
            assert_eq!(
                two_to_the(k as f32).to_bits(),
                by_conversion.to_bits(),
                "k {k}"
            );
            assert_eq!(two_to_the(k as f32), 2f32.powi(k), "k {k}");
        }
        let ks = [-87.0f32, 88.0].map(|x| (x * std::f32::consts::LOG2_E + 0.5).floor());
        assert_eq!(ks, [-126.0, 127.0], "the clamp keeps k in range");
        assert!(exp_approx(f32::NAN).is_nan());
        assert_eq!(exp_approx(0.0), 1.0);
    }

    #[test]
    fn the_packed_scan_keeps_what_the_entry_by_entry_scan_keeps() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for len in 0..70 {
            for density in [0.0, 0.1, 0.5, 1.0] {
                let row: Vec<f32> = (0..len)
                    .map(|_| match rng.random_range(0..10) {
                        _ if !rng.random_bool(density) => 0.0,
                        0 => f32::NAN,
                        1 => -0.0,
                        _ => rng.random_range(-2.0..2.0),
                    })
                    .collect();
                let want: Vec<(u32, u32)> = row
                    .iter()
                    .enumerate()
                    .filter(|&(_, &v)| v != 0.0)
                    .map(|(i, &v)| (i as u32, v.to_bits()))
                    .collect();
                for simd in [false, simd_available()] {
                    let mut nz = Nonzeros::<70>::new();
                    nz.read(simd, &row);
                    let got: Vec<(u32, u32)> = nz
                        .idx()
                        .iter()
                        .zip(nz.val())
                        .map(|(&i, &v)| (i, v.to_bits()))
                        .collect();
                    assert_eq!(got, want, "row {row:?}, simd {simd}");
                }
            }
        }
    }
}
