//! The HR-Map as a VDA 5050 site: grid `g` (`row * width + col`) is the
//! node with `nodeId` `g` at the grid's center; an edge joins two
//! neighbouring grids. Positions are metres in a right-handed frame: x
//! along the columns, y = minus the row direction (row 0 is the top, so
//! north is +y), theta counter-clockwise from +x. One grid is `grid_m`
//! metres, one HR-cell a tenth of it; speeds are cells per HR-step over
//! the HR-step's `step_s`.

use crate::messages::{NodePosition, PhysicalParameters};
use hr_model::map::{CoarseMap, Dir, GridId};
use shm_types::{HR_RESOLUTION, MAX_VELOCITY};

/// How grids, cells and HR-steps map to metres and seconds.
#[derive(Debug, Clone)]
pub struct Site {
    /// The `mapId` of every position.
    pub map_id: String,
    /// Side of one grid in metres.
    pub grid_m: f64,
    /// One HR-step in seconds.
    pub step_s: f64,
    width: u32,
    grids: u32,
}

/// Why a factsheet's kinematics are refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KinematicsError {
    /// It cannot brake as hard as the HR model assumes.
    #[error(
        "decelerationMax {declared} m/s² is below the HR model's {needed} m/s²: its stopping distance exceeds the claims the controller holds for it"
    )]
    WeakBrakes {
        /// Declared.
        declared: f64,
        /// One cell per HR-step per HR-step.
        needed: f64,
    },
    /// It cannot reach the speed of one cell per HR-step.
    #[error("speedMax {declared} m/s is below one HR-cell per HR-step ({needed} m/s)")]
    TooSlow {
        /// Declared.
        declared: f64,
        /// One cell per HR-step.
        needed: f64,
    },
}

impl Site {
    /// The site of `map`.
    pub fn new(map: &CoarseMap, grid_m: f64, step_s: f64) -> Site {
        Site {
            map_id: map.name().to_string(),
            grid_m,
            step_s,
            width: map.width(),
            grids: map.width() * map.height(),
        }
    }

    /// One HR-cell in metres.
    pub fn cell_m(&self) -> f64 {
        self.grid_m / HR_RESOLUTION as f64
    }

    /// The `nodeId` of grid `g`.
    pub fn node_id(&self, g: GridId) -> String {
        g.to_string()
    }

    /// The grid of a `nodeId`; None when it is not a grid of the map.
    pub fn grid_of(&self, node_id: &str) -> Option<GridId> {
        node_id.parse::<GridId>().ok().filter(|&g| g < self.grids)
    }

    /// The `edgeId` from `a` to `b`.
    pub fn edge_id(&self, a: GridId, b: GridId) -> String {
        format!("{a}-{b}")
    }

    /// Where grid `g`'s node is.
    pub fn node_position(&self, g: GridId) -> NodePosition {
        let (row, col) = (g / self.width, g % self.width);
        let half = HR_RESOLUTION / 2;
        let (x, y) = self.position_of_cells(
            col as i32 * HR_RESOLUTION + half,
            row as i32 * HR_RESOLUTION + half,
        );
        NodePosition {
            x,
            y,
            theta: None,
            allowed_deviation_x_y: Some(self.cell_m() / 2.0),
            map_id: self.map_id.clone(),
        }
    }

    /// Metres of an HR-cell position.
    pub fn position_of_cells(&self, x_cells: i32, y_cells: i32) -> (f64, f64) {
        (
            x_cells as f64 * self.cell_m(),
            -(y_cells as f64) * self.cell_m(),
        )
    }

    /// The HR-cell nearest to a position in metres; None when it is far
    /// outside any map (a garbled number).
    pub fn cells_of_position(&self, x: f64, y: f64) -> Option<(i32, i32)> {
        let cx = (x / self.cell_m()).round();
        let cy = (-y / self.cell_m()).round();
        let ok = |v: f64| v.is_finite() && v.abs() < 1.0e9;
        (ok(cx) && ok(cy)).then_some((cx as i32, cy as i32))
    }

    /// theta of a heading.
    pub fn theta_of(&self, d: Dir) -> f64 {
        use std::f64::consts::{FRAC_PI_2, PI};
        match d {
            Dir::Right => 0.0,
            Dir::Up => FRAC_PI_2,
            Dir::Left => PI,
            Dir::Down => -FRAC_PI_2,
        }
    }

    /// The heading nearest to theta.
    pub fn dir_of(&self, theta: f64) -> Dir {
        use std::f64::consts::{FRAC_PI_2, TAU};
        let quarter = ((theta.rem_euclid(TAU) / FRAC_PI_2).round() as i64).rem_euclid(4);
        [Dir::Right, Dir::Up, Dir::Left, Dir::Down][quarter as usize]
    }

