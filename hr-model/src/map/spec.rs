//! Command-line names for the map sources of the paper's experiments
//! (section "Experiments": random maps and Warehouse Layout-A) plus MovingAI
//! `.map` files.
//!
//! Grammar: `random:SIZE:DENSITY`, `warehouse-a:g1`, `warehouse-a:g2`, or a
//! path ending in `.map`.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use super::grid::{CoarseMap, MapError};
use super::movingai::load_map;
use super::random::{check_random_params, random_map};
use super::warehouse::{WarehouseSize, warehouse_a};

/// Where a coarse map comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum MapSpec {
    /// A random world of `size` x `size` grids with obstacle density.
    Random {
        /// Side length in grids.
        size: u32,
        /// Probability that a grid is an obstacle.
        density: f64,
    },
    /// Warehouse Layout-A at one of its two sizes.
    WarehouseA(WarehouseSize),
    /// A MovingAI `.map` file.
    File(PathBuf),
}

/// Why a map spec string was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MapSpecError {
    /// Matches none of the accepted forms.
    #[error(
        "unknown map spec \"{0}\": expected random:SIZE:DENSITY, warehouse-a:g1, warehouse-a:g2 or a .map file"
    )]
    Unknown(String),
    /// Has a known prefix but a bad argument.
    #[error("bad map spec \"{spec}\": {reason}")]
    Bad {
        /// The whole spec as given.
        spec: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl MapSpec {
    /// Builds the map; `seed` draws the obstacles of a random world and is
    /// ignored otherwise. Warehouse pick-up and drop-off points are dropped:
    /// call [`warehouse_a`] for those.
    pub fn build(&self, seed: u64) -> Result<CoarseMap, MapError> {
        match self {
            MapSpec::Random { size, density } => random_map(*size, *density, seed),
            MapSpec::WarehouseA(size) => Ok(warehouse_a(*size).map),
            MapSpec::File(path) => load_map(path),
        }
    }
}

impl FromStr for MapSpec {
    type Err = MapSpecError;

    fn from_str(s: &str) -> Result<MapSpec, MapSpecError> {
        let bad = |reason: String| MapSpecError::Bad {
            spec: s.to_string(),
            reason,
        };
        if let Some(args) = s.strip_prefix("random:") {
            parse_random(args).map_err(bad)
        } else if let Some(arg) = s.strip_prefix("warehouse-a:") {
            parse_warehouse(arg).map(MapSpec::WarehouseA).map_err(bad)
        } else if is_map_file(s) {
            Ok(MapSpec::File(PathBuf::from(s)))
        } else {
            Err(MapSpecError::Unknown(s.to_string()))
        }
    }
}

impl fmt::Display for MapSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MapSpec::Random { size, density } => write!(f, "random:{size}:{density}"),
            MapSpec::WarehouseA(size) => write!(f, "warehouse-a:{}", size.label()),
            MapSpec::File(path) => write!(f, "{}", path.display()),
        }
    }
}

/// `SIZE:DENSITY` of a random spec.
fn parse_random(args: &str) -> Result<MapSpec, String> {
    let Some((size, density)) = args.split_once(':') else {
        return Err("expected random:SIZE:DENSITY".into());
    };
    let size: u32 = size
        .parse()
        .map_err(|_| format!("size \"{size}\" is not a positive integer"))?;
    let density: f64 = density
        .parse()
        .map_err(|_| format!("density \"{density}\" is not a number"))?;
    check_random_params(size, density).map_err(|e| match e {
        MapError::Invalid(reason) => reason,
        other => other.to_string(),
    })?;
    Ok(MapSpec::Random { size, density })
}

fn parse_warehouse(arg: &str) -> Result<WarehouseSize, String> {
    WarehouseSize::ALL
        .into_iter()
        .find(|w| arg.eq_ignore_ascii_case(w.label()))
        .ok_or_else(|| format!("size \"{arg}\" is not g1 or g2"))
}

fn is_map_file(s: &str) -> bool {
    Path::new(s)
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("map"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bad_reason(s: &str) -> String {
        match s.parse::<MapSpec>() {
            Err(MapSpecError::Bad { reason, .. }) => reason,
            other => panic!("{s}: expected a bad-argument error, got {other:?}"),
        }
    }

    #[test]
    fn parses_each_form() {
        let random = MapSpec::Random {
            size: 80,
            density: 0.2,
        };
        assert_eq!("random:80:0.2".parse(), Ok(random));
        assert_eq!(
            "warehouse-a:g1".parse(),
            Ok(MapSpec::WarehouseA(WarehouseSize::G1))
        );
        assert_eq!(
            "warehouse-a:G2".parse(),
            Ok(MapSpec::WarehouseA(WarehouseSize::G2))
        );
        let file = MapSpec::File(PathBuf::from("maps/room-64-64-8.map"));
        assert_eq!("maps/room-64-64-8.map".parse(), Ok(file));
    }

    #[test]
    fn display_round_trips() {
        for s in ["random:40:0.1", "warehouse-a:g2", "a/b.map", "random:160:0"] {
            assert_eq!(s.parse::<MapSpec>().unwrap().to_string(), s);
        }
    }

    #[test]
    fn rejects_unknown_and_bad_arguments() {
        let err = "foo".parse::<MapSpec>().unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown map spec \"foo\": expected random:SIZE:DENSITY, warehouse-a:g1, warehouse-a:g2 or a .map file"
        );
        assert!(matches!(
            "x.scen".parse::<MapSpec>(),
            Err(MapSpecError::Unknown(_))
        ));
        assert!(matches!(
            "".parse::<MapSpec>(),
            Err(MapSpecError::Unknown(_))
        ));
        assert_eq!(bad_reason("random:40"), "expected random:SIZE:DENSITY");
        assert_eq!(
            bad_reason("random:-4:0.1"),
            "size \"-4\" is not a positive integer"
        );
        assert_eq!(
            bad_reason("random:40:lots"),
            "density \"lots\" is not a number"
        );
        assert!(bad_reason("random:40:0.95").contains("outside [0, 0.9]"));
        assert!(bad_reason("random:0:0.1").contains("at least 1"));
        assert_eq!(bad_reason("warehouse-a:g3"), "size \"g3\" is not g1 or g2");
    }

    #[test]
    fn builds_maps() {
        let m = "random:10:0.3"
            .parse::<MapSpec>()
            .unwrap()
            .build(5)
            .unwrap();
        assert_eq!(m, random_map(10, 0.3, 5).unwrap());
        let w = "warehouse-a:g1"
            .parse::<MapSpec>()
            .unwrap()
            .build(0)
            .unwrap();
        assert_eq!((w.width(), w.height()), (214, 16));
        let missing = MapSpec::File(PathBuf::from("/nonexistent/m.map")).build(0);
        assert!(matches!(missing, Err(MapError::Io { .. })));
    }
}
