//! The two clocks of the real-time loop: lockstep (step `t` runs once every
//! live driver reported step `t`) and wall clock (a fixed HR-step period
//! from a WaitSet interval; a driver that has not reported is not waited
//! for: its AGVs keep their last known states and its vehicles' watchdogs
//! brake).

use std::time::Duration;

/// When a control step runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// Step `t` runs as soon as every live driver has reported step `t`.
    Lockstep,
    /// Step `t` runs at every tick of this period, with the newest frames.
    WallClock {
        /// HR-step period.
        period: Duration,
    },
}

impl Clock {
    /// Default HR-step period of the wall clock.
    pub const DEFAULT_PERIOD: Duration = Duration::from_millis(100);

    /// The period of the HR-step: the configured one for the wall clock,
    /// the default one (used as the latency deadline) for lockstep.
    pub fn period(&self) -> Duration {
        match self {
            Clock::Lockstep => Clock::DEFAULT_PERIOD,
            Clock::WallClock { period } => *period,
        }
    }

    /// Short label: `lockstep` or `wall:<ms>`.
    pub fn label(&self) -> String {
        match self {
            Clock::Lockstep => "lockstep".into(),
            Clock::WallClock { period } => format!("wall:{}", period.as_millis()),
        }
    }
}

impl std::str::FromStr for Clock {
    type Err = String;
    /// `lockstep`, `wall` (100 ms) or `wall:<ms>`.
    fn from_str(s: &str) -> Result<Clock, String> {
        match s {
            "lockstep" => Ok(Clock::Lockstep),
            "wall" => Ok(Clock::WallClock {
                period: Clock::DEFAULT_PERIOD,
            }),
            _ => {
                let ms = s
                    .strip_prefix("wall:")
                    .and_then(|ms| ms.parse::<u64>().ok())
                    .filter(|&ms| ms > 0)
                    .ok_or_else(|| {
                        format!("bad clock {s:?}: expected lockstep, wall or wall:<ms> (ms > 0)")
                    })?;
                Ok(Clock::WallClock {
                    period: Duration::from_millis(ms),
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_clocks() {
        assert_eq!("lockstep".parse::<Clock>(), Ok(Clock::Lockstep));
        assert_eq!(
            "wall:20".parse::<Clock>(),
            Ok(Clock::WallClock {
                period: Duration::from_millis(20)
            })
        );
        assert_eq!(
            "wall".parse::<Clock>().unwrap().period(),
            Clock::DEFAULT_PERIOD
        );
        assert!("wall:0".parse::<Clock>().is_err());
        assert!("fast".parse::<Clock>().is_err());
    }
}
