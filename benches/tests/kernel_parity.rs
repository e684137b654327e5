//! A fleet replayed on another CPU takes the same decisions (issues 14, 16):
//! the shipped learned policy drives a small lifelong warehouse fleet in the
//! simulator once on the fastest kernels of this CPU (AVX2+FMA where present)
//! and once on the portable kernels; every decision (action and preference
//! bits of every row at every HR-step) and the fleet's states must be equal.

use std::sync::{Arc, Mutex};

use agv_sim::runner::Episode;
use benches::scenario;
use controller::dvc::Controller;
use controller::policy::learned::fast::Kernels;
use controller::policy::{
    ACTIONS, LearnedPolicy, MacroAction, MacroBatch, MacroPolicy, Preference,
};
use shm_types::AgvState;

const AGENTS: usize = 16;
const STEPS: u64 = 400;

/// One row of one decision: HR-step, AGV, action, the bits of its logits.
type Decision = (u64, u32, MacroAction, [u32; ACTIONS]);

/// The learned policy, writing down what it decides.
struct Recorded {
    inner: LearnedPolicy,
    log: Arc<Mutex<Vec<Decision>>>,
}

impl Recorded {
    fn write(&self, batch: &MacroBatch<'_>, out: &[MacroAction]) {
        let mut log = self.log.lock().expect("log lock");
        for (i, (row, &a)) in batch.rows.iter().zip(out).enumerate() {
            let logits = self.inner.net().logits(i);
            let bits = std::array::from_fn(|k| logits[k].to_bits());
            log.push((batch.step, row.agv, a, bits));
        }
    }
}

impl MacroPolicy for Recorded {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn needs_observations(&self) -> bool {
        self.inner.needs_observations()
    }
    fn decide(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction]) {
        self.inner.decide(batch, out);
        self.write(batch, out);
    }
    fn rank(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction], prefs: &mut [Preference]) {
        self.inner.rank(batch, out, prefs);
        self.write(batch, out);
    }
    fn reset_agent(&mut self, agv: u32) {
        self.inner.reset_agent(agv);
    }
}

/// The decisions and the final states of `STEPS` HR-steps on `kernels`.
fn run(kernels: Kernels) -> (Vec<Decision>, Vec<AgvState>) {
    let mut sc = scenario("warehouse-a:g1", AGENTS, 5);
    let log = Arc::new(Mutex::new(Vec::new()));
    let inner = LearnedPolicy::load_default(AGENTS)
        .expect("shipped weights")
        .with_kernels(kernels);
    if kernels == Kernels::Portable {
        assert!(!inner.net().uses_simd());
    } else if !inner.net().uses_simd() {
        eprintln!("no AVX2+FMA on this CPU: both runs use the portable kernels");
    }
    let policy = Recorded {
        inner,
        log: Arc::clone(&log),
    };
    let controller = Controller::builder(sc.map.clone(), AGENTS)
        .policy(Box::new(policy))
        .build()
        .expect("controller builds");
    let starts = sc.starts.clone();
    let mut ep = Episode::new(controller, &starts, sc.workload.source(), false).expect("episode");
    for _ in 0..STEPS {
        ep.step().expect("HR-step");
    }
    let states = ep.states().to_vec();
    drop(ep);
    let decisions = std::mem::take(&mut *log.lock().expect("log lock"));
    (decisions, states)
}

#[test]
fn learned_fleet_decides_alike_on_both_kernels() {
    let (fast, fast_states) = run(Kernels::Fastest);
    let (portable, portable_states) = run(Kernels::Portable);
    let moves = fast.iter().filter(|d| d.2 != MacroAction::Stay).count();
    assert!(
        fast.len() >= 100 && moves >= 50,
        "too few decisions to compare: {} rows, {moves} moves",
        fast.len()
    );
    if let Some(i) = (0..fast.len().min(portable.len())).find(|&i| fast[i] != portable[i]) {
        panic!(
            "decision {i} of {} differs: {:?} (fastest) vs {:?} (portable)",
            fast.len(),
            fast[i],
            portable[i]
        );
    }
    assert_eq!(fast.len(), portable.len(), "number of decisions");
    assert_eq!(
        fast_states, portable_states,
        "fleet states after {STEPS} HR-steps"
    );
}
