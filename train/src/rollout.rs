//! Experience collection for the actor-critic update (paper, appendix
//! "Macro-RL-Routing Training"): `lanes` single-agent worlds stepped in
//! lock-step for `horizon` decisions with the allocation-free forward pass,
//! recording observations, masks, expert labels, actions, rewards and the
//! LSTM state at the start of the segment (truncated back-propagation).
//!
//! Lanes below `greedy_lanes` act greedily (the inference behaviour, so the
//! imitation term sees the states the deployed policy visits, as in DAgger);
//! the others sample from the policy, and with probability `expert_prob` a
//! step follows the expert instead. Worlds a greedy lane failed come back
//! ([`FailedWorlds`]); their episodes train but are not counted in the
//! stats, which stay those of fresh worlds.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::env::{TrainEnv, WorldSpec};
use super::replay::FailedWorlds;
use controller::observe::OBS_LEN;
use controller::policy::learned::fast::{FastNet, StateTable, masked_argmax};
use controller::policy::{ACTIONS, MacroAction};
use hr_model::map::MapError;

/// One segment of experience, index `t * lanes + lane`.
#[derive(Debug, Clone)]
pub struct Rollout {
    /// Decisions per lane.
    pub horizon: usize,
    /// Parallel worlds.
    pub lanes: usize,
    /// LSTM hidden size.
    pub hidden: usize,
    /// Observations.
    pub obs: Vec<f32>,
    /// Valid-action masks.
    pub valid: Vec<bool>,
    /// Expert-optimal actions.
    pub opt: Vec<bool>,
    /// Actions taken.
    pub action: Vec<u8>,
    /// Rewards.
    pub reward: Vec<f32>,
    /// Episode ended after the step.
    pub done: Vec<bool>,
    /// 0 where the LSTM state was reset before the step, else 1.
    pub keep: Vec<f32>,
    /// The action was sampled from the policy (policy-gradient term).
    pub sampled: Vec<bool>,
    /// Weight of the imitation term (higher on revisited grids).
    pub weight: Vec<f32>,
    /// Critic values at collection.
    pub value: Vec<f32>,
    /// Discounted returns (filled by [`Rollout::compute_returns`]).
    pub returns: Vec<f32>,
    /// Value of the state after the segment (0 when it ended).
    pub bootstrap: Vec<f32>,
    /// LSTM h at the segment start, `lanes * hidden`.
    pub h0: Vec<f32>,
    /// LSTM c at the segment start.
    pub c0: Vec<f32>,
}

impl Rollout {
    /// Buffers for `horizon` x `lanes` decisions.
    pub fn new(horizon: usize, lanes: usize, hidden: usize) -> Rollout {
        let n = horizon * lanes;
        Rollout {
            horizon,
            lanes,
            hidden,
            obs: vec![0.0; n * OBS_LEN],
            valid: vec![false; n * ACTIONS],
            opt: vec![false; n * ACTIONS],
            action: vec![0; n],
            reward: vec![0.0; n],
            done: vec![false; n],
            keep: vec![1.0; n],
            sampled: vec![false; n],
            weight: vec![1.0; n],
            value: vec![0.0; n],
            returns: vec![0.0; n],
            bootstrap: vec![0.0; lanes],
            h0: vec![0.0; lanes * hidden],
            c0: vec![0.0; lanes * hidden],
        }
    }

    /// n-step discounted returns with bootstrap.
    pub fn compute_returns(&mut self, gamma: f32) {
        for lane in 0..self.lanes {
            let mut r = self.bootstrap[lane];
            for t in (0..self.horizon).rev() {
                let k = t * self.lanes + lane;
                if self.done[k] {
                    r = 0.0;
                }
                r = self.reward[k] + gamma * r;
                self.returns[k] = r;
            }
        }
    }
}

