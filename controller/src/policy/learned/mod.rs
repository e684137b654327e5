//! The learned Macro-RL-Routing policy (paper, "Macro-RL-Routing Layer"): the
//! single-agent actor-critic LSTM network, trained with `hirad train`, reused
//! for every AGV of the fleet. Decisions are greedy (argmax over the masked
//! logits) and each AGV carries its LSTM state from one decision to the next.
//!
//! The shipped weights (`controller/weights/policy.bpk`, burnpack) are
//! embedded in the binary; [`LearnedPolicy::load_file`] reads another file.

pub mod eval;
pub mod fast;
pub mod model;

use std::path::Path;

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device};

use super::{BatchRow, MacroBatch, MacroPolicy, Preference};
use crate::observe::OBS_LEN;
use crate::policy::{ACTIONS, MacroAction};
use crate::workers::Workers;
use fast::{BatchError, FastError, FastNet, FastWeights, Kernels, StateTable, masked_argmax};
use model::{PolicyConfig, PolicyNet};

/// The trained weights shipped with the controller.
pub static DEFAULT_WEIGHTS: &[u8] = include_bytes!("../../../weights/policy.bpk");

/// Why a policy could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum PolicyLoadError {
    /// The weights file could not be read.
    #[error("{path}: cannot read policy weights: {reason}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        reason: String,
    },
    /// The bytes are not a burnpack record of this network.
    #[error("policy weights are not a burnpack record of the routing network: {0}")]
    Format(String),
    /// The record loaded but its tensors do not have the expected shapes.
    #[error("policy weights have unexpected shapes: {0}")]
    Shape(#[from] FastError),
    /// A fleet of zero AGVs.
    #[error("a policy needs room for at least one AGV")]
    NoAgents,
}

/// Loads a burn network from burnpack bytes.
pub fn net_from_bytes(bytes: &[u8], device: &Device) -> Result<PolicyNet, PolicyLoadError> {
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
        .map_err(|e| PolicyLoadError::Format(e.to_string()))?;
    PolicyConfig::new()
        .init(device)
        .try_load_record(record)
        .map_err(|e| PolicyLoadError::Format(e.to_string()))
}

/// Logits of a row the network does not see: `Stay` first.
const STAY_FIRST: Preference = [-1.0, -1.0, -1.0, -1.0, 0.0];

/// The learned macro policy over an allocation-free forward pass.
#[derive(Debug, Clone)]
pub struct LearnedPolicy {
    net: FastNet,
    table: StateTable,
    /// Rows of the last batch that ran the network: AGV, mask and batch
    /// row (whose observation the network reads in place).
    agvs: Vec<u32>,
    valid: Vec<[bool; ACTIONS]>,
    src: Vec<u32>,
    /// Logits per row of the last batch.
    row_logits: Vec<Preference>,
}

impl LearnedPolicy {
    /// The shipped weights, for a fleet of at most `max_agents` AGVs.
    pub fn load_default(max_agents: usize) -> Result<LearnedPolicy, PolicyLoadError> {
        LearnedPolicy::from_bytes(DEFAULT_WEIGHTS, max_agents)
    }

