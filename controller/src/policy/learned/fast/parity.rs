//! The AVX2 and portable kernels give bitwise-identical outputs (issues 14,
//! 16): the same inputs, fed to a [`FastNet`] on each, must give the same
//! logits, values and LSTM states bit for bit, hence the same actions, over
//! many steps of evolving state and batch sizes off the SIMD width and tile.

use super::kernels::{fma, fma_round_to_odd};
use super::{FastNet, FastWeights, Kernels, StateTable, masked_argmax};
use crate::observe::{OBS_LEN, WINDOW_LEN};
use crate::policy::ACTIONS;
use crate::policy::learned::model::PolicyConfig;
use crate::policy::learned::{DEFAULT_WEIGHTS, net_from_bytes};
use burn::tensor::Device;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Batch sizes: 1, odd, around the 4-row tile and 8-lane width, the maximum.
const SIZES: [usize; 12] = [1, 3, 4, 5, 7, 8, 9, 13, 17, 31, 64, 70];
const MAX_BATCH: usize = 70;

/// A binary window (as observed) or, for one row in five, a sparse window of
/// arbitrary values, so that the sparse layer's products are not all exact.
fn observations(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    let mut obs = vec![0.0; n * OBS_LEN];
    for row in obs.chunks_exact_mut(OBS_LEN) {
        let graded = rng.random_bool(0.2);
        for v in &mut row[..WINDOW_LEN] {
            if rng.random_bool(0.2) {
                *v = if graded {
                    rng.random_range(-2.0..2.0)
                } else {
                    1.0
                };
            }
        }
        for v in &mut row[WINDOW_LEN..] {
            *v = rng.random_range(-1.0..1.0);
        }
    }
    obs
}

/// The first element whose bits differ, as "name[index]: a vs b".
fn first_difference(name: &str, a: &[f32], b: &[f32]) -> Option<String> {
    assert_eq!(a.len(), b.len(), "{name} lengths");
    a.iter()
        .zip(b)
        .position(|(x, y)| x.to_bits() != y.to_bits())
        .map(|i| format!("{name}[{i}]: {} vs {}", a[i], b[i]))
}

/// Every output of each row of the last batch (one per mask), bitwise, and
/// the action it leads to.
fn assert_rows_identical(simd: &FastNet, portable: &FastNet, valid: &[[bool; ACTIONS]], at: &str) {
    for (i, valid) in valid.iter().enumerate() {
        let (hs, cs) = simd.state(i);
        let (hp, cp) = portable.state(i);
        let diff = first_difference("logits", simd.logits(i), portable.logits(i))
            .or_else(|| first_difference("value", &[simd.value(i)], &[portable.value(i)]))
            .or_else(|| first_difference("h", hs, hp))
            .or_else(|| first_difference("c", cs, cp));
        assert!(
            diff.is_none(),
            "{at}, row {i}: {}",
            diff.unwrap_or_default()
        );
        assert_eq!(
            masked_argmax(simd.logits(i), valid),
            masked_argmax(portable.logits(i), valid),
            "{at}, row {i}: actions differ"
        );
    }
}

/// The shipped network, a fresh one, and a fresh one of odd layer sizes
/// (no 64-wide sparse tile, products with columns past the 16-wide tile).
fn networks() -> Vec<(&'static str, FastWeights)> {
    let dev = Device::flex();
    dev.seed(3);
    let shipped = net_from_bytes(DEFAULT_WEIGHTS, &dev).unwrap();
    let fresh = PolicyConfig::new().init(&dev);
    let odd = PolicyConfig::new()
        .with_window_hidden(100)
        .with_window_out(30)
        .with_guidance_out(7)
        .with_hidden(21)
        .init(&dev);
    [("shipped", shipped), ("fresh", fresh), ("odd", odd)]
        .into_iter()
        .map(|(name, net)| (name, FastWeights::from_net(&net).unwrap()))
        .collect()
}