/// Finished-episode counters since the last [`EpisodeStats::take`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EpisodeStats {
    /// Episodes finished by greedy lanes.
    pub greedy: u32,
    /// Of those, reached the goal.
    pub greedy_success: u32,
    /// Steps of the successful greedy episodes.
    pub greedy_steps: u64,
    /// Shortest paths of the successful greedy episodes.
    pub greedy_shortest: u64,
    /// Episodes finished by sampling lanes.
    pub sampled: u32,
    /// Of those, reached the goal.
    pub sampled_success: u32,
    /// Episodes on replayed failed worlds (not in the counts above).
    pub replayed: u32,
    /// Of those, reached the goal.
    pub replayed_success: u32,
}

impl EpisodeStats {
    /// Greedy success rate (0 without episodes).
    pub fn greedy_rate(&self) -> f64 {
        f64::from(self.greedy_success) / f64::from(self.greedy.max(1))
    }
    /// Sampling success rate.
    pub fn sampled_rate(&self) -> f64 {
        f64::from(self.sampled_success) / f64::from(self.sampled.max(1))
    }
    /// Greedy steps over shortest path.
    pub fn greedy_ratio(&self) -> f64 {
        self.greedy_steps as f64 / self.greedy_shortest.max(1) as f64
    }
    /// Mean greedy steps of successful episodes.
    pub fn greedy_mean_steps(&self) -> f64 {
        self.greedy_steps as f64 / f64::from(self.greedy_success.max(1))
    }
    /// Returns the counters and zeroes them.
    pub fn take(&mut self) -> EpisodeStats {
        std::mem::take(self)
    }
}

/// The worlds, the evaluator and the per-lane LSTM states.
pub struct Collector {
    envs: Vec<TrainEnv>,
    fresh: Vec<bool>,
    replaying: Vec<bool>,
    failed: FailedWorlds,
    net: FastNet,
    table: StateTable,
    spec: WorldSpec,
    greedy_lanes: usize,
    rng: ChaCha8Rng,
    lane_obs: Vec<f32>,
    lane_valid: Vec<[bool; ACTIONS]>,
    agvs: Vec<u32>,
    /// Episode counters.
    pub stats: EpisodeStats,
}

impl Collector {
    /// `lanes` worlds of `spec`; `failed` holds the worlds to replay.
    pub fn new(
        net: FastNet,
        spec: WorldSpec,
        lanes: usize,
        greedy_lanes: usize,
        failed: FailedWorlds,
        mut rng: ChaCha8Rng,
    ) -> Result<Collector, MapError> {
        let envs = (0..lanes)
            .map(|_| TrainEnv::new(&spec, &mut rng))
            .collect::<Result<Vec<_>, _>>()?;
        let hidden = net.hidden();
        Ok(Collector {
            envs,
            fresh: vec![true; lanes],
            replaying: vec![false; lanes],
            failed,
            net,
            table: StateTable::new(lanes, hidden),
            spec,
            greedy_lanes,
            rng,
            lane_obs: vec![0.0; lanes * OBS_LEN],
            lane_valid: vec![[false; ACTIONS]; lanes],
            agvs: (0..lanes as u32).collect(),
            stats: EpisodeStats::default(),
        })
    }

    /// Uses new weights from now on.
    pub fn set_net(&mut self, net: FastNet) {
        self.net = net;
    }

    /// Worlds of `spec` for every episode started from now on (failed
    /// worlds of the last spec are forgotten).
    pub fn set_spec(&mut self, spec: WorldSpec) {
        self.spec = spec;
        self.failed.clear();
    }

    /// Failed worlds waiting for replay.
    pub fn failed_worlds(&self) -> usize {
        self.failed.len()
    }

    /// Fills `ro` with one segment.
    /// `loop_weight` is added to the imitation weight of steps taken from a
    /// grid the AGV had visited before.
    pub fn collect(
        &mut self,
        ro: &mut Rollout,
        expert_prob: f64,
        loop_weight: f32,
    ) -> Result<(), MapError> {
        ro.h0.copy_from_slice(self.table_h());
        ro.c0.copy_from_slice(self.table_c());
        for t in 0..ro.horizon {
            self.observe_all(ro, t, loop_weight);
            self.forward(true);
            for lane in 0..self.envs.len() {
                self.act(ro, t, lane, expert_prob)?;
            }
        }
        self.bootstrap(ro);
        Ok(())
    }

