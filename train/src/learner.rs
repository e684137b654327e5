//! The actor-critic update written by hand (paper, appendix "Macro-RL-Routing
//! Training": an Actor-Critic network after Mnih et al.), plus the imitation
//! term of the warm start: over one rollout segment,
//!
//! loss = bc * BC + pg * PG + vf * (R - V)^2 - ent * H
//!
//! BC = -log of the probability the masked policy gives the set of
//! expert-optimal actions (a weighted mean, revisited grids weighing more); PG = -log pi(a) * A over the sampled steps, with
//! the advantage A = R - V normalised over the segment; H the entropy of the
//! masked policy. The LSTM is unrolled over the segment from the recorded
//! start state, reset where an episode began.

use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Bool, Device, Tensor, TensorData};

use super::rollout::Rollout;
use controller::observe::OBS_LEN;
use controller::policy::ACTIONS;
use controller::policy::learned::fast::{FastError, FastWeights};
use controller::policy::learned::model::{CellState, PolicyNet};

/// Loss coefficients.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    /// Imitation (behaviour cloning) weight.
    pub bc: f32,
    /// Policy-gradient weight.
    pub pg: f32,
    /// Value-loss weight.
    pub vf: f32,
    /// Entropy bonus weight.
    pub ent: f32,
}

/// Loss terms of one update.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Losses {
    /// Weighted total.
    pub total: f32,
    /// Imitation term.
    pub bc: f32,
    /// Policy-gradient term.
    pub pg: f32,
    /// Value MSE.
    pub value: f32,
    /// Mean entropy.
    pub entropy: f32,
    /// Greedy action agrees with the expert set (fraction of steps).
    pub agree: f32,
}

/// The trained network and its optimiser.
pub struct Learner {
    model: Option<PolicyNet>,
    optim: ModuleOptimizer,
    dev: Device,
}

fn float2(data: Vec<f32>, shape: [usize; 2], dev: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, shape), dev)
}

