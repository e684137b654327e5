//! Inference cost of the learned macro policy (paper, "Inference Efficiency
//! Optimization"): one batched, allocation-free decision step over the
//! shipped weights at batch 1, 64, 512 and 2048 on the fastest kernels of the
//! CPU, the same on the portable kernels (the fallback of CPUs without
//! AVX2+FMA, bitwise identical), and burn's own forward on the same weights
//! for comparison.

use burn::tensor::{Bool, Device, Tensor, TensorData};
use controller::observe::{OBS_LEN, WINDOW_LEN};
use controller::policy::LearnedPolicy;
use controller::policy::learned::fast::Kernels;
use controller::policy::learned::model::CellState;
use controller::policy::learned::{DEFAULT_WEIGHTS, net_from_bytes};
use controller::policy::{ACTIONS, MacroAction};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const BATCHES: [usize; 4] = [1, 64, 512, 2048];

fn inputs(n: usize) -> (Vec<f32>, Vec<[bool; ACTIONS]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    let mut obs = vec![0.0; n * OBS_LEN];
    for row in obs.chunks_exact_mut(OBS_LEN) {
        for v in &mut row[..WINDOW_LEN] {
            *v = f32::from(rng.random_bool(0.15));
        }
        for v in &mut row[WINDOW_LEN..] {
            *v = rng.random_range(-1.0..1.0);
        }
    }
    let masks = (0..n)
        .map(|_| {
            let mut m: [bool; ACTIONS] = std::array::from_fn(|_| rng.random_bool(0.7));
            m[ACTIONS - 1] = true;
            m
        })
        .collect();
    (obs, masks)
}

fn fast(c: &mut Criterion) {
    decide(c, "learned_policy_fast", Kernels::Fastest, &BATCHES);
}

fn portable(c: &mut Criterion) {
    decide(
        c,
        "learned_policy_portable",
        Kernels::Portable,
        &BATCHES[..3],
    );
}

fn decide(c: &mut Criterion, group: &str, kernels: Kernels, batches: &[usize]) {
    let mut g = c.benchmark_group(group);
    for &n in batches {
        let mut policy = LearnedPolicy::load_default(n)
            .expect("shipped weights")
            .with_kernels(kernels);
        let (obs, masks) = inputs(n);
        let agvs: Vec<u32> = (0..n as u32).collect();
        let mut out = vec![MacroAction::Stay; n];
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                policy
                    .decide_rows(&agvs, &obs, &masks, &mut out)
                    .expect("batch fits");
                std::hint::black_box(&out);
            })
        });
    }
    g.finish();
}

fn burn_forward(c: &mut Criterion) {
    let dev = Device::flex();
    let net = net_from_bytes(DEFAULT_WEIGHTS, &dev).expect("shipped weights");
    let mut g = c.benchmark_group("learned_policy_burn");
    g.sample_size(20);
    for n in BATCHES {
        let (obs, masks) = inputs(n);
        let flat: Vec<bool> = masks.iter().flatten().copied().collect();
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                let o = Tensor::from_data(TensorData::new(obs.clone(), [n, OBS_LEN]), &dev);
                let v =
                    Tensor::<2, Bool>::from_data(TensorData::new(flat.clone(), [n, ACTIONS]), &dev);
                let s = CellState::zeros(n, net.hidden(), &dev);
                let out = net.step(o, v, s).logits.argmax(1);
                std::hint::black_box(out.into_data());
            })
        });
    }
    g.finish();
}

criterion_group!(benches, fast, portable, burn_forward);
criterion_main!(benches);
