//! Training of the Macro-RL-Routing policy (paper, appendix "Macro-RL-Routing
//! Training", table "Reward Setting"): single-agent worlds on random coarse
//! maps, a curriculum from 10 x 10 obstacle-free maps to 100 x 100 maps of
//! density 0.2 with the goal reward growing +5 -> +25 -> +55, invalid action
//! masking, gamma 0.9, and a hand-written actor-critic update. A shortest-path
//! expert warm-starts the policy by imitation (DAgger-style behaviour
//! cloning on the states the policy itself visits, as PRIMAL does), the
//! imitation term staying on as a regulariser.
//!
//! The `hirad-train` binary runs it; burn's autodiff is linked here only.

pub mod checkpoint;
pub mod env;
pub mod learner;
pub mod replay;
pub mod rollout;

use std::fs::OpenOptions;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use checkpoint::{Paths, Progress};
use controller::policy::learned::LearnedPolicy;
use controller::policy::learned::eval::{Sr1Report, single_agent_success};
use controller::policy::learned::fast::{FastError, FastNet};
use controller::policy::learned::model::PolicyConfig;
use env::WorldSpec;
use hr_model::map::MapError;
use learner::{Learner, LossWeights, Losses};
use replay::FailedWorlds;
use rollout::{Collector, EpisodeStats, Rollout};

/// Errors of a training run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A file could not be read or written.
    #[error("{0}")]
    Io(String),
    /// A world could not be generated.
    #[error(transparent)]
    Map(#[from] MapError),
    /// Weights could not be extracted.
    #[error(transparent)]
    Fast(#[from] FastError),
    /// Evaluation failed.
    #[error("evaluation: {0}")]
    Eval(String),
    /// Bad settings.
    #[error("invalid training settings: {0}")]
    Config(String),
}

/// One curriculum stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stage {
    /// Its worlds.
    pub world: WorldSpec,
    /// Updates before the stage may end.
    pub min_updates: u64,
    /// Updates after which the stage ends regardless.
    pub max_updates: u64,
    /// Greedy success rate that ends the stage after `min_updates`.
    pub target: f64,
    /// Probability that a step follows the expert.
    pub expert_prob: f64,
}

/// A `--stage` that is not SIZE:DENSITY:AGV_DENSITY:GOAL_REWARD:MAX_UPDATES.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bad --stage {0:?}: want SIZE:DENSITY:AGV_DENSITY:GOAL_REWARD:MAX_UPDATES")]
pub struct StageError(pub String);

impl std::str::FromStr for Stage {
    type Err = StageError;
    /// `SIZE:DENSITY:AGV_DENSITY:GOAL_REWARD:MAX_UPDATES`; the stage may end
    /// after a tenth of its updates (at most 300) once SR1 reaches 0.97.
    fn from_str(s: &str) -> Result<Stage, StageError> {
        let bad = || StageError(s.to_string());
        let f: Vec<&str> = s.split(':').collect();
        if f.len() != 5 {
            return Err(bad());
        }
        let max_updates: u64 = f[4].parse().map_err(|_| bad())?;
        Ok(Stage {
            world: WorldSpec {
                size: f[0].parse().map_err(|_| bad())?,
                density: f[1].parse().map_err(|_| bad())?,
                agv_density: f[2].parse().map_err(|_| bad())?,
                goal_reward: f[3].parse().map_err(|_| bad())?,
            },
            min_updates: (max_updates / 10).min(300),
            max_updates,
            target: 0.97,
            expert_prob: 0.0,
        })
    }
}

