//! Fault layer between controller commands and vehicle integration (paper,
//! "Random Map Testing" and "Warehouse Lifelong Task Testing": the
//! OHSMD-10% setting, where 10% of the AGVs are delayed or halt for random
//! spells).
//!
//! A fraction of the fleet is picked (seeded); half of them (alternating
//! after a shuffle) are *halters*, the other half *delayers*. Each faulty
//! AGV enters a spell with probability `onset` per HR-step while not in one;
//! a spell lasts a uniform number of HR-steps in `spell_min..=spell_max`.
//!
//! - A **halter** in its spell gets its commands replaced by STOP: it brakes
//!   to the first grid center it can stop at (never past its claim limit,
//!   which the integrator enforces) and holds there with
//!   `state_flags::FAULT` set, so the controller treats it as an obstacle.
//!   The flag is cleared when the spell ends.
//! - A **delayer** in its spell executes every new move late: at rest on a
//!   grid center it ignores start commands for `delay_steps` HR-steps before
//!   it follows one. Staying at rest inside its own claim is always safe.
//!
//! Faults only ever make a vehicle stop earlier or start later, never move
//! where it was not allowed to.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shm_types::{AgvCommand, AgvState, command_flags, state_flags};

/// Parameters of the fault layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultConfig {
    /// Fraction of the fleet that is faulty (0..=1).
    pub fraction: f64,
    /// Seed of the choice of faulty AGVs and of their spells.
    pub seed: u64,
    /// Probability per HR-step that a faulty AGV not in a spell starts one.
    pub onset: f64,
    /// Shortest spell, HR-steps.
    pub spell_min: u32,
    /// Longest spell, HR-steps.
    pub spell_max: u32,
    /// HR-steps a delayer waits before each new move during a spell.
    pub delay_steps: u32,
}

impl FaultConfig {
    /// Defaults for a faulty fraction: a spell every ~200 HR-steps on
    /// average, lasting 20..=100 HR-steps; delays of 10 HR-steps per move.
    pub fn with_fraction(fraction: f64, seed: u64) -> FaultConfig {
        FaultConfig {
            fraction,
            seed,
            onset: 0.005,
            spell_min: 20,
            spell_max: 100,
            delay_steps: 10,
        }
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), FaultError> {
        if !(0.0..=1.0).contains(&self.fraction) {
            return Err(FaultError::Fraction(self.fraction.to_string()));
        }
        if !(0.0..=1.0).contains(&self.onset) {
            return Err(FaultError::Onset(self.onset));
        }
        if self.spell_min == 0 || self.spell_min > self.spell_max {
            return Err(FaultError::Spell(self.spell_min, self.spell_max));
        }
        Ok(())
    }
}

/// Bad fault parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultError {
    /// Not a percentage in 0..=100 (or fraction in 0..=1).
    #[error("fault fraction `{0}` is not a percentage 0%..100% (e.g. `10%`) or a fraction 0..1")]
    Fraction(String),
    /// Onset probability outside 0..=1.
    #[error("fault onset probability {0} is not in 0..=1")]
    Onset(f64),
    /// Empty spell range.
    #[error("fault spells must last 1 <= min ({0}) <= max ({1}) HR-steps")]
    Spell(u32, u32),
}

/// Parses `10%` (percentage) or `0.1` (fraction) into a fraction.
pub fn parse_fraction(text: &str) -> Result<f64, FaultError> {
    let bad = || FaultError::Fraction(text.to_string());
    let t = text.trim();
    let value = match t.strip_suffix('%') {
        Some(p) => p.trim().parse::<f64>().map_err(|_| bad())? / 100.0,
        None => t.parse::<f64>().map_err(|_| bad())?,
    };
    if value.is_finite() && (0.0..=1.0).contains(&value) {
        Ok(value)
    } else {
        Err(bad())
    }
}

/// What kind of fault an AGV has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// Never faulty.
    Healthy,
    /// Halts for spells.
    Halter,
    /// Executes moves late during spells.
    Delayer,
}

/// Counts of what the fault layer did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FaultStats {
    /// Faulty AGVs.
    pub faulty: usize,
    /// Spells started.
    pub spells: u64,
    /// AGV-HR-steps spent halted with the FAULT flag.
    pub halted_steps: u64,
    /// Start commands ignored by delayers.
    pub delayed_starts: u64,
}

/// The seeded fault layer of one episode.
#[derive(Debug, Clone)]
pub struct FaultLayer {
    config: FaultConfig,
    kinds: Vec<FaultKind>,
    spell_left: Vec<u32>,
    in_spell: Vec<bool>,
    waited: Vec<u32>,
    flagged: Vec<bool>,
    rng: ChaCha8Rng,
    stats: FaultStats,
}