    /// m/s of a velocity in cells per HR-step.
    pub fn speed_of(&self, cells_per_step: u8) -> f64 {
        cells_per_step as f64 * self.cell_m() / self.step_s
    }

    /// Cells per HR-step of a speed in m/s (nearest, capped at
    /// [`MAX_VELOCITY`]); None for a negative or garbled speed.
    pub fn cells_per_step(&self, speed: f64) -> Option<u8> {
        let v = (speed.abs() * self.step_s / self.cell_m()).round();
        v.is_finite().then(|| v.min(MAX_VELOCITY as f64) as u8)
    }

    /// The HR model's acceleration and deceleration: one cell per HR-step
    /// per HR-step, in m/s².
    pub fn hr_acceleration(&self) -> f64 {
        self.cell_m() / (self.step_s * self.step_s)
    }

    /// The physical parameters of a vehicle that moves exactly as the HR
    /// model says (what the simulated vehicles declare).
    pub fn hr_parameters(&self) -> PhysicalParameters {
        PhysicalParameters {
            speed_min: self.speed_of(1),
            speed_max: self.speed_of(MAX_VELOCITY),
            acceleration_max: self.hr_acceleration(),
            deceleration_max: self.hr_acceleration(),
            height_min: None,
            height_max: 0.5,
            width: self.grid_m * 0.8,
            length: self.grid_m * 0.8,
        }
    }

    /// Accepts a vehicle whose declared kinematics the HR model covers:
    /// its claims hold its stopping distance only if it brakes at least
    /// as hard as one cell per HR-step per HR-step. A vehicle that is
    /// slower than the HR model is covered (its orders cap its speed per
    /// edge, and it brakes from lower speeds).
    pub fn check_kinematics(&self, p: &PhysicalParameters) -> Result<(), KinematicsError> {
        // A relative tolerance for decimal rounding in the factsheet.
        let needed = self.hr_acceleration();
        // NaN is refused too: only a number at least that large passes.
        let at_least = |v: f64, min: f64| {
            v.partial_cmp(&(min * (1.0 - 1e-6)))
                .is_some_and(|o| o.is_ge())
        };
        if !at_least(p.deceleration_max, needed) {
            return Err(KinematicsError::WeakBrakes {
                declared: p.deceleration_max,
                needed,
            });
        }
        let one = self.speed_of(1);
        if !at_least(p.speed_max, one) {
            return Err(KinematicsError::TooSlow {
                declared: p.speed_max,
                needed: one,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site() -> Site {
        Site::new(&CoarseMap::new_free("m", 8, 5).unwrap(), 1.0, 0.1)
    }

    #[test]
    fn nodes_and_positions_round_trip() {
        let s = site();
        for g in 0..40 {
            assert_eq!(s.grid_of(&s.node_id(g)), Some(g));
            let p = s.node_position(g);
            let (x, y) = s.cells_of_position(p.x, p.y).unwrap();
            assert_eq!(((y / 10) as u32 * 8 + (x / 10) as u32), g);
            assert!(p.y < 0.0, "north is +y: the rows go down");
        }
        for bad in ["40", "-1", "x", "", "4294967296"] {
            assert_eq!(s.grid_of(bad), None, "{bad}");
        }
        assert_eq!(s.cells_of_position(f64::NAN, 0.0), None);
    }

    #[test]
    fn headings_and_speeds_round_trip() {
        let s = site();
        for d in [Dir::Up, Dir::Right, Dir::Down, Dir::Left] {
            assert_eq!(s.dir_of(s.theta_of(d)), d);
            assert_eq!(s.dir_of(s.theta_of(d) + 0.3), d);
        }
        for v in 0..=MAX_VELOCITY {
            assert_eq!(s.cells_per_step(s.speed_of(v)), Some(v));
        }
        assert!((s.hr_acceleration() - 10.0).abs() < 1e-9);
    }

    #[test]
    fn weak_brakes_are_refused_by_name() {
        let s = site();
        assert_eq!(s.check_kinematics(&s.hr_parameters()), Ok(()));
        let weak = PhysicalParameters {
            deceleration_max: 2.0,
            ..s.hr_parameters()
        };
        let e = s.check_kinematics(&weak).unwrap_err();
        assert!(e.to_string().contains("decelerationMax 2"), "{e}");
        let nan = PhysicalParameters {
            deceleration_max: f64::NAN,
            ..s.hr_parameters()
        };
        assert!(s.check_kinematics(&nan).is_err());
    }
}
