//! Aisle direction conventions derived from the map (issue 13; one-way
//! aisles as warehouse layouts have them, not in the paper): every 1-wide
//! straight aisle of at least [`MIN_AISLE`] grids gets a direction, and
//! guide paths ([`crate::policy::guide_path`]) pay extra for each of its
//! grids entered the other way. Two streams meeting head-on in a 1-wide
//! aisle cost pushes, stop by stop; parallel aisles driven in alternate
//! directions make loops instead, and contraflow (the guide paths'
//! dynamic rule) then only has to settle what the convention leaves.
//!
//! A grid is a horizontal aisle grid when it is free, its neighbours above
//! and below are not, and one beside it is; vertical likewise. A maximal
//! run of such grids along a row is one aisle. Its direction alternates
//! with its rank among the horizontal aisle grids met going down its first
//! column (right, left, right, ...); vertical aisles alternate with their
//! rank going right along their first row (down, up, ...). On
//! warehouse-10-20-10-2-1 the 10-grid aisles between the shelf rows get
//! alternate ways; its 2-grid connectors, the rooms' doors and the gaps
//! of random maps are too short for one.
//!
//! Measured (README, "Aisle conventions"): on that warehouse, six
//! scenarios, 100 / 200 / 400 AGVs, on top of runs along the route,
//! makespan -9% / 0% / -12% and flowtime -2% / -4% / -5% at 16 HR-steps a
//! grid against the way (8: -1% / +4% / -9%, 32: as 16).
//!
//! Cost: O(grids) once at start-up, one byte per grid; a lookup is O(1).

use hr_model::map::{CoarseMap, Dir, GridId};

/// Grids an aisle needs for a convention. Shorter runs are doors, the
/// short connectors between aisles and the gaps between random
/// obstacles, where a direction is arbitrary: with every run (or runs of
/// 2 and more) conventions cost the rooms and random maps up to 8%
/// makespan (six MovingAI scenarios each), and at 3 the few such gaps of
/// random:160:0.1 cost 2 of 8 seeds of the 1,024-AGV cell 3-11%; from 5
/// on only aisles proper have one.
pub const MIN_AISLE: usize = 5;

/// The direction of each corridor grid.
#[derive(Debug, Clone)]
pub struct AisleConventions {
    /// Per grid: 0 none, else the convention's `Dir` code + 1.
    way: Vec<u8>,
}

impl AisleConventions {
    /// Conventions of the 1-wide straight corridors of `map`.
    pub fn derive(map: &CoarseMap) -> AisleConventions {
        let mut way = vec![0u8; map.len()];
        mark(map, &mut way, Dir::Right, Dir::Down);
        mark(map, &mut way, Dir::Down, Dir::Right);
        AisleConventions { way }
    }

    /// The convention of grid `g`, if it is a corridor grid.
    pub fn way(&self, g: GridId) -> Option<Dir> {
        let code = *self.way.get(g as usize)?;
        code.checked_sub(1).and_then(Dir::from_code)
    }

    /// Whether entering `g` along `d` goes against its convention.
    #[inline]
    pub fn against(&self, g: GridId, d: Dir) -> bool {
        self.way(g) == Some(d.reverse())
    }

    /// Corridor grids with a convention.
    pub fn corridor_grids(&self) -> usize {
        self.way.iter().filter(|&&w| w != 0).count()
    }
}

/// Marks the aisles that run along `along` (right or down): each line
/// across them (a column for horizontal aisles, a row for vertical ones) is
/// walked along `across`, every aisle grid met counts one in the line's
/// rank, and an aisle whose first grid is met at an even rank goes
/// `along`, at an odd one the other way.
fn mark(map: &CoarseMap, way: &mut [u8], along: Dir, across: Dir) {
    let free = |g: Option<GridId>| g.is_some_and(|g| !map.is_blocked(g));
    let aisle = |g: GridId| {
        free(Some(g))
            && !free(map.neighbor(g, across))
            && !free(map.neighbor(g, across.reverse()))
            && (free(map.neighbor(g, along)) || free(map.neighbor(g, along.reverse())))
    };
    let line = |g: GridId, d: Dir| (0u32..).map_while(move |k| map.grid_ahead(g, d, k));
    for start in line(0, along) {
        for (rank, g) in line(start, across).filter(|&g| aisle(g)).enumerate() {
            if map.neighbor(g, along.reverse()).is_some_and(aisle) {
                continue; // not the aisle's first grid
            }
            let len = line(g, along).take_while(|&x| aisle(x)).count();
            if len >= MIN_AISLE {
                let d = if rank % 2 == 0 {
                    along
                } else {
                    along.reverse()
                };
                for x in line(g, along).take(len) {
                    way[x as usize] = d.code() + 1;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(rows: &[&str]) -> CoarseMap {
        let (h, w) = (rows.len() as u32, rows[0].len() as u32);
        let mut m = CoarseMap::new_free("t", w, h).unwrap();
        for (r, row) in rows.iter().enumerate() {
            for (c, ch) in row.chars().enumerate() {
                if ch == '#' {
                    m.set_blocked(r as u32 * w + c as u32, true);
                }
            }
        }
        m
    }

    /// Two rows of shelves between three aisles, joined by connectors
    /// as long as the shelves are tall.
    #[test]
    fn parallel_aisles_and_their_connectors_alternate() {
        let m = map(&[
            "###############",
            "#.............#",
            "#.#####.#####.#",
            "#.#####.#####.#",
            "#.#####.#####.#",
            "#.#####.#####.#",
            "#.#####.#####.#",
            "#.............#",
            "#.#####.#####.#",
            "#.#####.#####.#",
            "#.#####.#####.#",
            "#.#####.#####.#",
            "#.#####.#####.#",
            "#.............#",
            "###############",
        ]);
        let a = AisleConventions::derive(&m);
        let at = |r: u32, c: u32| a.way(r * 15 + c);
        // The aisles between shelves: right, left, right, both blocks alike.
        for c in [4, 10] {
            assert_eq!(
                (at(1, c), at(7, c), at(13, c)),
                (Some(Dir::Right), Some(Dir::Left), Some(Dir::Right))
            );
        }
        // The connectors of the upper and lower blocks: down, up, down.
        for r in [4, 10] {
            assert_eq!(
                (at(r, 1), at(r, 7), at(r, 13)),
                (Some(Dir::Down), Some(Dir::Up), Some(Dir::Down))
            );
        }
        // Crossings (free on three or four sides) have none.
        assert_eq!((at(1, 1), at(7, 7)), (None, None));
        assert!(a.against(7 * 15 + 4, Dir::Right));
        assert!(!a.against(7 * 15 + 4, Dir::Left));
    }

    #[test]
    fn runs_shorter_than_an_aisle_have_none() {
        let short = map(&["######", "#....#", "######"]);
        assert_eq!(AisleConventions::derive(&short).corridor_grids(), 0);
        let aisle = map(&["#######", "#.....#", "#######"]);
        assert_eq!(AisleConventions::derive(&aisle).corridor_grids(), 5);
    }

    #[test]
    fn open_ground_has_no_conventions() {
        let m = CoarseMap::new_free("t", 6, 6).unwrap();
        assert_eq!(AisleConventions::derive(&m).corridor_grids(), 0);
    }
}
