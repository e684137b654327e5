//! Warehouse Layout-A of the paper (section "Experiments", "Warehouse
//! Layout-A"): no fixed obstacles, 100 pick-up points on the top row and 100
//! drop-off points on the bottom row, one grid between adjacent points, on
//! networks G1 (16 x 214 grids) and G2 (32 x 428 grids).

use super::grid::{CoarseMap, GridId};

/// Pick-up points, and likewise drop-off points, per layout.
pub const WAREHOUSE_POINTS: u32 = 100;
/// Columns from one point to the next: one free grid between neighbours.
pub const POINT_SPACING: u32 = 2;
/// Columns from the first point to the last, inclusive.
pub const POINT_SPAN: u32 = (WAREHOUSE_POINTS - 1) * POINT_SPACING + 1;

/// The two network sizes of Layout-A.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum WarehouseSize {
    /// 16 rows x 214 columns.
    G1,
    /// 32 rows x 428 columns.
    G2,
}

impl WarehouseSize {
    /// Both sizes.
    pub const ALL: [WarehouseSize; 2] = [WarehouseSize::G1, WarehouseSize::G2];

    /// Number of rows m.
    pub fn rows(self) -> u32 {
        match self {
            WarehouseSize::G1 => 16,
            WarehouseSize::G2 => 32,
        }
    }
    /// Number of columns k.
    pub fn cols(self) -> u32 {
        match self {
            WarehouseSize::G1 => 214,
            WarehouseSize::G2 => 428,
        }
    }
    /// Lower-case label used in map names and specs: `g1` or `g2`.
    pub fn label(self) -> &'static str {
        match self {
            WarehouseSize::G1 => "g1",
            WarehouseSize::G2 => "g2",
        }
    }
}

/// A Layout-A network with its task endpoints.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WarehouseLayout {
    /// The obstacle-free coarse map.
    pub map: CoarseMap,
    /// Pick-up grids on row 0, left to right.
    pub pickups: Vec<GridId>,
    /// Drop-off grids on the bottom row, left to right.
    pub dropoffs: Vec<GridId>,
}

/// Builds Warehouse Layout-A, named `warehouse-a-g1` or `warehouse-a-g2`.
///
/// Points sit every [`POINT_SPACING`] columns, so the 100 points span
/// [`POINT_SPAN`] = 199 columns. The span is centred in the width; when the
/// spare columns are odd the extra one goes to the right. G1 thus puts points
/// at columns 7, 9, ..., 205 and G2 at 114, 116, ..., 312. Drop-offs use the
/// same columns as the pick-ups, on the bottom row.
pub fn warehouse_a(size: WarehouseSize) -> WarehouseLayout {
    let name = format!("warehouse-a-{}", size.label());
    // Both fixed sizes are far inside CoarseMap's limits.
    let map = CoarseMap::new_free(&name, size.cols(), size.rows())
        .expect("Layout-A sizes are valid map sizes");
    let first = (size.cols() - POINT_SPAN) / 2;
    let row_points = |row: u32| -> Vec<GridId> {
        (0..WAREHOUSE_POINTS)
            .map(|i| row * size.cols() + first + i * POINT_SPACING)
            .collect()
    };
    WarehouseLayout {
        pickups: row_points(0),
        dropoffs: row_points(size.rows() - 1),
        map,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_and_names() {
        for (size, rows, cols) in [(WarehouseSize::G1, 16, 214), (WarehouseSize::G2, 32, 428)] {
            let w = warehouse_a(size);
            assert_eq!((w.map.height(), w.map.width()), (rows, cols));
            assert_eq!(w.map.free_count(), (rows * cols) as usize);
            assert_eq!(w.map.name(), format!("warehouse-a-{}", size.label()));
        }
    }

    #[test]
    fn points_are_spaced_and_centred() {
        for size in WarehouseSize::ALL {
            let w = warehouse_a(size);
            assert_eq!((w.pickups.len(), w.dropoffs.len()), (100, 100));
            for (p, d) in w.pickups.iter().zip(&w.dropoffs) {
                let ((pr, pc), (dr, dc)) = (w.map.row_col(*p), w.map.row_col(*d));
                assert_eq!((pr, dr), (0, size.rows() as i32 - 1));
                assert_eq!(pc, dc);
            }
            let cols: Vec<i32> = w.pickups.iter().map(|&g| w.map.row_col(g).1).collect();
            assert!(cols.windows(2).all(|p| p[1] - p[0] == 2));
            let (left, right) = (cols[0], size.cols() as i32 - 1 - cols[99]);
            assert!(right - left == 0 || right - left == 1, "{left} vs {right}");
        }
        assert_eq!(warehouse_a(WarehouseSize::G1).pickups[0], 7);
        assert_eq!(warehouse_a(WarehouseSize::G2).pickups[99], 312);
    }
}