/// The default curriculum: size, obstacle density, other-AGV density, goal
/// reward.
pub fn default_stages() -> Vec<Stage> {
    let s = |size, density, agv_density, goal_reward, min, max, expert_prob| Stage {
        world: WorldSpec {
            size,
            density,
            agv_density,
            goal_reward,
        },
        min_updates: min,
        max_updates: max,
        target: 0.97,
        expert_prob,
    };
    vec![
        s(10, 0.0, 0.0, 5.0, 100, 1_000, 0.2),
        s(20, 0.1, 0.02, 5.0, 200, 2_000, 0.1),
        s(40, 0.1, 0.03, 25.0, 300, 3_000, 0.0),
        s(40, 0.2, 0.03, 25.0, 300, 4_000, 0.0),
        s(70, 0.2, 0.03, 55.0, 300, 4_000, 0.0),
        s(100, 0.2, 0.03, 55.0, 0, u64::MAX, 0.0),
    ]
}

/// Settings of a run.
#[derive(Debug, Clone)]
pub struct TrainConfig {
    /// Checkpoint and log directory.
    pub out: PathBuf,
    /// Continue from the checkpoint in `out`.
    pub resume: bool,
    /// Start from this network (burnpack) with a fresh optimiser, unless
    /// resuming.
    pub init: Option<PathBuf>,
    /// Wall-clock budget of this run, minutes.
    pub minutes: f64,
    /// Stop after this many updates in total.
    pub max_updates: u64,
    /// Seed.
    pub seed: u64,
    /// Parallel worlds.
    pub lanes: usize,
    /// Of which act greedily.
    pub greedy_lanes: usize,
    /// Decisions per lane per update.
    pub horizon: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Discount factor.
    pub gamma: f32,
    /// Loss coefficients.
    pub loss: LossWeights,
    /// Extra imitation weight of steps from revisited grids.
    pub loop_weight: f32,
    /// Share of new episodes that replay a world a greedy lane failed.
    pub replay_share: f64,
    /// Failed worlds kept for replay.
    pub replay_capacity: usize,
    /// Curriculum.
    pub stages: Vec<Stage>,
    /// Updates between log lines.
    pub log_every: u64,
    /// Updates between SR1 evaluations on the last stage.
    pub eval_every: u64,
    /// Episodes per SR1 evaluation.
    pub eval_episodes: usize,
    /// Where to copy the best network at the end.
    pub ship: Option<PathBuf>,
}

impl TrainConfig {
    /// Defaults writing to `out`.
    pub fn new(out: PathBuf) -> TrainConfig {
        TrainConfig {
            out,
            resume: false,
            init: None,
            minutes: 55.0,
            max_updates: u64::MAX,
            seed: 1,
            lanes: 64,
            greedy_lanes: 32,
            horizon: 32,
            lr: 1e-3,
            gamma: 0.9,
            loss: LossWeights {
                bc: 1.0,
                pg: 0.05,
                vf: 0.02,
                ent: 0.001,
            },
            loop_weight: 0.0,
            replay_share: 0.0,
            replay_capacity: 256,
            stages: default_stages(),
            log_every: 50,
            eval_every: 400,
            eval_episodes: 300,
            ship: None,
        }
    }

    fn check(&self) -> Result<(), TrainError> {
        if self.stages.is_empty() || self.lanes == 0 || self.horizon == 0 {
            return Err(TrainError::Config("need stages, lanes and horizon".into()));
        }
        if !(0.0..=1.0).contains(&self.replay_share) {
            return Err(TrainError::Config(format!(
                "replay share {} is not in [0, 1]",
                self.replay_share
            )));
        }
        if self.greedy_lanes > self.lanes {
            return Err(TrainError::Config("more greedy lanes than lanes".into()));
        }
        Ok(())
    }
}

/// What a run ends with.
#[derive(Debug, Clone, Copy)]
pub struct TrainSummary {
    /// Final progress.
    pub progress: Progress,
    /// SR1 of the best network on the last stage's worlds (if evaluated).
    pub best: Option<Sr1Report>,
}

/// Score of an SR1 report for picking the best checkpoint: success rate
/// first, path length second.
pub fn score(r: &Sr1Report) -> f64 {
    r.success_rate - 0.1 * (r.steps_ratio - 1.0).max(0.0)
}

