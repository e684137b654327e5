//! The Macro-RL-Routing network in burn (paper, "Macro-RL-Routing Layer" and
//! appendix "Macro-RL-Routing Training"): the local window W and the guidance
//! vector u are encoded separately, concatenated into x, fed through an LSTM
//! whose state each AGV carries between macro decisions, and projected to
//! action logits pi(a | s) and the state value V(s).
//!
//! The LSTM is written as one fused cell (gates = x W_x + h W_h + b, gate order
//! input, forget, cell, output), which is the standard LSTM with one bias per
//! gate; [`super::fast`] evaluates the same weights without allocating.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Bool, Device, Tensor};

use crate::observe::{GUIDANCE_LEN, WINDOW_LEN};
use crate::policy::ACTIONS;

/// Logit written over masked-out actions: large and finite, so that the
/// entropy of a masked distribution stays finite.
pub const MASK_LOGIT: f32 = -1.0e9;

/// Layer sizes of [`PolicyNet`].
#[derive(Config, Debug)]
pub struct PolicyConfig {
    /// First layer of the window encoder (over the 3 x 11 x 11 window).
    #[config(default = 128)]
    pub window_hidden: usize,
    /// Output of the window encoder.
    #[config(default = 64)]
    pub window_out: usize,
    /// Output of the guidance encoder.
    #[config(default = 16)]
    pub guidance_out: usize,
    /// LSTM hidden size.
    #[config(default = 64)]
    pub hidden: usize,
}

/// Actor-critic network with an LSTM core.
#[derive(Module, Debug)]
pub struct PolicyNet {
    /// Window encoder, layer 1.
    pub w1: Linear,
    /// Window encoder, layer 2.
    pub w2: Linear,
    /// Guidance encoder.
    pub u1: Linear,
    /// LSTM input-to-gates (with the gate biases).
    pub lstm_x: Linear,
    /// LSTM hidden-to-gates (no bias).
    pub lstm_h: Linear,
    /// Action head.
    pub pi: Linear,
    /// Value head.
    pub v: Linear,
}

/// LSTM state (h, c), each `[batch, hidden]`.
#[derive(Debug, Clone)]
pub struct CellState {
    /// Hidden state h.
    pub h: Tensor<2>,
    /// Cell state c.
    pub c: Tensor<2>,
}

/// Output of one decision step.
#[derive(Debug, Clone)]
pub struct StepOut {
    /// Masked logits `[batch, ACTIONS]`.
    pub logits: Tensor<2>,
    /// State values `[batch, 1]`.
    pub value: Tensor<2>,
    /// The next LSTM state.
    pub state: CellState,
}

impl PolicyConfig {
    /// Input size of the LSTM (concatenated encodings).
    pub fn lstm_input(&self) -> usize {
        self.window_out + self.guidance_out
    }

    /// A freshly initialised network on `device`.
    pub fn init(&self, device: &Device) -> PolicyNet {
        let h = self.hidden;
        PolicyNet {
            w1: LinearConfig::new(WINDOW_LEN, self.window_hidden).init(device),
            w2: LinearConfig::new(self.window_hidden, self.window_out).init(device),
            u1: LinearConfig::new(GUIDANCE_LEN, self.guidance_out).init(device),
            lstm_x: LinearConfig::new(self.lstm_input(), 4 * h).init(device),
            lstm_h: LinearConfig::new(h, 4 * h).with_bias(false).init(device),
            pi: LinearConfig::new(h, ACTIONS).init(device),
            v: LinearConfig::new(h, 1).init(device),
        }
    }
}

impl PolicyNet {
    /// LSTM hidden size.
    pub fn hidden(&self) -> usize {
        self.lstm_h.weight.dims()[0]
    }

    /// Encodes observations `[n, OBS_LEN]` into LSTM inputs `[n, 4 * hidden]`
    /// (the input half of the gate pre-activations, biases included).
    pub fn encode(&self, obs: Tensor<2>) -> Tensor<2> {
        let [n, _] = obs.dims();
        let w = obs.clone().narrow(1, 0, WINDOW_LEN);
        let u = obs.narrow(1, WINDOW_LEN, GUIDANCE_LEN);
        let we = relu(self.w2.forward(relu(self.w1.forward(w))));
        let ue = relu(self.u1.forward(u));
        let x = Tensor::cat(vec![we, ue], 1);
        debug_assert_eq!(x.dims()[0], n);
        self.lstm_x.forward(x)
    }

    /// One LSTM step from input gate pre-activations `gx` `[b, 4h]`.
    pub fn cell(&self, gx: Tensor<2>, state: CellState) -> CellState {
        let h = self.hidden();
        let gates = gx + self.lstm_h.forward(state.h);
        let i = sigmoid(gates.clone().narrow(1, 0, h));
        let f = sigmoid(gates.clone().narrow(1, h, h));
        let g = gates.clone().narrow(1, 2 * h, h).tanh();
        let o = sigmoid(gates.narrow(1, 3 * h, h));
        let c = f * state.c + i * g;
        let h = o * c.clone().tanh();
        CellState { h, c }
    }

    /// Masked logits and values from hidden states `[n, hidden]`; `valid`
    /// `[n, ACTIONS]` is true where an action is allowed.
    pub fn heads(&self, h: Tensor<2>, valid: Tensor<2, Bool>) -> (Tensor<2>, Tensor<2>) {
        let logits = self
            .pi
            .forward(h.clone())
            .mask_fill(valid.bool_not(), MASK_LOGIT);
        (logits, self.v.forward(h))
    }

    /// One decision step for a batch: observations `[b, OBS_LEN]`, masks
    /// `[b, ACTIONS]` and the carried LSTM state.
    pub fn step(&self, obs: Tensor<2>, valid: Tensor<2, Bool>, state: CellState) -> StepOut {
        let state = self.cell(self.encode(obs), state);
        let (logits, value) = self.heads(state.h.clone(), valid);
        StepOut {
            logits,
            value,
            state,
        }
    }
}

impl CellState {
    /// The zero state for `batch` AGVs.
    pub fn zeros(batch: usize, hidden: usize, device: &Device) -> CellState {
        CellState {
            h: Tensor::zeros([batch, hidden], device),
            c: Tensor::zeros([batch, hidden], device),
        }
    }
}

/// Number of scalar parameters of `net`.
pub fn parameter_count(net: &PolicyNet) -> usize {
    net.num_params()
}
