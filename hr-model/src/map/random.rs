//! Random worlds of the paper (section "Experiments", "Random Map", and the
//! appendix on Macro-RL-Routing training): square maps where each grid is an
//! obstacle with probability p, and tasks whose start and destination are
//! free and joined by a passage.
//!
//! Everything is drawn from a `ChaCha8Rng` seeded with the caller's seed, so a
//! (size, density, seed) triple always gives the same world.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::grid::{CoarseMap, GridId, MapError};
use super::movingai::StartGoal;

/// Highest obstacle density accepted; denser worlds fall apart into pockets.
pub const MAX_DENSITY: f64 = 0.9;

/// Label `CoarseMap::components` gives obstacles.
const NO_COMPONENT: u32 = u32::MAX;

/// Checks random-world parameters: size at least 1, density in [0, 0.9].
pub fn check_random_params(size: u32, density: f64) -> Result<(), MapError> {
    if size == 0 {
        return Err(MapError::Invalid(
            "random map size must be at least 1".into(),
        ));
    }
    if !(0.0..=MAX_DENSITY).contains(&density) {
        return Err(MapError::Invalid(format!(
            "random map density {density} is outside [0, {MAX_DENSITY}]"
        )));
    }
    Ok(())
}

/// A `size` x `size` map whose grids are obstacles independently with
/// probability `density`, named `random-{size}-{density}-{seed}`.
pub fn random_map(size: u32, density: f64, seed: u64) -> Result<CoarseMap, MapError> {
    check_random_params(size, density)?;
    let name = format!("random-{size}-{density}-{seed}");
    let mut map = CoarseMap::new_free(&name, size, size)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for g in 0..map.len() as GridId {
        map.set_blocked(g, rng.random_bool(density));
    }
    super::diameter::check_distances(&map)?;
    Ok(map)
}

/// `n` tasks on `map`: distinct free starts, distinct free goals, each goal
/// differing from its own start and in the same connected component.
///
/// Agents go to the largest components: components are taken by decreasing
/// size (single grids cannot hold a task) until they have room for `n`
/// starts, and starts are drawn uniformly from the grids of those. Keeping
/// agents out of small pockets when possible avoids unsolvable swaps in dead
/// ends. Errors when all usable components together have fewer than `n` grids.
pub fn random_start_goals(
    map: &CoarseMap,
    n: usize,
    seed: u64,
) -> Result<Vec<StartGoal>, MapError> {
    let labels = map.components();
    let members = component_members(&labels);
    let chosen = choose_components(&members, n).ok_or_else(|| {
        let room: usize = members.iter().map(Vec::len).filter(|&s| s >= 2).sum();
        MapError::Invalid(format!(
            "map {} cannot hold {n} agents: its connected areas of two or more free grids have {room} grids",
            map.name()
        ))
    })?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut starts: Vec<GridId> = chosen
        .iter()
        .flat_map(|&c| members[c].iter().copied())
        .collect();
    starts.shuffle(&mut rng);
    starts.truncate(n);
    let mut agents_of = vec![Vec::new(); members.len()];
    for (i, &s) in starts.iter().enumerate() {
        agents_of[labels[s as usize] as usize].push(i);
    }
    let mut goals = vec![0; n];
    for &c in &chosen {
        let agents = &agents_of[c];
        let picked = pick_goals(&members[c], agents, &starts, &mut rng);
        for (&i, g) in agents.iter().zip(picked) {
            goals[i] = g;
        }
    }
    Ok(starts
        .into_iter()
        .zip(goals)
        .map(|(start, goal)| StartGoal { start, goal })
        .collect())
}

/// Free grids of each component, indexed by label, in grid-id order.
fn component_members(labels: &[u32]) -> Vec<Vec<GridId>> {
    let count = labels
        .iter()
        .filter(|&&l| l != NO_COMPONENT)
        .max()
        .map_or(0, |&l| l as usize + 1);
    let mut members = vec![Vec::new(); count];
    for (g, &l) in labels.iter().enumerate() {
        if l != NO_COMPONENT {
            members[l as usize].push(g as GridId);
        }
    }
    members
}

/// Largest components (ties by label) whose grids add up to at least `n`;
/// None if the usable ones cannot.
fn choose_components(members: &[Vec<GridId>], n: usize) -> Option<Vec<usize>> {
    let mut order: Vec<usize> = (0..members.len())
        .filter(|&c| members[c].len() >= 2)
        .collect();
    order.sort_by_key(|&c| (std::cmp::Reverse(members[c].len()), c));
    let mut room = 0;
    let mut chosen = Vec::new();
    for c in order {
        if room >= n {
            break;
        }
        room += members[c].len();
        chosen.push(c);
    }
    (room >= n).then_some(chosen)
}

