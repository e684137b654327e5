//! The network's weights as flat arrays for the allocation-free forward pass
//! (paper, "Macro-RL-Routing Layer"): read once out of a burn
//! [`PolicyNet`], row-major `[d_in][d_out]` per layer.

use crate::observe::{GUIDANCE_LEN, WINDOW_LEN};
use crate::policy::ACTIONS;
use crate::policy::learned::model::PolicyNet;

/// Why weights cannot be turned into a [`FastNet`](super::FastNet).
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
    pub(super) fn x(&self) -> usize {
        self.w_out + self.u_out
    }
    /// Width of the LSTM's fused input row [x, h].
    pub(super) fn xh(&self) -> usize {
        self.x() + self.hidden
    }
    pub(super) fn gates(&self) -> usize {
        4 * self.hidden
    }
}

/// The network's weights as flat row-major `[d_in][d_out]` arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct FastWeights {
    pub(super) dims: Dims,
    pub(super) w1: Vec<f32>,
    pub(super) b1: Vec<f32>,
    pub(super) w2: Vec<f32>,
    pub(super) b2: Vec<f32>,
    pub(super) u1: Vec<f32>,
    pub(super) bu: Vec<f32>,
    /// LSTM input-to-gates stacked over hidden-to-gates, `[x + hidden][gates]`:
    /// one product over the row [x, h] (the terms of x first, as two
    /// products would add them).
    pub(super) wxh: Vec<f32>,
    pub(super) bx: Vec<f32>,
    pub(super) bp: Vec<f32>,
    pub(super) bv: Vec<f32>,
    /// Both heads side by side, `[hidden][HEAD_COLS]`: logits, value, zeros.
    pub(super) whead: Vec<f32>,
}

/// Columns of the combined head matrix (logits, value, padding to a tile).
pub(super) const HEAD_COLS: usize = 16;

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
        let (mut wxh, bx) = read_linear(&net.lstm_x, "lstm_x", dims.x(), dims.gates())?;
        let (wh, _) = read_linear(&net.lstm_h, "lstm_h", hidden, dims.gates())?;
        wxh.extend_from_slice(&wh);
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
            wxh,
            bx,
            bp,
            bv,
        })
    }

    /// Layer sizes.
    pub fn dims(&self) -> Dims {
        self.dims
    }
}