    fn table_h(&self) -> &[f32] {
        self.table.get_all().0
    }
    fn table_c(&self) -> &[f32] {
        self.table.get_all().1
    }

    fn observe_all(&mut self, ro: &mut Rollout, t: usize, loop_weight: f32) {
        let lanes = self.envs.len();
        for lane in 0..lanes {
            let k = t * lanes + lane;
            ro.keep[k] = if self.fresh[lane] { 0.0 } else { 1.0 };
            if self.fresh[lane] {
                self.table.reset(lane);
                self.fresh[lane] = false;
            }
            let o = &mut self.lane_obs[lane * OBS_LEN..(lane + 1) * OBS_LEN];
            let valid = self.envs[lane].ep.observe(o);
            self.lane_valid[lane] = valid;
            ro.obs[k * OBS_LEN..(k + 1) * OBS_LEN].copy_from_slice(o);
            ro.valid[k * ACTIONS..(k + 1) * ACTIONS].copy_from_slice(&valid);
            let opt = self.envs[lane].expert(&valid);
            ro.weight[k] = if self.envs[lane].revisiting() {
                1.0 + loop_weight
            } else {
                1.0
            };
            ro.opt[k * ACTIONS..(k + 1) * ACTIONS].copy_from_slice(&opt);
        }
    }

    fn forward(&mut self, commit: bool) {
        // Sizes are consistent by construction, so this cannot fail.
        let r = self.net.forward(
            &self.lane_obs,
            &self.lane_valid,
            &self.agvs,
            &mut self.table,
            commit,
        );
        debug_assert!(r.is_ok());
    }

    fn act(
        &mut self,
        ro: &mut Rollout,
        t: usize,
        lane: usize,
        expert_prob: f64,
    ) -> Result<(), MapError> {
        let k = t * self.envs.len() + lane;
        let valid = self.lane_valid[lane];
        let opt: [bool; ACTIONS] = ro.opt[k * ACTIONS..(k + 1) * ACTIONS]
            .try_into()
            .unwrap_or([false; ACTIONS]);
        let greedy = lane < self.greedy_lanes;
        let (a, sampled) = if expert_prob > 0.0 && self.rng.random_bool(expert_prob.min(1.0)) {
            (pick(&opt, &mut self.rng), false)
        } else if greedy {
            (masked_argmax(self.net.logits(lane), &valid), false)
        } else {
            (sample(self.net.logits(lane), &valid, &mut self.rng), true)
        };
        ro.action[k] = a as u8;
        ro.sampled[k] = sampled;
        ro.value[k] = self.net.value(lane);
        let step = self.envs[lane].step(a);
        ro.reward[k] = step.reward;
        ro.done[k] = step.done;
        if step.done {
            self.record(lane, step.success, greedy);
            if greedy && !step.success {
                self.failed.failed(self.envs[lane].seed);
            }
            let draw = self.rng.random::<f64>();
            self.envs[lane] = match self.failed.next(draw) {
                Some(seed) => {
                    self.replaying[lane] = true;
                    TrainEnv::with_seed(&self.spec, seed, &mut self.rng)?
                }
                None => {
                    self.replaying[lane] = false;
                    TrainEnv::new(&self.spec, &mut self.rng)?
                }
            };
            self.fresh[lane] = true;
        }
        Ok(())
    }

    fn record(&mut self, lane: usize, success: bool, greedy: bool) {
        let ep = &self.envs[lane].ep;
        let s = &mut self.stats;
        if self.replaying[lane] {
            s.replayed += 1;
            s.replayed_success += u32::from(success);
        } else if greedy {
            s.greedy += 1;
            if success {
                s.greedy_success += 1;
                s.greedy_steps += u64::from(ep.steps);
                s.greedy_shortest += u64::from(ep.shortest);
            }
        } else {
            s.sampled += 1;
            s.sampled_success += u32::from(success);
        }
    }