/// Distinct goals from `cells` for `agents` (indices into `starts`), none
/// equal to its own start. `cells` has at least two grids and at least as many
/// as `agents`.
fn pick_goals(
    cells: &[GridId],
    agents: &[usize],
    starts: &[GridId],
    rng: &mut ChaCha8Rng,
) -> Vec<GridId> {
    let mut pool = cells.to_vec();
    pool.shuffle(rng);
    let k = agents.len();
    let mut goals = pool[..k].to_vec();
    for i in 0..k {
        if goals[i] != starts[agents[i]] {
            continue;
        }
        if k == 1 {
            // The pool holds another grid: the component has two or more.
            goals[0] = pool[1];
        } else {
            // Goals are distinct, so swapping with any other agent leaves
            // neither of the two on its own start.
            goals.swap(i, (i + 1) % k);
        }
    }
    goals
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    /// Asserts every property promised by `random_start_goals`.
    fn assert_valid(map: &CoarseMap, tasks: &[StartGoal], n: usize) {
        let labels = map.components();
        assert_eq!(tasks.len(), n);
        let starts: HashSet<_> = tasks.iter().map(|t| t.start).collect();
        let goals: HashSet<_> = tasks.iter().map(|t| t.goal).collect();
        assert_eq!(
            (starts.len(), goals.len()),
            (n, n),
            "starts or goals repeat"
        );
        for t in tasks {
            assert_ne!(t.start, t.goal);
            assert!(!map.is_blocked(t.start) && !map.is_blocked(t.goal));
            assert_eq!(labels[t.start as usize], labels[t.goal as usize]);
        }
    }

    #[test]
    fn rejects_bad_parameters() {
        for (size, density) in [(0, 0.1), (10, -0.01), (10, 0.91), (10, f64::NAN)] {
            assert!(matches!(
                random_map(size, density, 1),
                Err(MapError::Invalid(_))
            ));
        }
    }

    #[test]
    fn same_seed_same_map_and_name() {
        let a = random_map(40, 0.2, 7).unwrap();
        assert_eq!(a, random_map(40, 0.2, 7).unwrap());
        assert_ne!(a, random_map(40, 0.2, 8).unwrap());
        assert_eq!(a.name(), "random-40-0.2-7");
        assert_eq!((a.width(), a.height()), (40, 40));
    }

    #[test]
    fn density_is_close_to_requested() {
        for density in [0.0, 0.1, 0.2, 0.5, 0.9] {
            let m = random_map(160, density, 3).unwrap();
            let got = 1.0 - m.free_count() as f64 / m.len() as f64;
            // 25600 draws: 4 standard deviations is below 0.013.
            assert!(
                (got - density).abs() < 0.013,
                "density {density}: got {got}"
            );
        }
    }

    #[test]
    fn prefers_largest_component() {
        // Free column 0 (3 grids) and free 2 x 2 block at columns 2..4;
        // column 1 is a wall.
        let mut m = CoarseMap::new_free("t", 4, 3).unwrap();
        for r in 0..3 {
            m.set_blocked(m.id(r, 1).unwrap(), true);
        }
        m.set_blocked(m.id(2, 2).unwrap(), true);
        m.set_blocked(m.id(2, 3).unwrap(), true);
        for seed in 0..20 {
            let tasks = random_start_goals(&m, 4, seed).unwrap();
            assert_valid(&m, &tasks, 4);
            assert!(tasks.iter().all(|t| m.row_col(t.start).1 >= 2));
            let spill = random_start_goals(&m, 7, seed).unwrap();
            assert_valid(&m, &spill, 7);
        }
    }

    #[test]
    fn single_agent_pocket_of_two() {
        let m = CoarseMap::new_free("t", 2, 1).unwrap();
        for seed in 0..10 {
            assert_valid(&m, &random_start_goals(&m, 1, seed).unwrap(), 1);
            assert_valid(&m, &random_start_goals(&m, 2, seed).unwrap(), 2);
        }
    }

    #[test]
    fn too_many_agents_is_an_error() {
        // Two isolated free grids cannot hold any task.
        let m = CoarseMap::from_blocked("t", 3, 1, vec![false, true, false]).unwrap();
        assert!(matches!(
            random_start_goals(&m, 1, 0),
            Err(MapError::Invalid(_))
        ));
        let full = CoarseMap::new_free("f", 4, 4).unwrap();
        assert!(random_start_goals(&full, 16, 0).is_ok());
        let err = random_start_goals(&full, 17, 0).unwrap_err();
        assert!(err.to_string().contains("cannot hold 17 agents"), "{err}");
        assert_eq!(random_start_goals(&full, 0, 0).unwrap(), vec![]);
    }

    proptest::proptest! {
        #[test]
        fn tasks_valid_and_reproducible(
            size in 2u32..48,
            density in 0.0f64..0.5,
            map_seed in proptest::prelude::any::<u64>(),
            seed in proptest::prelude::any::<u64>(),
            fill in 0.0f64..=1.0,
        ) {
            let m = random_map(size, density, map_seed).unwrap();
            let members = component_members(&m.components());
            let room: usize = members.iter().map(Vec::len).filter(|&s| s >= 2).sum();
            let n = (room as f64 * fill) as usize;
            let tasks = random_start_goals(&m, n, seed).unwrap();
            assert_valid(&m, &tasks, n);
            proptest::prop_assert_eq!(&tasks, &random_start_goals(&m, n, seed).unwrap());
            proptest::prop_assert!(random_start_goals(&m, room + 1, seed).is_err());
        }
    }
}