    /// Weights from a burnpack file.
    pub fn load_file(
        path: impl AsRef<Path>,
        max_agents: usize,
    ) -> Result<LearnedPolicy, PolicyLoadError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| PolicyLoadError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        LearnedPolicy::from_bytes(&bytes, max_agents)
    }

    /// Weights from burnpack bytes.
    pub fn from_bytes(bytes: &[u8], max_agents: usize) -> Result<LearnedPolicy, PolicyLoadError> {
        let net = net_from_bytes(bytes, &Device::flex())?;
        LearnedPolicy::from_net(&net, max_agents)
    }

    /// The weights of a burn network.
    pub fn from_net(net: &PolicyNet, max_agents: usize) -> Result<LearnedPolicy, PolicyLoadError> {
        LearnedPolicy::from_weights(FastWeights::from_net(net)?, max_agents)
    }

    /// Extracted weights.
    pub fn from_weights(
        weights: FastWeights,
        max_agents: usize,
    ) -> Result<LearnedPolicy, PolicyLoadError> {
        if max_agents == 0 {
            return Err(PolicyLoadError::NoAgents);
        }
        let hidden = weights.dims().hidden;
        Ok(LearnedPolicy {
            net: FastNet::new(weights, max_agents),
            table: StateTable::new(max_agents, hidden),
            agvs: Vec::with_capacity(max_agents),
            valid: Vec::with_capacity(max_agents),
            src: Vec::with_capacity(max_agents),
            row_logits: vec![[0.0; ACTIONS]; max_agents],
        })
    }

    /// The same policy on `kernels` (decisions are identical on either; the
    /// tests compare them), with its LSTM states kept.
    pub fn with_kernels(mut self, kernels: Kernels) -> LearnedPolicy {
        let max = self.net.max_batch();
        self.net = FastNet::with_kernels(self.net.weights().clone(), max, kernels);
        self
    }

    /// Largest fleet (and batch).
    pub fn max_agents(&self) -> usize {
        self.table.agents()
    }

    /// The evaluator (logits and values of the last batch).
    pub fn net(&self) -> &FastNet {
        &self.net
    }

    /// Forgets every AGV's LSTM state.
    pub fn reset_all(&mut self) {
        self.table.reset_all();
    }

    /// Logits of the batch's first `n` rows into `row_logits`: from the
    /// network, except for rows `skip`ped or whose mask admits only `Stay`
    /// (`Stay` first; their LSTM state holds). `false` when the batch does
    /// not fit.
    fn evaluate(
        &mut self,
        batch: &MacroBatch<'_>,
        n: usize,
        skip: &dyn Fn(&BatchRow) -> bool,
    ) -> bool {
        self.agvs.clear();
        self.valid.clear();
        self.src.clear();
        if n > self.max_agents() || batch.obs.len() < n * OBS_LEN {
            return false;
        }
        for (i, row) in batch.rows[..n].iter().enumerate() {
            let only_stay = row.valid[..MacroAction::Stay as usize].iter().all(|&v| !v);
            if only_stay || skip(row) || row.agv as usize >= self.max_agents() {
                self.row_logits[i] = STAY_FIRST;
                continue;
            }
            self.agvs.push(row.agv);
            self.valid.push(row.valid);
            self.src.push(i as u32);
        }
        let m = self.agvs.len();
        if m == 0 {
            return true;
        }
        // The rows that run read their observations in place.
        let ran = self.net.forward_picked(
            batch.workers,
            &batch.obs[..n * OBS_LEN],
            &self.src,
            &self.valid,
            &self.agvs,
            &mut self.table,
            true,
        );
        if ran.is_err() {
            return false;
        }
        for (j, &i) in self.src.iter().enumerate() {
            self.row_logits[i as usize].copy_from_slice(self.net.logits(j));
        }
        true
    }

    /// [`MacroPolicy::rank`] over the rows not `skip`ped (those rank `Stay`
    /// first and keep their LSTM state).
    pub fn rank_except(
        &mut self,
        batch: &MacroBatch<'_>,
        out: &mut [MacroAction],
        prefs: &mut [Preference],
        skip: &dyn Fn(&BatchRow) -> bool,
    ) {
        let n = batch.rows.len().min(out.len()).min(prefs.len());
        let ran = self.evaluate(batch, n, skip);
        self.choose(batch, ran, &mut out[..n]);
        for (i, row) in batch.rows[..n].iter().enumerate() {
            prefs[i] = std::array::from_fn(|k| match (row.valid[k], ran) {
                (false, _) => f32::NEG_INFINITY,
                (true, true) => self.row_logits[i][k],
                (true, false) => 0.0,
            });
        }
    }

    /// The best unmasked action of each of the last batch's rows (`Stay`
    /// for all when the batch did not run).
    fn choose(&self, batch: &MacroBatch<'_>, ran: bool, out: &mut [MacroAction]) {
        if !ran {
            out.fill(MacroAction::Stay);
            return;
        }
        // A batch that ran fits the fleet: a logit row per batch row.
        for ((o, row), l) in out.iter_mut().zip(batch.rows).zip(&self.row_logits) {
            *o = masked_argmax(l, &row.valid);
        }
    }

    /// Greedy decisions for rows given as slices: fleet indices `agvs`,
    /// observations `obs` (`OBS_LEN` each) and masks `valid`. Never returns
    /// an action whose mask entry is false (`Stay` when no action is valid).
    pub fn decide_rows(
        &mut self,
        agvs: &[u32],
        obs: &[f32],
        valid: &[[bool; ACTIONS]],
        out: &mut [MacroAction],
    ) -> Result<(), BatchError> {
        self.decide_rows_on(None, agvs, obs, valid, out)
    }

    /// [`LearnedPolicy::decide_rows`] with the forward pass split over
    /// `workers` (the same decisions).
    pub fn decide_rows_on(
        &mut self,
        workers: Option<&Workers>,
        agvs: &[u32],
        obs: &[f32],
        valid: &[[bool; ACTIONS]],
        out: &mut [MacroAction],
    ) -> Result<(), BatchError> {
        if out.len() < agvs.len() {
            return Err(BatchError::Lengths);
        }
        self.net
            .forward_on(workers, obs, valid, agvs, &mut self.table, true)?;
        for (i, o) in out.iter_mut().enumerate().take(agvs.len()) {
            *o = masked_argmax(self.net.logits(i), &valid[i]);
        }
        Ok(())
    }
}