#[test]
fn kernels_agree_bitwise_over_evolving_batches() {
    let pair = |w: &FastWeights| {
        let simd = FastNet::new(w.clone(), MAX_BATCH);
        let portable = FastNet::with_kernels(w.clone(), MAX_BATCH, Kernels::Portable);
        assert!(!portable.uses_simd());
        (simd, portable)
    };
    let nets = networks();
    if !pair(&nets[0].1).0.uses_simd() {
        eprintln!("no AVX2+FMA on this CPU: both sides run the portable kernels");
    }
    for (name, w) in nets {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let (mut simd, mut portable) = pair(&w);
        let hd = w.dims().hidden;
        let mut table_s = StateTable::new(MAX_BATCH, hd);
        let mut table_p = StateTable::new(MAX_BATCH, hd);
        let mut fleet: Vec<u32> = (0..MAX_BATCH as u32).collect();
        for step in 0..240 {
            let n = SIZES[step % SIZES.len()];
            fleet.shuffle(&mut rng);
            let agvs = &fleet[..n];
            let obs = observations(&mut rng, n);
            let valid: Vec<[bool; ACTIONS]> = (0..n)
                .map(|_| std::array::from_fn(|_| rng.random_bool(0.6)))
                .collect();
            simd.forward(&obs, &valid, agvs, &mut table_s, true)
                .unwrap();
            portable
                .forward(&obs, &valid, agvs, &mut table_p, true)
                .unwrap();
            let at = format!("{name} net, step {step}, batch {n}");
            assert_rows_identical(&simd, &portable, &valid, &at);
            if step % 50 == 49 {
                let agv = rng.random_range(0..MAX_BATCH);
                table_s.reset(agv);
                table_p.reset(agv);
            }
        }
        let (hs, cs) = table_s.get_all();
        let (hp, cp) = table_p.get_all();
        let diff = first_difference("h", hs, hp).or_else(|| first_difference("c", cs, cp));
        assert!(
            diff.is_none(),
            "{name} net, state tables: {}",
            diff.unwrap_or_default()
        );
        // Saturated and arbitrary explicit states.
        for &n in &SIZES {
            let obs = observations(&mut rng, n);
            let valid = vec![[true; ACTIONS]; n];
            let h0: Vec<f32> = (0..n * hd).map(|_| rng.random_range(-1.0..1.0)).collect();
            let c0: Vec<f32> = (0..n * hd).map(|_| rng.random_range(-30.0..30.0)).collect();
            simd.forward_from(&obs, &valid, &h0, &c0).unwrap();
            portable.forward_from(&obs, &valid, &h0, &c0).unwrap();
            assert_rows_identical(
                &simd,
                &portable,
                &valid,
                &format!("{name} net, explicit states, batch {n}"),
            );
        }
    }
}

#[test]
fn emulated_fma_rounds_once() {
    // (1 + 2^-12)^2 = 1 + 2^-11 + 2^-24 lies halfway between two f32; the
    // tiny c puts the exact sum above it, so it rounds up. A sum rounded to
    // f64 first lands on the midpoint and rounds to even (down).
    let (a, c) = (1.0 + 2f32.powi(-12), 2f32.powi(-60));
    let up = 1.0 + 2f32.powi(-11) + 2f32.powi(-23);
    assert_eq!(fma_round_to_odd(a, a, c), up);
    assert_eq!(fma_round_to_odd(a, a, -c), 1.0 + 2f32.powi(-11));
    assert_ne!((f64::from(a) * f64::from(a) + f64::from(c)) as f32, up);
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let draw = |rng: &mut ChaCha8Rng| {
        let m: f32 = rng.random_range(-1.0..1.0);
        m * 2f32.powi(rng.random_range(-140..120))
    };
    for _ in 0..200_000 {
        let (a, b) = (draw(&mut rng), draw(&mut rng));
        // Mostly c (nearly) cancels a b, the hard cases: the exact sum is
        // then far below a b and its rounding error matters.
        let c = match rng.random_range(0..3) {
            0 => -(a * b),
            1 => -(a * b) * (1.0 + rng.random_range(-1e-6..1e-6)),
            _ => draw(&mut rng),
        };
        let want = a.mul_add(b, c);
        let got = fma_round_to_odd(a, b, c);
        assert_eq!(got.to_bits(), want.to_bits(), "fma({a:e}, {b:e}, {c:e})");
        assert_eq!(fma(a, b, c).to_bits(), want.to_bits());
    }
    for (a, b, c) in [
        (f32::INFINITY, 2.0, 1.0),
        (f32::MAX, 2.0, -f32::MAX),
        (0.0, f32::INFINITY, 1.0),
        (f32::NAN, 1.0, 1.0),
        (-0.0, 1.0, 0.0),
        (-0.0, 1.0, -0.0),
        (1e-30, 1e-30, -1e-45),
    ] {
        let (want, got) = (a.mul_add(b, c), fma_round_to_odd(a, b, c));
        assert!(
            want.to_bits() == got.to_bits() || (want.is_nan() && got.is_nan()),
            "fma({a:e}, {b:e}, {c:e}) = {got:e}, want {want:e}"
        );
    }
}
