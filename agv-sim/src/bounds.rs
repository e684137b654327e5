//! The bounds results are measured against: the fewest HR-steps of one AGV
//! alone on the empty map ([`hr_model::lower_bound`]). A one-shot fleet has
//! lower bounds of MS (the largest per-AGV bound) and FT (their sum). A
//! lifelong stream has an upper bound of the throughput: a task takes at
//! least the bound from its AGV's grid at issue to the pick-up plus the
//! bound from there to the drop-off, and an AGV does one task at a time, so
//! n AGVs finish at most n tasks per mean task bound.

use hr_model::lower_bound::{fleet_bounds, steps_to};
use hr_model::map::{CoarseMap, GridId};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// The bounds of one run; a field is None where it does not apply or a
/// target is unreachable.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Bounds {
    /// Lower bound of MS, HR-steps (one-shot).
    pub makespan_lb_steps: Option<u64>,
    /// Lower bound of FT, HR-steps (one-shot).
    pub flowtime_lb_steps: Option<u64>,
    /// Mean lower bound of the completed tasks, HR-steps (lifelong).
    pub task_lb_steps_mean: Option<f64>,
    /// Upper bound of the throughput, tasks per 1,000 HR-steps (lifelong).
    pub throughput_ub_per_1000: Option<f64>,
}

impl Bounds {
    /// The bounds of a one-shot fleet with these (start, goal) pairs: one
    /// Dijkstra per distinct goal.
    pub fn one_shot(map: &CoarseMap, pairs: impl IntoIterator<Item = (GridId, GridId)>) -> Bounds {
        let (makespan, flowtime) = fleet_bounds(map, pairs).unzip();
        Bounds {
            makespan_lb_steps: makespan,
            flowtime_lb_steps: flowtime,
            ..Bounds::default()
        }
    }

    /// The bounds of `agents` AGVs that completed `tasks`, each given as
    /// (grid of its AGV at issue, pick-up, drop-off).
    pub fn lifelong(
        map: &CoarseMap,
        agents: usize,
        tasks: impl IntoIterator<Item = (GridId, Option<GridId>, GridId)>,
    ) -> Bounds {
        let mean = task_lb_mean(map, tasks);
        Bounds {
            task_lb_steps_mean: mean,
            throughput_ub_per_1000: mean
                .filter(|&m| m > 0.0)
                .map(|m| agents as f64 * 1000.0 / m),
            ..Bounds::default()
        }
    }

    /// `makespan` and `flowtime` (HR-steps) and `throughput` (tasks per
    /// 1,000 HR-steps) over these bounds.
    pub fn ratios(&self, makespan: u64, flowtime: u64, throughput: f64) -> Ratios {
        let over = |value: f64, bound: Option<f64>| bound.filter(|&b| b > 0.0).map(|b| value / b);
        Ratios {
            makespan_over_lb: over(makespan as f64, self.makespan_lb_steps.map(|b| b as f64)),
            flowtime_over_lb: over(flowtime as f64, self.flowtime_lb_steps.map(|b| b as f64)),
            throughput_over_ub: over(throughput, self.throughput_ub_per_1000),
        }
    }
}

/// Results over their bounds; None where the bound is missing or zero.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Ratios {
    /// MS / its lower bound (one-shot).
    pub makespan_over_lb: Option<f64>,
    /// FT / its lower bound (one-shot).
    pub flowtime_over_lb: Option<f64>,
    /// Throughput / its upper bound (lifelong).
    pub throughput_over_ub: Option<f64>,
}