fn bool2(data: Vec<bool>, shape: [usize; 2], dev: &Device) -> Tensor<2, Bool> {
    Tensor::from_data(TensorData::new(data, shape), dev)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

impl Learner {
    /// Adam with gradient-norm clipping over `model` (on an autodiff device).
    pub fn new(model: PolicyNet, dev: Device, clip: f32) -> Learner {
        let optim = AdamConfig::new()
            .with_grad_clipping(Some(GradientClippingConfig::Norm(clip)))
            .init();
        Learner {
            model: Some(model),
            optim,
            dev,
        }
    }

    /// Replaces the optimiser (resume).
    pub fn set_optim(&mut self, optim: ModuleOptimizer) {
        self.optim = optim;
    }

    /// The optimiser.
    pub fn optim(&self) -> &ModuleOptimizer {
        &self.optim
    }

    /// The network (training copy).
    pub fn model(&self) -> Option<&PolicyNet> {
        self.model.as_ref()
    }

    /// The inference copy of the network.
    pub fn inference_net(&self) -> Option<PolicyNet> {
        self.model.as_ref().map(|m| m.valid())
    }

    /// Weights for the allocation-free forward pass.
    pub fn fast_weights(&self) -> Result<FastWeights, FastError> {
        let net = self.inference_net().ok_or(FastError::Read("model"))?;
        FastWeights::from_net(&net)
    }

    /// One gradient step on `ro` with learning rate `lr`.
    pub fn update(&mut self, ro: &Rollout, w: LossWeights, lr: f64) -> Losses {
        let Some(model) = self.model.take() else {
            return Losses::default();
        };
        let (loss, terms) = self.loss(&model, ro, w);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        self.model = Some(self.optim.step(lr, model, grads));
        terms
    }

    fn unroll(&self, model: &PolicyNet, ro: &Rollout) -> Tensor<2> {
        let (t, b, hd) = (ro.horizon, ro.lanes, ro.hidden);
        let dev = &self.dev;
        let gx = model.encode(float2(ro.obs.clone(), [t * b, OBS_LEN], dev));
        let keep: Vec<f32> = ro
            .keep
            .iter()
            .flat_map(|&k| std::iter::repeat_n(k, hd))
            .collect();
        let keep = float2(keep, [t * b, hd], dev);
        let mut state = CellState {
            h: float2(ro.h0.clone(), [b, hd], dev),
            c: float2(ro.c0.clone(), [b, hd], dev),
        };
        let mut hs = Vec::with_capacity(t);
        for s in 0..t {
            let k = keep.clone().narrow(0, s * b, b);
            state = CellState {
                h: state.h * k.clone(),
                c: state.c * k,
            };
            state = model.cell(gx.clone().narrow(0, s * b, b), state);
            hs.push(state.h.clone());
        }
        Tensor::cat(hs, 0)
    }

    fn loss(&self, model: &PolicyNet, ro: &Rollout, w: LossWeights) -> (Tensor<1>, Losses) {
        let n = ro.horizon * ro.lanes;
        let dev = &self.dev;
        let h = self.unroll(model, ro);
        let valid = bool2(ro.valid.clone(), [n, ACTIONS], dev);
        let (logits, value) = model.heads(h, valid);
        let lp = log_softmax(logits.clone(), 1);
        let p = softmax(logits, 1);
        let opt = bool2(ro.opt.clone(), [n, ACTIONS], dev);
        // Weighted mean over steps: revisited grids weigh 1 + loop_weight.
        let wsum: f32 = ro.weight.iter().sum();
        let bc = -((lp
            .clone()
            .mask_fill(opt.bool_not(), -1.0e9)
            .exp()
            .sum_dim(1)
            + 1e-30)
            .log()
            * float2(ro.weight.clone(), [n, 1], dev))
        .sum()
        .div_scalar(wsum.max(1e-9));
        let entropy = -(p.clone() * lp.clone()).sum_dim(1).mean();
        let (adv, onehot, count) = advantages(ro);
        let lp_a = (lp * float2(onehot, [n, ACTIONS], dev)).sum_dim(1);
        let pg = -(lp_a * float2(adv, [n, 1], dev))
            .sum()
            .div_scalar(count.max(1.0));
        let ret = float2(ro.returns.clone(), [n, 1], dev);
        let vloss = (value - ret).powi_scalar(2).mean();
        let total = bc.clone().mul_scalar(w.bc)
            + pg.clone().mul_scalar(w.pg)
            + vloss.clone().mul_scalar(w.vf)
            - entropy.clone().mul_scalar(w.ent);
        let agree = agreement(&p, ro);
        let terms = Losses {
            total: scalar(total.clone()),
            bc: scalar(bc),
            pg: scalar(pg),
            value: scalar(vloss),
            entropy: scalar(entropy),
            agree,
        };
        (total, terms)
    }
}

/// Normalised advantages on sampled steps (0 elsewhere), one-hot actions, and
/// the number of sampled steps.
fn advantages(ro: &Rollout) -> (Vec<f32>, Vec<f32>, f32) {
    let n = ro.horizon * ro.lanes;
    let raw: Vec<f32> = (0..n).map(|k| ro.returns[k] - ro.value[k]).collect();
    let picked: Vec<f32> = (0..n).filter(|&k| ro.sampled[k]).map(|k| raw[k]).collect();
    let count = picked.len() as f32;
    let mean = picked.iter().sum::<f32>() / count.max(1.0);
    let var = picked.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / count.max(1.0);
    let std = var.sqrt().max(1e-4);
    let adv = (0..n)
        .map(|k| {
            if ro.sampled[k] {
                (raw[k] - mean) / std
            } else {
                0.0
            }
        })
        .collect();
    let mut onehot = vec![0.0; n * ACTIONS];
    for k in 0..n {
        onehot[k * ACTIONS + usize::from(ro.action[k]).min(ACTIONS - 1)] = 1.0;
    }
    (adv, onehot, count)
}

/// Fraction of steps whose most probable action is expert-optimal.
fn agreement(p: &Tensor<2>, ro: &Rollout) -> f32 {
    let Ok(p) = p.clone().into_data().try_into_vec::<f32>() else {
        return 0.0;
    };
    let n = ro.horizon * ro.lanes;
    let mut hits = 0usize;
    for k in 0..n {
        let row = &p[k * ACTIONS..(k + 1) * ACTIONS];
        let best = (0..ACTIONS).fold(0, |b, a| if row[a] > row[b] { a } else { b });
        hits += usize::from(ro.opt[k * ACTIONS + best]);
    }
    hits as f32 / n.max(1) as f32
}
