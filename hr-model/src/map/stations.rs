//! Station files: the pick-up and drop-off stations of a site's own map
//! (a MovingAI `.map`), so that it runs lifelong tasks as Warehouse
//! Layout-A does (paper, "AGV Networks and Experiment Designs": tasks go
//! from a pick-up station to a drop-off station).
//!
//! One station per line, `pickup X Y` or `dropoff X Y` (X the column, Y
//! the row, as in MovingAI scenarios); `#` starts a comment. Every station
//! is a free grid named once; a site has at least one of each kind.

use super::{CoarseMap, GridId, MapError};
use std::path::Path;

/// The stations of a site.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stations {
    /// Pick-up stations, in file order.
    pub pickups: Vec<GridId>,
    /// Drop-off stations, in file order.
    pub dropoffs: Vec<GridId>,
}

/// Reads the station file `path` for `map`.
pub fn load_stations(path: &Path, map: &CoarseMap) -> Result<Stations, MapError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| MapError::Io {
        file: file.clone(),
        reason: e.to_string(),
    })?;
    parse_stations(&text, &file, map)
}

/// Parses station lines; errors name `file` and the line.
pub fn parse_stations(text: &str, file: &str, map: &CoarseMap) -> Result<Stations, MapError> {
    let mut s = Stations {
        pickups: Vec::new(),
        dropoffs: Vec::new(),
    };
    let mut named = vec![0usize; map.len()];
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let bad = |what: String| MapError::Parse {
            file: file.to_string(),
            line,
            what,
        };
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let words: Vec<&str> = content.split_whitespace().collect();
        let [kind, x, y] = words[..] else {
            return Err(bad(format!(
                "expected `pickup X Y` or `dropoff X Y`, found {} words",
                words.len()
            )));
        };
        let coord = |name: &str, v: &str| {
            v.parse::<i32>()
                .map_err(|_| bad(format!("{name} `{v}` is not an integer")))
        };
        let (col, row) = (coord("X", x)?, coord("Y", y)?);
        let Some(g) = map.id(row, col) else {
            return Err(bad(format!(
                "station ({col}, {row}) is off the {} x {} map",
                map.width(),
                map.height()
            )));
        };
        if map.is_blocked(g) {
            return Err(bad(format!("station ({col}, {row}) is an obstacle")));
        }
        if named[g as usize] > 0 {
            return Err(bad(format!(
                "station ({col}, {row}) is already named on line {}",
                named[g as usize]
            )));
        }
        named[g as usize] = line;
        match kind {
            "pickup" => s.pickups.push(g),
            "dropoff" => s.dropoffs.push(g),
            k => {
                return Err(bad(format!(
                    "station kind `{k}`: expected pickup or dropoff"
                )));
            }
        }
    }
    if s.pickups.is_empty() || s.dropoffs.is_empty() {
        return Err(MapError::Parse {
            file: file.to_string(),
            line: text.lines().count().max(1),
            what: format!(
                "a site needs at least one pickup and one dropoff station (found {} and {})",
                s.pickups.len(),
                s.dropoffs.len()
            ),
        });
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> CoarseMap {
        super::super::parse_map("m.map", "type octile\nheight 2\nwidth 4\nmap\n..@.\n....\n")
            .unwrap()
    }

    #[test]
    fn stations_are_read_in_file_order() {
        let s = parse_stations(
            "# site\npickup 0 0\ndropoff 3 1 # dock\npickup 1 1\n",
            "s",
            &map(),
        )
        .unwrap();
        assert_eq!(s.pickups, [0, 5]);
        assert_eq!(s.dropoffs, [7]);
    }

    #[test]
    fn bad_lines_are_named() {
        let cases = [
            ("pickup 0\n", "s:1: expected `pickup X Y`"),
            ("pickup 0 0\ndropoff a 1\n", "s:2: X `a` is not an integer"),
            ("pickup 9 0\n", "s:1: station (9, 0) is off the 4 x 2 map"),
            ("pickup 2 0\n", "s:1: station (2, 0) is an obstacle"),
            (
                "pickup 0 0\ndropoff 0 0\n",
                "s:2: station (0, 0) is already named on line 1",
            ),
            ("park 0 0\n", "s:1: station kind `park`"),
            (
                "pickup 0 0\n\n",
                "s:2: a site needs at least one pickup and one dropoff",
            ),
        ];
        for (text, want) in cases {
            let e = parse_stations(text, "s", &map()).unwrap_err().to_string();
            assert!(e.starts_with(want), "{text:?}: {e}");
        }
    }
}