struct Run {
    cfg: TrainConfig,
    paths: Paths,
    learner: Learner,
    collector: Collector,
    rollout: Rollout,
    progress: Progress,
    window: EpisodeStats,
    losses: Vec<Losses>,
    best: Option<Sr1Report>,
    log: std::fs::File,
    bar: ProgressBar,
}

/// Runs (or resumes) training.
pub fn train(cfg: TrainConfig) -> Result<TrainSummary, TrainError> {
    cfg.check()?;
    let mut run = Run::start(cfg)?;
    run.main_loop()?;
    run.finish()
}

impl Run {
    fn start(cfg: TrainConfig) -> Result<Run, TrainError> {
        let paths = Paths::new(&cfg.out);
        std::fs::create_dir_all(&cfg.out)
            .map_err(|e| TrainError::Io(format!("{}: {e}", cfg.out.display())))?;
        let dev = Device::flex().autodiff();
        dev.seed(cfg.seed);
        let net_cfg = PolicyConfig::new();
        let mut learner = Learner::new(net_cfg.init(&dev), dev.clone(), 1.0);
        let mut progress = Progress::default();
        if cfg.resume {
            let optim = learner.optim().clone();
            let (model, optim, p) = checkpoint::load(&paths, &dev, optim)?;
            learner = Learner::new(model, dev.clone(), 1.0);
            learner.set_optim(optim);
            progress = p;
        } else if let Some(path) = &cfg.init {
            let model = checkpoint::load_net(path, &dev)
                .map_err(|e| TrainError::Io(format!("--init {e}")))?;
            learner = Learner::new(model, dev.clone(), 1.0);
        }
        progress.stage = progress.stage.min(cfg.stages.len() - 1);
        let stage = cfg.stages[progress.stage];
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ progress.updates.wrapping_mul(0x9E37));
        let fast = FastNet::new(learner.fast_weights()?, cfg.lanes);
        let failed = FailedWorlds::new(cfg.replay_capacity, cfg.replay_share);
        let collector =
            Collector::new(fast, stage.world, cfg.lanes, cfg.greedy_lanes, failed, rng)?;
        let rollout = Rollout::new(cfg.horizon, cfg.lanes, net_cfg.hidden);
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&paths.log)
            .map_err(|e| TrainError::Io(format!("{}: {e}", paths.log.display())))?;
        let bar = ProgressBar::new((cfg.minutes * 60.0) as u64);
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len}s {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        let mut run = Run {
            cfg,
            paths,
            learner,
            collector,
            rollout,
            progress,
            window: EpisodeStats::default(),
            losses: Vec::new(),
            best: None,
            log,
            bar,
        };
        run.say(&format!(
            "start: stage {} updates {} resume {} init {:?} lanes {} horizon {} seed {} lr {} loss {:?} loop weight {} replay {} of {}",
            run.progress.stage,
            run.progress.updates,
            run.cfg.resume,
            run.cfg.init,
            run.cfg.lanes,
            run.cfg.horizon,
            run.cfg.seed,
            run.cfg.lr,
            run.cfg.loss,
            run.cfg.loop_weight,
            run.cfg.replay_share,
            run.cfg.replay_capacity
        ));
        Ok(run)
    }

    fn say(&mut self, line: &str) {
        self.bar.println(line);
        let _ = writeln!(self.log, "{line}");
    }

    fn stage(&self) -> Stage {
        self.cfg.stages[self.progress.stage]
    }

    fn last_stage(&self) -> bool {
        self.progress.stage + 1 == self.cfg.stages.len()
    }

    fn main_loop(&mut self) -> Result<(), TrainError> {
        let t0 = Instant::now();
        let base = self.progress.seconds;
        let budget = self.cfg.minutes * 60.0;
        let mut last_save = 0.0;
        while t0.elapsed().as_secs_f64() < budget && self.progress.updates < self.cfg.max_updates {
            let frac = t0.elapsed().as_secs_f64() / budget.max(1e-9);
            self.one_update(cosine_lr(self.cfg.lr, frac))?;
            let elapsed = t0.elapsed().as_secs_f64();
            self.progress.seconds = base + elapsed;
            self.bar.set_position(elapsed as u64);
            if self.progress.updates.is_multiple_of(self.cfg.log_every) {
                self.log_line();
                self.maybe_advance()?;
                self.window = EpisodeStats::default();
            }
            if self.last_stage()
                && self
                    .progress
                    .stage_updates
                    .is_multiple_of(self.cfg.eval_every)
            {
                self.evaluate()?;
            }
            if elapsed - last_save > 120.0 {
                self.save()?;
                last_save = elapsed;
            }
        }
        Ok(())
    }

    fn one_update(&mut self, lr: f64) -> Result<(), TrainError> {
        let stage = self.stage();
        self.collector
            .collect(&mut self.rollout, stage.expert_prob, self.cfg.loop_weight)?;
        self.rollout.compute_returns(self.cfg.gamma);
        let l = self.learner.update(&self.rollout, self.cfg.loss, lr);
        self.losses.push(l);
        let fast = FastNet::new(self.learner.fast_weights()?, self.cfg.lanes);
        self.collector.set_net(fast);
        let s = self.collector.stats.take();
        add_stats(&mut self.window, &s);
        self.progress.updates += 1;
        self.progress.stage_updates += 1;
        Ok(())
    }

    fn log_line(&mut self) {
        let n = self.losses.len().max(1) as f32;
        let mean = |f: fn(&Losses) -> f32| self.losses.iter().map(f).sum::<f32>() / n;
        let w = self.window;
        let line = format!(
            "stage {} size {} dens {} | upd {} ({} in stage) {:.0}s | greedy SR {:.3} ({} eps) steps {:.1} ratio {:.3} | sampled SR {:.3} | replayed {} solved {} kept {} | loss {:.4} bc {:.4} pg {:.4} v {:.3} H {:.3} agree {:.3}",
            self.progress.stage,
            self.stage().world.size,
            self.stage().world.density,
            self.progress.updates,
            self.progress.stage_updates,
            self.progress.seconds,
            w.greedy_rate(),
            w.greedy,
            w.greedy_mean_steps(),
            w.greedy_ratio(),
            w.sampled_rate(),
            w.replayed,
            w.replayed_success,
            self.collector.failed_worlds(),
            mean(|l| l.total),
            mean(|l| l.bc),
            mean(|l| l.pg),
            mean(|l| l.value),
            mean(|l| l.entropy),
            mean(|l| l.agree),
        );
        self.bar.set_message(format!(
            "stage {} SR {:.3} ratio {:.3}",
            self.progress.stage,
            w.greedy_rate(),
            w.greedy_ratio()
        ));
        self.say(&line);
        self.losses.clear();
    }

    fn maybe_advance(&mut self) -> Result<(), TrainError> {
        if self.last_stage() {
            return Ok(());
        }
        let st = self.stage();
        let ready = self.progress.stage_updates >= st.min_updates
            && self.window.greedy >= 100
            && self.window.greedy_rate() >= st.target;
        if !(ready || self.progress.stage_updates >= st.max_updates) {
            return Ok(());
        }
        let r = self.sr1(st.world.size, st.world.density, 100)?;
        self.say(&format!(
            "stage {} done after {} updates: SR1 {:.3} steps {:.1} shortest {:.1} ratio {:.3}",
            self.progress.stage,
            self.progress.stage_updates,
            r.success_rate,
            r.mean_steps,
            r.mean_shortest,
            r.steps_ratio
        ));
        self.progress.stage += 1;
        self.progress.stage_updates = 0;
        self.window = EpisodeStats::default();
        self.collector.set_spec(self.stage().world);
        self.save()
    }

    fn sr1(&self, size: u32, density: f64, episodes: usize) -> Result<Sr1Report, TrainError> {
        let mut policy = LearnedPolicy::from_weights(self.learner.fast_weights()?, 64)
            .map_err(|e| TrainError::Eval(e.to_string()))?;
        single_agent_success(&mut policy, size, density, episodes, 0xE7A1)
            .map_err(|e| TrainError::Eval(e.to_string()))
    }

    fn evaluate(&mut self) -> Result<(), TrainError> {
        let w = self.stage().world;
        let r = self.sr1(w.size, w.density, self.cfg.eval_episodes)?;
        let s = score(&r);
        let better = !self.paths.best.exists() || s > self.progress.best;
        self.say(&format!(
            "eval at update {}: SR1 {:.4} ({} / {}) steps {:.2} shortest {:.2} ratio {:.4} score {:.4}{}",
            self.progress.updates,
            r.success_rate,
            r.successes,
            r.episodes,
            r.mean_steps,
            r.mean_shortest,
            r.steps_ratio,
            s,
            if better { " (best)" } else { "" }
        ));
        if better {
            self.best = Some(r);
            self.progress.best = s;
            self.save_best(&r)?;
        }
        self.window = EpisodeStats::default();
        Ok(())
    }

    fn save_best(&self, r: &Sr1Report) -> Result<(), TrainError> {
        let Some(net) = self.learner.inference_net() else {
            return Ok(());
        };
        checkpoint::save_net(&net, &self.paths.best)?;
        let text = format!(
            "updates={}\nseconds={:.0}\nsize={}\ndensity={}\nepisodes={}\nsuccess_rate={}\nmean_steps={}\nmean_shortest={}\nsteps_ratio={}\n",
            self.progress.updates,
            self.progress.seconds,
            self.stage().world.size,
            self.stage().world.density,
            r.episodes,
            r.success_rate,
            r.mean_steps,
            r.mean_shortest,
            r.steps_ratio
        );
        std::fs::write(&self.paths.best_report, text)
            .map_err(|e| TrainError::Io(format!("{}: {e}", self.paths.best_report.display())))
    }

    fn save(&mut self) -> Result<(), TrainError> {
        if let Some(model) = self.learner.model() {
            checkpoint::save(&self.paths, model, self.learner.optim(), &self.progress)?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<TrainSummary, TrainError> {
        self.save()?;
        if self.last_stage() {
            self.evaluate()?;
        }
        self.bar.finish_and_clear();
        if let Some(ship) = &self.cfg.ship {
            let src = if self.paths.best.exists() {
                &self.paths.best
            } else {
                &self.paths.model
            };
            std::fs::copy(src, ship).map_err(|e| {
                TrainError::Io(format!("{} -> {}: {e}", src.display(), ship.display()))
            })?;
            let line = format!("shipped {} to {}", src.display(), ship.display());
            self.say(&line);
        }
        Ok(TrainSummary {
            progress: self.progress,
            best: self.best,
        })
    }
}

/// Cosine decay of the learning rate over the run, down to 5 %.
fn cosine_lr(lr: f64, frac: f64) -> f64 {
    let f = frac.clamp(0.0, 1.0);
    lr * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * f).cos()))
}

fn add_stats(acc: &mut EpisodeStats, s: &EpisodeStats) {
    acc.greedy += s.greedy;
    acc.greedy_success += s.greedy_success;
    acc.greedy_steps += s.greedy_steps;
    acc.greedy_shortest += s.greedy_shortest;
    acc.sampled += s.sampled;
    acc.sampled_success += s.sampled_success;
    acc.replayed += s.replayed;
    acc.replayed_success += s.replayed_success;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replay_share_outside_zero_to_one_is_refused_by_name() {
        for share in [-0.1, 1.5, f64::NAN] {
            let mut cfg = TrainConfig::new(PathBuf::from("unused"));
            cfg.replay_share = share;
            let e = cfg.check().unwrap_err().to_string();
            assert!(e.contains("replay share"), "{e}");
        }
        let mut cfg = TrainConfig::new(PathBuf::from("unused"));
        cfg.replay_share = 0.25;
        assert!(cfg.check().is_ok());
    }
}