impl MacroPolicy for LearnedPolicy {
    fn name(&self) -> &str {
        "learned"
    }

    fn needs_observations(&self) -> bool {
        true
    }

    /// Bad batches (too many rows, short observation buffers) get `Stay`
    /// for every row instead of a panic; a row of an unknown AGV gets
    /// `Stay` and the others are decided.
    fn decide(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction]) {
        let n = batch.rows.len().min(out.len());
        let ran = self.evaluate(batch, n, &|_| false);
        self.choose(batch, ran, &mut out[..n]);
    }

    /// Preference: the network's logits, masked actions at minus infinity.
    fn rank(&mut self, batch: &MacroBatch<'_>, out: &mut [MacroAction], prefs: &mut [Preference]) {
        self.rank_except(batch, out, prefs, &|_| false);
    }

    fn network_rows(&self) -> u32 {
        self.agvs.len() as u32
    }

    fn reset_agent(&mut self, agv: u32) {
        self.table.reset(agv as usize);
    }
}

/// Number of parameters of the shipped network.
pub fn default_parameter_count() -> Result<usize, PolicyLoadError> {
    Ok(net_from_bytes(DEFAULT_WEIGHTS, &Device::flex())?.num_params())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observe::WINDOW_LEN;
    use burn::tensor::{Bool, Tensor, TensorData};
    use model::CellState;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_obs(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        let mut obs = vec![0.0; n * OBS_LEN];
        for row in obs.chunks_exact_mut(OBS_LEN) {
            for v in &mut row[..WINDOW_LEN] {
                *v = f32::from(rng.random_bool(0.2));
            }
            for v in &mut row[WINDOW_LEN..] {
                *v = rng.random_range(-1.0..1.0);
            }
        }
        obs
    }

    fn random_masks(rng: &mut ChaCha8Rng, n: usize) -> Vec<[bool; ACTIONS]> {
        (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_bool(0.5)))
            .collect()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn shipped_weights_load() {
        let p = LearnedPolicy::load_default(8).expect("shipped weights load");
        assert_eq!(p.max_agents(), 8);
        assert!(default_parameter_count().unwrap() > 10_000);
    }

    #[test]
    fn garbage_weights_are_an_error() {
        assert!(matches!(
            LearnedPolicy::from_bytes(b"not a burnpack", 4),
            Err(PolicyLoadError::Format(_))
        ));
        assert!(matches!(
            LearnedPolicy::load_file("/nonexistent/policy.bpk", 4),
            Err(PolicyLoadError::Io { .. })
        ));
        assert!(matches!(
            LearnedPolicy::load_default(0),
            Err(PolicyLoadError::NoAgents)
        ));
    }

    #[test]
    fn fast_forward_matches_burn() {
        let dev = Device::flex();
        dev.seed(11);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let trained = net_from_bytes(DEFAULT_WEIGHTS, &dev).unwrap();
        let fresh = PolicyConfig::new().init(&dev);
        for net in [trained, fresh] {
            let n = 37;
            let hd = net.hidden();
            let obs = random_obs(&mut rng, n);
            let masks = random_masks(&mut rng, n);
            let h0: Vec<f32> = (0..n * hd).map(|_| rng.random_range(-1.0..1.0)).collect();
            let c0: Vec<f32> = (0..n * hd).map(|_| rng.random_range(-2.0..2.0)).collect();
            let weights = FastWeights::from_net(&net).unwrap();
            let mut fast = FastNet::new(weights.clone(), 64);
            let mut portable = FastNet::with_kernels(weights, 64, Kernels::Portable);
            fast.forward_from(&obs, &masks, &h0, &c0).unwrap();
            portable.forward_from(&obs, &masks, &h0, &c0).unwrap();
            let flat: Vec<bool> = masks.iter().flatten().copied().collect();
            let out = net.step(
                Tensor::from_data(TensorData::new(obs, [n, OBS_LEN]), &dev),
                Tensor::<2, Bool>::from_data(TensorData::new(flat, [n, ACTIONS]), &dev),
                CellState {
                    h: Tensor::from_data(TensorData::new(h0, [n, hd]), &dev),
                    c: Tensor::from_data(TensorData::new(c0, [n, hd]), &dev),
                },
            );
            let read = |t: Tensor<2>| t.into_data().try_into_vec::<f32>().unwrap();
            let (logits, value) = (read(out.logits), read(out.value));
            let (h, c) = (read(out.state.h), read(out.state.c));
            for f in [&fast, &portable] {
                let mut fl = Vec::new();
                let (mut fh, mut fc, mut fv) = (Vec::new(), Vec::new(), Vec::new());
                for i in 0..n {
                    fl.extend_from_slice(f.logits(i));
                    fv.push(f.value(i));
                    fh.extend_from_slice(f.state(i).0);
                    fc.extend_from_slice(f.state(i).1);
                }
                for (name, a, b) in [
                    ("logits", &logits, &fl),
                    ("value", &value, &fv),
                    ("h", &h, &fh),
                    ("c", &c, &fc),
                ] {
                    let d = max_diff(a, b);
                    assert!(d <= 1e-4, "{name} differs by {d}");
                }
            }
        }
    }

    #[test]
    fn lstm_state_is_carried_and_reset() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut p = LearnedPolicy::load_default(4).unwrap();
        let obs = random_obs(&mut rng, 1);
        let mask = [[true; ACTIONS]];
        let mut out = [MacroAction::Stay];
        p.decide_rows(&[2], &obs, &mask, &mut out).unwrap();
        let first = p.net().logits(0).to_vec();
        p.decide_rows(&[2], &obs, &mask, &mut out).unwrap();
        let second = p.net().logits(0).to_vec();
        assert_ne!(first, second, "the state must change the output");
        p.reset_agent(2);
        p.decide_rows(&[2], &obs, &mask, &mut out).unwrap();
        assert_eq!(first, p.net().logits(0).to_vec());
    }

    #[test]
    fn masking_never_lets_an_invalid_action_through() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut p = LearnedPolicy::load_default(64).unwrap();
        let agvs: Vec<u32> = (0..64).collect();
        let mut out = vec![MacroAction::Stay; 64];
        for _ in 0..50 {
            let obs = random_obs(&mut rng, 64);
            let masks = random_masks(&mut rng, 64);
            p.decide_rows(&agvs, &obs, &masks, &mut out).unwrap();
            for (a, m) in out.iter().zip(&masks) {
                if m.iter().any(|&v| v) {
                    assert!(m[*a as usize], "{a:?} chosen under mask {m:?}");
                } else {
                    assert_eq!(*a, MacroAction::Stay);
                }
            }
        }
        // NaN observations still give a valid action.
        let obs = vec![f32::NAN; OBS_LEN];
        let mask = [[false, false, true, false, false]];
        p.decide_rows(&[0], &obs, &mask, &mut out).unwrap();
        assert_eq!(out[0], MacroAction::Down);
    }

    #[test]
    fn bad_batches_are_refused_without_panic() {
        let mut p = LearnedPolicy::load_default(2).unwrap();
        let mut out = [MacroAction::Up; 3];
        let obs = vec![0.0; 3 * OBS_LEN];
        let masks = [[true; ACTIONS]; 3];
        assert!(p.decide_rows(&[0, 1, 2], &obs, &masks, &mut out).is_err());
        assert!(
            p.decide_rows(&[5], &obs[..OBS_LEN], &masks[..1], &mut out)
                .is_err()
        );
        assert!(p.decide_rows(&[0], &obs, &masks[..1], &mut out).is_err());
    }

    #[test]
    fn decide_through_the_trait() {
        use crate::guidance::GuidanceFields;
        use crate::observe::{Empty, write_observation};
        use crate::policy::BatchRow;
        use hr_model::map::CoarseMap;
        let map = CoarseMap::new_free("t", 8, 8).unwrap();
        let guidance = GuidanceFields::new(&map, 2);
        let mut obs = vec![0.0; 2 * OBS_LEN];
        let (g0, g1) = (map.id(7, 7).unwrap(), map.id(0, 0).unwrap());
        let v0 = write_observation(&map, &Empty, 0, g0, &mut obs[..OBS_LEN]);
        let v1 = write_observation(&map, &Empty, 63, g1, &mut obs[OBS_LEN..]);
        let rows = [
            BatchRow {
                agv: 0,
                pos: 0,
                goal: g0,
                dist: 14,
                waited: 0,
                stall: 0,
                valid: v0,
            },
            BatchRow {
                agv: 1,
                pos: 63,
                goal: g1,
                dist: 14,
                waited: 0,
                stall: 0,
                valid: v1,
            },
        ];
        let batch = MacroBatch {
            map: &map,
            guidance: &guidance,
            rows: &rows,
            obs: &obs,
            step: 0,
            workers: None,
        };
        let mut p = LearnedPolicy::load_default(2).unwrap();
        let mut out = [MacroAction::Stay; 2];
        p.decide(&batch, &mut out);
        assert!(matches!(out[0], MacroAction::Right | MacroAction::Down));
        assert!(matches!(out[1], MacroAction::Left | MacroAction::Up));
        // Too many rows for the fleet size: every row stays.
        let mut small = LearnedPolicy::load_default(1).unwrap();
        out = [MacroAction::Up; 2];
        small.decide(&batch, &mut out);
        assert_eq!(out, [MacroAction::Stay; 2]);
    }

    #[test]
    fn rows_left_out_keep_their_state_and_change_no_other_row() {
        use crate::guidance::GuidanceFields;
        use crate::policy::BatchRow;
        use hr_model::map::CoarseMap;
        let map = CoarseMap::new_free("t", 8, 8).unwrap();
        let guidance = GuidanceFields::new(&map, 4);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let obs = random_obs(&mut rng, 4);
        let mut masks = random_masks(&mut rng, 4);
        for m in &mut masks {
            m[0] = true;
        }
        // Row 3 may only stay; AGV 1 is skipped; AGV 9 is unknown.
        masks[3] = [false, false, false, false, true];
        let rows: Vec<BatchRow> = [0, 1, 9, 2]
            .iter()
            .zip(&masks)
            .map(|(&agv, &valid)| BatchRow {
                agv,
                pos: 0,
                goal: 9,
                dist: 1,
                waited: 0,
                stall: 0,
                valid,
            })
            .collect();
        let batch = MacroBatch {
            map: &map,
            guidance: &guidance,
            rows: &rows,
            obs: &obs,
            step: 0,
            workers: None,
        };
        let mut p = LearnedPolicy::load_default(4).unwrap();
        let (mut out, mut prefs) = ([MacroAction::Up; 4], [[0.0; ACTIONS]; 4]);
        for _ in 0..2 {
            p.rank_except(&batch, &mut out, &mut prefs, &|r| r.agv == 1);
        }
        assert_eq!(p.network_rows(), 1, "only AGV 0 ran the network");
        assert_eq!(out[1..], [MacroAction::Stay; 3]);
        for agv in [1, 2] {
            let (h, c) = p.table.get(agv);
            assert!(h.iter().chain(c).all(|&v| v == 0.0), "AGV {agv} held");
        }
        let mut alone = LearnedPolicy::load_default(4).unwrap();
        let mut one = [MacroAction::Stay];
        for _ in 0..2 {
            alone
                .decide_rows(&[0], &obs[..OBS_LEN], &masks[..1], &mut one)
                .unwrap();
        }
        assert_eq!(out[0], one[0]);
        for (k, &l) in alone.net().logits(0).iter().enumerate() {
            let want = if masks[0][k] { l } else { f32::NEG_INFINITY };
            assert_eq!(prefs[0][k], want, "action {k}");
        }
        assert_eq!(p.table.get(0), alone.table.get(0), "AGV 0 advanced twice");
    }

    #[test]
    fn sr1_runs_on_small_maps() {
        let mut p = LearnedPolicy::load_default(16).unwrap();
        let r = eval::single_agent_success(&mut p, 12, 0.1, 20, 3).unwrap();
        assert_eq!(r.episodes, 20);
        assert!(r.successes <= 20);
        assert!(r.success_rate >= 0.5, "{r:?}");
        assert!(r.steps_ratio >= 1.0 - 1e-9, "{r:?}");
        assert!(eval::single_agent_success(&mut p, 12, 0.1, 0, 3).is_err());
        assert!(eval::single_agent_success(&mut p, 0, 0.1, 5, 3).is_err());
    }
}