    fn bootstrap(&mut self, ro: &mut Rollout) {
        let lanes = self.envs.len();
        for lane in 0..lanes {
            let o = &mut self.lane_obs[lane * OBS_LEN..(lane + 1) * OBS_LEN];
            self.lane_valid[lane] = self.envs[lane].ep.observe(o);
        }
        self.forward(false);
        for lane in 0..lanes {
            ro.bootstrap[lane] = if self.fresh[lane] {
                0.0
            } else {
                self.net.value(lane)
            };
        }
    }
}

/// A uniformly random action among the marked ones (Stay if none).
fn pick(set: &[bool; ACTIONS], rng: &mut ChaCha8Rng) -> MacroAction {
    let n = set.iter().filter(|&&s| s).count();
    if n == 0 {
        return MacroAction::Stay;
    }
    let mut j = rng.random_range(0..n);
    for (a, &s) in set.iter().enumerate() {
        if s {
            if j == 0 {
                return MacroAction::from_index(a);
            }
            j -= 1;
        }
    }
    MacroAction::Stay
}

/// Samples from the softmax of the logits over the valid actions.
fn sample(logits: &[f32], valid: &[bool; ACTIONS], rng: &mut ChaCha8Rng) -> MacroAction {
    let m = logits
        .iter()
        .zip(valid)
        .filter(|&(_, &v)| v)
        .map(|(&l, _)| l)
        .fold(f32::NEG_INFINITY, f32::max);
    let mut p = [0.0f32; ACTIONS];
    let mut sum = 0.0;
    for a in 0..ACTIONS {
        if valid[a] {
            p[a] = (logits[a] - m).exp();
            sum += p[a];
        }
    }
    if !(sum > 0.0 && sum.is_finite()) {
        return masked_argmax(logits, valid);
    }
    let mut u = rng.random::<f32>() * sum;
    for a in 0..ACTIONS {
        if valid[a] {
            if u < p[a] {
                return MacroAction::from_index(a);
            }
            u -= p[a];
        }
    }
    masked_argmax(logits, valid)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;
    use controller::policy::learned::fast::FastWeights;
    use controller::policy::learned::model::PolicyConfig;
    use rand::SeedableRng;
    use std::collections::HashSet;

    /// An untrained network fails most worlds; with every new episode a
    /// replay, the failed worlds come back (their seeds were seen before:
    /// fresh seeds are random 64-bit numbers) and are counted apart.
    #[test]
    fn failed_worlds_are_replayed_and_counted_apart() {
        let net = PolicyConfig::new().init(&Device::flex());
        let lanes = 4;
        let fast = FastNet::new(FastWeights::from_net(&net).unwrap(), lanes);
        let spec = WorldSpec {
            size: 12,
            density: 0.2,
            agv_density: 0.0,
            goal_reward: 5.0,
        };
        let mut c = Collector::new(
            fast,
            spec,
            lanes,
            lanes,
            FailedWorlds::new(16, 1.0),
            ChaCha8Rng::seed_from_u64(5),
        )
        .unwrap();
        let mut ro = Rollout::new(16, lanes, c.net.hidden());
        let mut seen = HashSet::new();
        let (mut replays, mut finished) = (0, 0);
        for _ in 0..40 {
            for (lane, env) in c.envs.iter().enumerate() {
                if c.replaying[lane] {
                    replays += 1;
                    assert!(
                        seen.contains(&env.seed),
                        "lane {lane} replays a world never run"
                    );
                }
                seen.insert(env.seed);
            }
            c.collect(&mut ro, 0.0, 0.0).unwrap();
            let s = c.stats.take();
            assert_eq!(s.sampled, 0, "every lane is greedy");
            finished += s.greedy + s.replayed;
        }
        assert!(
            finished > 0 && replays > 0,
            "{finished} episodes, {replays} replays"
        );
    }
}