impl FaultLayer {
    /// Picks the faulty AGVs of a fleet of `agents`. The config should have
    /// passed [`FaultConfig::validate`]; out-of-range values are clamped.
    pub fn new(config: FaultConfig, agents: usize) -> FaultLayer {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0xFA17_FA17);
        let faulty =
            ((config.fraction.clamp(0.0, 1.0) * agents as f64).round() as usize).min(agents);
        let mut ids: Vec<usize> = (0..agents).collect();
        ids.shuffle(&mut rng);
        let mut kinds = vec![FaultKind::Healthy; agents];
        for (k, &i) in ids[..faulty].iter().enumerate() {
            kinds[i] = if k % 2 == 0 {
                FaultKind::Halter
            } else {
                FaultKind::Delayer
            };
        }
        FaultLayer {
            config,
            kinds,
            spell_left: vec![0; agents],
            in_spell: vec![false; agents],
            waited: vec![0; agents],
            flagged: vec![false; agents],
            rng,
            stats: FaultStats {
                faulty,
                ..FaultStats::default()
            },
        }
    }

    /// The kind of fault of each AGV.
    pub fn kinds(&self) -> &[FaultKind] {
        &self.kinds
    }
    /// What the layer did so far.
    pub fn stats(&self) -> FaultStats {
        self.stats
    }

    /// Rewrites the commands for HR-step `step` of AGVs in a spell.
    pub fn filter_commands(&mut self, _step: u64, states: &[AgvState], cmds: &mut [AgvCommand]) {
        for i in 0..self.kinds.len().min(states.len()).min(cmds.len()) {
            if self.kinds[i] == FaultKind::Healthy {
                continue;
            }
            self.advance_spell(i);
            match self.kinds[i] {
                FaultKind::Halter if self.in_spell[i] => force_stop(&states[i], &mut cmds[i]),
                FaultKind::Delayer => self.delay(i, &states[i], &mut cmds[i]),
                _ => {}
            }
        }
    }

    /// Sets FAULT on halted vehicles at rest, clears it after the spell.
    pub fn mark_states(&mut self, next: &mut [AgvState]) {
        for (i, s) in next.iter_mut().enumerate().take(self.kinds.len()) {
            if self.kinds[i] != FaultKind::Halter {
                continue;
            }
            let hold = self.in_spell[i] && s.velocity == 0 && s.at_grid_center();
            if hold {
                s.flags |= state_flags::FAULT;
                self.flagged[i] = true;
                self.stats.halted_steps += 1;
            } else if self.flagged[i] {
                s.flags &= !state_flags::FAULT;
                self.flagged[i] = false;
            }
        }
    }

    fn advance_spell(&mut self, i: usize) {
        if self.spell_left[i] == 0 && self.rng.random_bool(self.config.onset.clamp(0.0, 1.0)) {
            let (lo, hi) = (self.config.spell_min.max(1), self.config.spell_max);
            self.spell_left[i] = self.rng.random_range(lo..=hi.max(lo));
            self.stats.spells += 1;
        }
        self.in_spell[i] = self.spell_left[i] > 0;
        self.spell_left[i] = self.spell_left[i].saturating_sub(1);
    }

    fn delay(&mut self, i: usize, state: &AgvState, cmd: &mut AgvCommand) {
        let at_rest = state.velocity == 0 && state.at_grid_center();
        if !at_rest {
            self.waited[i] = 0;
            return;
        }
        let starting = cmd.target_velocity > 0 && cmd.flags & command_flags::STOP == 0;
        if self.in_spell[i] && starting && self.waited[i] < self.config.delay_steps {
            self.waited[i] += 1;
            self.stats.delayed_starts += 1;
            force_stop(state, cmd);
        }
    }
}

/// Turns a command into "stop at the first center you can, keep heading".
fn force_stop(state: &AgvState, cmd: &mut AgvCommand) {
    cmd.heading = state.heading;
    cmd.target_velocity = 0;
    cmd.flags |= command_flags::STOP;
    if state.velocity == 0 && state.at_grid_center() {
        cmd.advance_limit_node = state.last_node_id;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_percentages_and_fractions() {
        assert_eq!(parse_fraction("10%"), Ok(0.1));
        assert_eq!(parse_fraction("0.25"), Ok(0.25));
        assert!(parse_fraction("150%").is_err());
        assert!(parse_fraction("ten").is_err());
        assert!(parse_fraction("-1").is_err());
    }

    #[test]
    fn picks_the_requested_fraction() {
        let layer = FaultLayer::new(FaultConfig::with_fraction(0.1, 7), 200);
        let faulty = layer.kinds().iter().filter(|k| **k != FaultKind::Healthy);
        assert_eq!(faulty.count(), 20);
        assert_eq!(layer.stats().faulty, 20);
    }

    #[test]
    fn hirad_stays_collision_free_under_faults() {
        use crate::runner::{Episode, EpisodeLimits};
        use controller::dvc::{Controller, Scheduler};
        let spec = controller::map::spec::MapSpec::Random {
            size: 40,
            density: 0.1,
        };
        for (seed, sched) in [(1, Scheduler::Asy), (2, Scheduler::Alt)] {
            let mut sc = crate::scenario::build(&spec, None, 64, seed, 0).unwrap();
            let ctl = Controller::builder(sc.map.clone(), 64)
                .scheduler(sched)
                .build()
                .unwrap();
            let ep = Episode::new(ctl, &sc.starts, sc.workload.source(), true)
                .unwrap()
                .with_faults(FaultConfig::with_fraction(0.1, seed));
            let limits = EpisodeLimits {
                max_steps: 20_000,
                endurance_steps: 3_000,
            };
            let r = ep.run(limits).unwrap();
            assert!(r.safety.is_clean(), "seed {seed}: {:?}", r.safety);
            assert!(r.faults.spells > 0 && r.faults.faulty == 6);
        }
    }

    #[test]
    fn rejects_bad_configs() {
        let mut c = FaultConfig::with_fraction(0.1, 1);
        assert!(c.validate().is_ok());
        c.spell_min = 0;
        assert!(c.validate().is_err());
        c = FaultConfig::with_fraction(2.0, 1);
        assert!(c.validate().is_err());
    }
}
