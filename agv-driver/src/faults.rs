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
//! - A **late** vehicle (only when `late_steps > 0`; then the faulty AGVs
//!   are split in thirds) executes every command `late_steps` HR-steps
//!   after the step it was meant for: a slow link or a busy vehicle
//!   computer. It follows old plans, so it is safe only because the
//!   controller keeps each granted path claimed for
//!   `command_latency_steps >= late_steps` (`controller::grants`).
//!
//! Halts and delays only ever make a vehicle stop earlier or start later;
//! a late vehicle still never passes the limit of the command it executes.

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
    /// When > 0, a third of the faulty AGVs are *late*: they execute every
    /// command this many HR-steps after it was meant for. The controller
    /// must be built with `command_latency_steps >= late_steps`.
    pub late_steps: u32,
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
            late_steps: 0,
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
        if self.late_steps > MAX_LATE_STEPS {
            return Err(FaultError::Late(self.late_steps));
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
    /// Lateness beyond what the controller can be configured to tolerate.
    #[error("late vehicles lag {0} HR-steps; at most {MAX_LATE_STEPS} are supported")]
    Late(u32),
    /// Vehicles lag more than the controller is told to tolerate.
    #[error(
        "--late {late} needs --command-latency >= {late} (now {latency}): the controller must keep granted paths claimed as long as a vehicle may lag"
    )]
    Untolerated {
        /// Vehicle lateness, HR-steps.
        late: u32,
        /// The controller's `command_latency_steps`.
        latency: u32,
    },
}

/// Late vehicles are safe only when the controller keeps granted paths
/// claimed at least as long as they lag.
pub fn check_tolerated(late: u32, command_latency: u32) -> Result<(), FaultError> {
    if late > command_latency {
        return Err(FaultError::Untolerated {
            late,
            latency: command_latency,
        });
    }
    Ok(())
}

/// Longest lateness of a late vehicle, HR-steps.
pub const MAX_LATE_STEPS: u32 = 100;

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
    /// Executes every command `late_steps` HR-steps late.
    Late,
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
    /// Commands executed late by late vehicles.
    pub late_commands: u64,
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
    late: LateLink,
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
        let sorts = if config.late_steps > 0 { 3 } else { 2 };
        let mut lateness = vec![0; agents];
        for (k, &i) in ids[..faulty].iter().enumerate() {
            kinds[i] = match k % sorts {
                0 => FaultKind::Halter,
                1 => FaultKind::Delayer,
                _ => FaultKind::Late,
            };
            if kinds[i] == FaultKind::Late {
                lateness[i] = config.late_steps;
            }
        }
        FaultLayer {
            config,
            kinds,
            spell_left: vec![0; agents],
            in_spell: vec![false; agents],
            waited: vec![0; agents],
            flagged: vec![false; agents],
            late: LateLink::new(&lateness),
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
    pub fn filter_commands(&mut self, step: u64, states: &[AgvState], cmds: &mut [AgvCommand]) {
        for i in 0..self.kinds.len().min(states.len()).min(cmds.len()) {
            if self.kinds[i] == FaultKind::Late {
                self.late.delay(i, step, &mut cmds[i]);
                self.stats.late_commands += 1;
                continue;
            }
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

/// A delay line per AGV: AGV i executes at step s the command the
/// controller sent for step `s - lateness[i]`, restamped (the vehicle
/// believes it is current). Before the first old command is due the vehicle
/// gets nothing usable and its watchdog holds it. Buffers are sized at
/// construction.
#[derive(Debug, Clone)]
pub struct LateLink {
    lateness: Vec<u32>,
    /// Start of AGV i's ring in `queue`.
    offset: Vec<usize>,
    queue: Vec<Option<AgvCommand>>,
}

impl LateLink {
    /// AGV i lags `lateness[i]` HR-steps (0: on time).
    pub fn new(lateness: &[u32]) -> LateLink {
        let mut offset = Vec::with_capacity(lateness.len());
        let mut total = 0;
        for &k in lateness {
            offset.push(total);
            total += k as usize;
        }
        LateLink {
            lateness: lateness.to_vec(),
            offset,
            queue: vec![None; total],
        }
    }

    /// Replaces `cmd` (meant for `step`) by the one meant for
    /// `step - lateness`, and queues `cmd`.
    pub fn delay(&mut self, agv: usize, step: u64, cmd: &mut AgvCommand) {
        let k = self.lateness[agv] as usize;
        if k == 0 {
            return;
        }
        let slot = self.offset[agv] + (step % k as u64) as usize;
        let due = self.queue[slot].replace(*cmd);
        *cmd = match due {
            // Only the command meant for exactly `step - k` (after skipped
            // steps the slot may hold an older one).
            Some(old) if old.step + k as u64 == step => AgvCommand { step, ..old },
            // Nothing due: a stale stamp trips the watchdog.
            _ => AgvCommand {
                step: step.wrapping_sub(1),
                ..*cmd
            },
        };
    }

    /// Applies [`LateLink::delay`] to a whole fleet.
    pub fn delay_all(&mut self, step: u64, cmds: &mut [AgvCommand]) {
        for (i, c) in cmds.iter_mut().enumerate().take(self.lateness.len()) {
            self.delay(i, step, c);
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
    fn late_link_delivers_each_command_k_steps_late() {
        let mut link = LateLink::new(&[0, 2]);
        let cmd = |step: u64| AgvCommand {
            step,
            target_velocity: step as u8,
            ..AgvCommand::default()
        };
        for s in 1..10u64 {
            let mut c = [cmd(s), cmd(s)];
            link.delay_all(s, &mut c);
            assert_eq!(c[0], cmd(s), "AGV 0 is on time");
            if s <= 2 {
                assert_ne!(c[1].step, s, "nothing due yet: stale, watchdog");
            } else {
                assert_eq!(c[1].step, s);
                assert_eq!(c[1].target_velocity, (s - 2) as u8, "the command of s-2");
            }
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
        c = FaultConfig::with_fraction(0.1, 1);
        c.late_steps = MAX_LATE_STEPS + 1;
        assert_eq!(c.validate(), Err(FaultError::Late(MAX_LATE_STEPS + 1)));
        assert_eq!(check_tolerated(2, 2), Ok(()));
        let e = check_tolerated(3, 1).unwrap_err();
        assert!(
            e.to_string()
                .contains("--late 3 needs --command-latency >= 3"),
            "{e}"
        );
    }
}
