//! The lines `agv-sim control` prints so that the demo can follow a run
//! (and account for one it kills): `progress <step>` and `checkpoint ...`
//! with the safety monitor's totals. Each has one `Display` (the
//! controller's side) and one `FromStr` (the demo's).

use crate::monitor::Counts;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The safety monitor's totals as a controller run reports them (the
/// field names are the report's JSON keys).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MonitorTotals {
    /// Colliding pairs, each pair once per step.
    pub collisions: u64,
    /// (AGV, kinematic rule) pairs broken.
    pub kinematic_violations: u64,
    /// AGV-steps with the center inside an obstacle grid.
    pub obstacle_hits: u64,
    /// AGV-steps with the center outside the map.
    pub off_map: u64,
    /// Pairs that came inside the site's clearance margin.
    #[serde(default)]
    pub clearance_violations: u64,
}

impl From<Counts> for MonitorTotals {
    fn from(c: Counts) -> MonitorTotals {
        MonitorTotals {
            collisions: c.collisions,
            kinematic_violations: c.kinematic_violations,
            obstacle_hits: c.obstacle_hits,
            off_map: c.off_map,
            clearance_violations: c.clearance,
        }
    }
}

impl std::ops::Add for MonitorTotals {
    type Output = MonitorTotals;
    fn add(self, o: MonitorTotals) -> MonitorTotals {
        MonitorTotals {
            collisions: self.collisions + o.collisions,
            kinematic_violations: self.kinematic_violations + o.kinematic_violations,
            obstacle_hits: self.obstacle_hits + o.obstacle_hits,
            off_map: self.off_map + o.off_map,
            clearance_violations: self.clearance_violations + o.clearance_violations,
        }
    }
}

impl std::iter::Sum for MonitorTotals {
    fn sum<I: Iterator<Item = MonitorTotals>>(it: I) -> MonitorTotals {
        it.fold(MonitorTotals::default(), |a, b| a + b)
    }
}

/// `progress <step>`: HR-steps done so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress(pub u64);

impl fmt::Display for Progress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "progress {}", self.0)
    }
}

/// What follows `word` and a space at the start of `line`.
fn after<'a>(line: &'a str, word: &str) -> Result<&'a str, String> {
    line.strip_prefix(word)
        .and_then(|rest| rest.strip_prefix(' '))
        .ok_or_else(|| format!("not a {word} line"))
}

impl FromStr for Progress {
    type Err = String;
    fn from_str(line: &str) -> Result<Progress, String> {
        let n = after(line, "progress")?;
        n.trim()
            .parse()
            .map(Progress)
            .map_err(|_| format!("bad progress step {n:?}"))
    }
}

/// `checkpoint step=.. collisions=.. kinematic=.. obstacle=.. off_map=..
/// clearance=.. completed=..`: printed at progress lines and whenever a monitor total
/// changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Checkpoint {
    /// HR-steps done.
    pub step: u64,
    /// Monitor totals of this controller run.
    pub totals: MonitorTotals,
    /// Tasks completed (journal history included).
    pub completed: u64,
}

impl fmt::Display for Checkpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let t = &self.totals;
        write!(
            f,
            "checkpoint step={} collisions={} kinematic={} obstacle={} off_map={} clearance={} completed={}",
            self.step,
            t.collisions,
            t.kinematic_violations,
            t.obstacle_hits,
            t.off_map,
            t.clearance_violations,
            self.completed
        )
    }
}

impl FromStr for Checkpoint {
    type Err = String;
    fn from_str(line: &str) -> Result<Checkpoint, String> {
        let rest = after(line, "checkpoint")?;
        let mut c = Checkpoint::default();
        let mut seen = 0;
        for kv in rest.split(' ') {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| format!("bad checkpoint field {kv:?}"))?;
            let v: u64 = v
                .parse()
                .map_err(|_| format!("bad checkpoint value {kv:?}"))?;
            let t = &mut c.totals;
            *match k {
                "step" => &mut c.step,
                "collisions" => &mut t.collisions,
                "kinematic" => &mut t.kinematic_violations,
                "obstacle" => &mut t.obstacle_hits,
                "off_map" => &mut t.off_map,
                "clearance" => &mut t.clearance_violations,
                "completed" => &mut c.completed,
                _ => return Err(format!("unknown checkpoint field {k:?}")),
            } = v;
            seen += 1;
        }
        if seen != 7 {
            return Err(format!("checkpoint has {seen} fields, expected 7"));
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_round_trip() {
        let c = Checkpoint {
            step: 120,
            totals: MonitorTotals {
                collisions: 1,
                kinematic_violations: 2,
                obstacle_hits: 3,
                off_map: 4,
                clearance_violations: 5,
            },
            completed: 17,
        };
        let line = c.to_string();
        assert_eq!(
            line,
            "checkpoint step=120 collisions=1 kinematic=2 obstacle=3 off_map=4 clearance=5 completed=17"
        );
        assert_eq!(line.parse::<Checkpoint>(), Ok(c));
        assert_eq!(
            Progress(40).to_string().parse::<Progress>(),
            Ok(Progress(40))
        );
        assert!("checkpoint step=1".parse::<Checkpoint>().is_err());
        assert!("progress 40".parse::<Checkpoint>().is_err());
    }
}