/// Mean lower bound of `tasks`; None without tasks or with an unreachable
/// point. One distance field per target grid (the stations), made when the
/// grid is first a target.
fn task_lb_mean(
    map: &CoarseMap,
    tasks: impl IntoIterator<Item = (GridId, Option<GridId>, GridId)>,
) -> Option<f64> {
    let mut fields: HashMap<GridId, Vec<u32>> = HashMap::new();
    let mut leg = |from: GridId, to: GridId| -> Option<u64> {
        let field = fields.entry(to).or_insert_with(|| {
            let mut f = vec![u32::MAX; map.len()];
            steps_to(map, to, &mut f);
            f
        });
        let steps = *field.get(from as usize)?;
        (steps != u32::MAX).then_some(u64::from(steps))
    };
    let (mut sum, mut n) = (0, 0u64);
    for (from, pickup, goal) in tasks {
        sum += match pickup {
            Some(p) => leg(from, p)? + leg(p, goal)?,
            None => leg(from, goal)?,
        };
        n += 1;
    }
    (n > 0).then(|| sum as f64 / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runner::{Episode, EpisodeLimits, EpisodeReport};
    use crate::tasks::{LifelongConfig, LifelongTasks, OneShotTasks, TaskSource};
    use controller::dvc::Controller;
    use hr_model::lower_bound::run_steps;

    fn run(
        map: &CoarseMap,
        starts: &[GridId],
        tasks: &mut dyn TaskSource,
        one_shot: bool,
    ) -> EpisodeReport {
        let ctl = Controller::builder(map.clone(), starts.len())
            .build()
            .unwrap();
        let ep = Episode::new(ctl, starts, tasks, one_shot).unwrap();
        ep.run(EpisodeLimits::default()).unwrap()
    }

    #[test]
    fn one_shot_bounds_are_the_runs_of_each_agv() {
        let map = CoarseMap::new_free("t", 10, 10).unwrap();
        let g = |row, col| map.id(row, col).unwrap();
        // (0,0) -> (3,5): two runs with a turn; (9,9) -> (9,2): one run.
        let pairs = [(g(0, 0), g(3, 5)), (g(9, 9), g(9, 2))];
        let (a, b) = (run_steps(3) + run_steps(5), run_steps(7));
        assert_eq!((a, b), (26, 19));
        let mut tasks = OneShotTasks::new(&map, pairs).unwrap();
        let starts = tasks.starts().to_vec();
        let r = run(&map, &starts, &mut tasks, true);
        let want = Bounds {
            makespan_lb_steps: Some(26),
            flowtime_lb_steps: Some(45),
            ..Bounds::default()
        };
        assert_eq!(r.bounds, want);
        assert!(r.finished, "{r:?}");
        assert!(r.makespan_steps >= 26 && r.flowtime_steps >= 45, "{r:?}");
        let q = r.ratios();
        assert_eq!(q.makespan_over_lb, Some(r.makespan_steps as f64 / 26.0));
        assert_eq!(q.flowtime_over_lb, Some(r.flowtime_steps as f64 / 45.0));
    }

    #[test]
    fn lifelong_bound_is_the_fleet_over_the_mean_task_bound() {
        // One AGV on a free 12 x 4 map shuttles from the pick-up (0,2) to
        // the drop-off (3,8): first from its start (0,0), then from the
        // drop-off each time.
        let map = CoarseMap::new_free("t", 12, 4).unwrap();
        let g = |row, col| map.id(row, col).unwrap();
        let config = LifelongConfig {
            total_tasks: 3,
            seed: 1,
        };
        let mut tasks = LifelongTasks::new(&map, &[g(0, 2)], &[g(3, 8)], 1, config).unwrap();
        let r = run(&map, &[g(0, 0)], &mut tasks, false);
        assert_eq!(r.tasks_completed, 3, "{r:?}");
        let first = run_steps(2) + run_steps(3) + run_steps(6);
        let again = 2 * (run_steps(3) + run_steps(6));
        assert_eq!((first, again), (37, 56));
        let mean = (37.0 + 56.0 + 56.0) / 3.0;
        let want = Bounds {
            task_lb_steps_mean: Some(mean),
            throughput_ub_per_1000: Some(1000.0 / mean),
            ..Bounds::default()
        };
        assert_eq!(r.bounds, want);
        let q = r.ratios();
        assert!(q.throughput_over_ub.is_some_and(|x| x <= 1.0), "{r:?}");
    }

    #[test]
    fn an_unreachable_target_has_no_bound() {
        let map = CoarseMap::from_blocked("t", 3, 1, vec![false, true, false]).unwrap();
        assert_eq!(Bounds::one_shot(&map, [(0, 2)]), Bounds::default());
        assert_eq!(
            Bounds::lifelong(&map, 1, [(0, Some(2), 0)]),
            Bounds::default()
        );
        assert_eq!(Bounds::lifelong(&map, 1, []), Bounds::default());
    }
}
