//! The persisted vehicle states of one driver (`agv-sim drive
//! --vehicle-state FILE`). Physical vehicles do not vanish when their
//! driver process dies; this file is where the simulated ones live on, so
//! a restarted driver finds them where they were.
//!
//! The driver rewrites the file after every HR-step it integrates, before
//! it publishes that step's states: the file is never behind what the
//! controller was told, so a restart never moves a vehicle back into grids
//! the rest of the fleet may have entered since. Each write goes to
//! `FILE.tmp` and is renamed over `FILE` (atomic on POSIX): a driver killed
//! mid-write leaves the previous complete file. There is no fsync: the
//! file has to survive a killed process (the page cache does), not a
//! power cut.
//!
//! Format (text, one record per line, so errors can name the line):
//!
//! ```text
//! hirad-vehicle-state 1
//! map random:20:0.1
//! seed 3
//! fleet 16 drivers 2 driver 1
//! step 1234
//! # agv x_cells y_cells last_node task flags heading velocity mode phase operating_mode
//! 8 125 45 42 4294967295 1 1 0 0 0 1
//! ...
//! ```
//!
//! One AGV line per AGV of the driver, in fleet order. On load the run
//! identity (map, seed, fleet, driver) must match, and every state must
//! pass the decision core's own validation ([`hr_model::validate`]).

use hr_model::map::CoarseMap;
use shm_types::AgvState;
use std::fmt::Write as _;
use std::ops::Range;
use std::path::{Path, PathBuf};

const MAGIC: &str = "hirad-vehicle-state 1";
const COLUMNS: &str =
    "# agv x_cells y_cells last_node task flags heading velocity mode phase operating_mode";

/// What a state file must belong to: the run and the driver.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunIdentity {
    /// Map spec as text.
    pub map: String,
    /// Seed of map and starts.
    pub seed: u64,
    /// Fleet size.
    pub agents: usize,
    /// Drivers of the run.
    pub drivers: u32,
    /// This driver.
    pub driver: u32,
}

impl std::fmt::Display for RunIdentity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "map {} seed {}, driver {} of {} in a fleet of {}",
            self.map, self.seed, self.driver, self.drivers, self.agents
        )
    }
}

/// Errors reading or writing a vehicle state file.
#[derive(Debug, thiserror::Error)]
pub enum StateFileError {
    /// The file could not be read, written or renamed.
    #[error("vehicle state file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// A line is not what the format says.
    #[error("vehicle state file {path}, line {line}: {what}")]
    Syntax {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// The file belongs to another run or driver.
    #[error("vehicle state file {path} was written for {found}; this driver runs {want}")]
    Foreign {
        /// The file.
        path: PathBuf,
        /// Identity in the file.
        found: String,
        /// This driver's identity.
        want: String,
    },
    /// An AGV line holds a state the controller would reject.
    #[error("vehicle state file {path}, line {line}: {error}")]
    State {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// AGV and field.
        error: hr_model::validate::StateError,
    },
    /// Not one line per AGV of the driver.
    #[error("vehicle state file {path}: {found} AGV lines, driver owns {want} AGVs ({range:?})")]
    Count {
        /// The file.
        path: PathBuf,
        /// AGV lines found.
        found: usize,
        /// AGVs owned.
        want: usize,
        /// Their ids.
        range: Range<usize>,
    },
}

/// Vehicles as a state file left them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Saved {
    /// HR-step of the states.
    pub step: u64,
    /// One state per AGV of the driver, fleet order.
    pub states: Vec<AgvState>,
}

/// One driver's state file.
#[derive(Debug)]
pub struct StateFile {
    path: PathBuf,
    tmp: PathBuf,
    id: RunIdentity,
    /// Reused text buffer: no allocation per write once it has grown.
    buf: String,
}

impl StateFile {
    /// The file at `path` for the driver `id`.
    pub fn new(path: &Path, id: RunIdentity) -> StateFile {
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        StateFile {
            path: path.to_path_buf(),
            tmp: PathBuf::from(tmp),
            id,
            buf: String::new(),
        }
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The saved vehicles, or None when the file does not exist.
    pub fn load(
        &self,
        map: &CoarseMap,
        range: &Range<usize>,
    ) -> Result<Option<Saved>, StateFileError> {
        let text = match std::fs::read_to_string(&self.path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => {
                return Err(StateFileError::Io {
                    path: self.path.clone(),
                    source,
                });
            }
        };
        self.parse(&text, map, range).map(Some)
    }

    /// Writes `states` of HR-step `step` (temp file + rename).
    pub fn save(&mut self, step: u64, states: &[AgvState]) -> Result<(), StateFileError> {
        self.format(step, states);
        let io = |source| StateFileError::Io {
            path: self.path.clone(),
            source,
        };
        std::fs::write(&self.tmp, self.buf.as_bytes()).map_err(io)?;
        std::fs::rename(&self.tmp, &self.path).map_err(io)
    }

    /// Removes the file (the run ended; a new run starts from its scenario).
    pub fn remove(&self) -> Result<(), StateFileError> {
        match std::fs::remove_file(&self.path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(StateFileError::Io {
                path: self.path.clone(),
                source: e,
            }),
            _ => Ok(()),
        }
    }

    fn format(&mut self, step: u64, states: &[AgvState]) {
        let id = &self.id;
        let b = &mut self.buf;
        b.clear();
        // Writing into a String cannot fail.
        let _ = writeln!(b, "{MAGIC}\nmap {}\nseed {}", id.map, id.seed);
        let _ = writeln!(
            b,
            "fleet {} drivers {} driver {}\nstep {step}\n{COLUMNS}",
            id.agents, id.drivers, id.driver
        );
        for s in states {
            let _ = writeln!(
                b,
                "{} {} {} {} {} {} {} {} {} {} {}",
                s.agv_id,
                s.x_cells,
                s.y_cells,
                s.last_node_id,
                s.task_id,
                s.flags,
                s.heading,
                s.velocity,
                s.velocity_mode,
                s.mode_phase,
                s.operating_mode
            );
        }
    }

    fn parse(
        &self,
        text: &str,
        map: &CoarseMap,
        range: &Range<usize>,
    ) -> Result<Saved, StateFileError> {
        let end = text.lines().count() + 1;
        let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
        let mut next = |what: &str| {
            lines
                .next()
                .ok_or_else(|| self.syntax(end, format!("file ends before the {what} line")))
        };
        let (n, magic) = next("first")?;
        if magic != MAGIC {
            return Err(self.syntax(n, format!("expected `{MAGIC}`, found `{magic}`")));
        }
        let (n, l) = next("map")?;
        let map_text = l
            .strip_prefix("map ")
            .ok_or_else(|| self.syntax(n, "expected `map SPEC`".into()))?;
        let (n, l) = next("seed")?;
        let seed = self.field(n, l, "seed")?;
        let (n, l) = next("fleet")?;
        let (agents, drivers, driver) = self.fleet_line(n, l)?;
        let found = RunIdentity {
            map: map_text.to_string(),
            seed,
            agents: agents as usize,
            drivers: drivers as u32,
            driver: driver as u32,
        };
        if found != self.id {
            return Err(StateFileError::Foreign {
                path: self.path.clone(),
                found: found.to_string(),
                want: self.id.to_string(),
            });
        }
        let (n, l) = next("step")?;
        let step = self.field(n, l, "step")?;
        let (n, l) = next("column")?;
        if l != COLUMNS {
            return Err(self.syntax(n, format!("expected the column line `{COLUMNS}`")));
        }
        let mut states = Vec::with_capacity(range.len());
        for (n, l) in lines.filter(|(_, l)| !l.trim().is_empty()) {
            let agv = (range.start + states.len()) as u32;
            let s = self.agv_line(n, l, agv, step)?;
            hr_model::validate::decode(map, &s, agv, step).map_err(|error| {
                StateFileError::State {
                    path: self.path.clone(),
                    line: n,
                    error,
                }
            })?;
            states.push(s);
        }
        if states.len() != range.len() {
            return Err(StateFileError::Count {
                path: self.path.clone(),
                found: states.len(),
                want: range.len(),
                range: range.clone(),
            });
        }
        Ok(Saved { step, states })
    }

    fn syntax(&self, line: usize, what: String) -> StateFileError {
        StateFileError::Syntax {
            path: self.path.clone(),
            line,
            what,
        }
    }

    /// `KEY N`.
    fn field(&self, n: usize, l: &str, key: &str) -> Result<u64, StateFileError> {
        l.strip_prefix(key)
            .and_then(|v| v.strip_prefix(' '))
            .and_then(|v| v.trim().parse().ok())
            .ok_or_else(|| self.syntax(n, format!("expected `{key} N`, found `{l}`")))
    }

    /// `fleet A drivers D driver I`.
    fn fleet_line(&self, n: usize, l: &str) -> Result<(u64, u64, u64), StateFileError> {
        let bad = || {
            self.syntax(
                n,
                format!("expected `fleet A drivers D driver I`, found `{l}`"),
            )
        };
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.as_slice() {
            ["fleet", a, "drivers", d, "driver", i] => Ok((
                a.parse().map_err(|_| bad())?,
                d.parse().map_err(|_| bad())?,
                i.parse().map_err(|_| bad())?,
            )),
            _ => Err(bad()),
        }
    }

    /// One AGV line: the state of AGV `agv` at `step`.
    fn agv_line(&self, n: usize, l: &str, agv: u32, step: u64) -> Result<AgvState, StateFileError> {
        const NAMES: [&str; 11] = [
            "agv",
            "x_cells",
            "y_cells",
            "last_node",
            "task",
            "flags",
            "heading",
            "velocity",
            "mode",
            "phase",
            "operating_mode",
        ];
        let w: Vec<&str> = l.split_whitespace().collect();
        if w.len() != NAMES.len() {
            return Err(self.syntax(
                n,
                format!("AGV {agv}: {} fields, expected {}", w.len(), NAMES.len()),
            ));
        }
        let num = |k: usize| -> Result<i64, StateFileError> {
            w[k].parse::<i64>().map_err(|_| {
                self.syntax(
                    n,
                    format!("AGV {agv}: field {}: `{}` is not a number", NAMES[k], w[k]),
                )
            })
        };
        let fit = |k: usize, max: i64| -> Result<i64, StateFileError> {
            let v = num(k)?;
            if (0..=max).contains(&v) {
                Ok(v)
            } else {
                Err(self.syntax(
                    n,
                    format!("AGV {agv}: field {}: {v} is outside 0..={max}", NAMES[k]),
                ))
            }
        };
        let id = fit(0, u32::MAX as i64)? as u32;
        if id != agv {
            return Err(self.syntax(
                n,
                format!("AGV line for {id} where AGV {agv} belongs (fleet order)"),
            ));
        }
        let coord = |k: usize| -> Result<i32, StateFileError> {
            let v = num(k)?;
            i32::try_from(v).map_err(|_| {
                self.syntax(
                    n,
                    format!("AGV {agv}: field {}: {v} is out of range", NAMES[k]),
                )
            })
        };
        Ok(AgvState {
            step,
            agv_id: id,
            x_cells: coord(1)?,
            y_cells: coord(2)?,
            last_node_id: fit(3, u32::MAX as i64)? as u32,
            task_id: fit(4, u32::MAX as i64)? as u32,
            flags: fit(5, u16::MAX as i64)? as u16,
            heading: fit(6, u8::MAX as i64)? as u8,
            velocity: fit(7, u8::MAX as i64)? as u8,
            velocity_mode: fit(8, u8::MAX as i64)? as u8,
            mode_phase: fit(9, u8::MAX as i64)? as u8,
            operating_mode: fit(10, u8::MAX as i64)? as u8,
            reserved: [0; 5],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::rest_state;
    use hr_model::map::spec::MapSpec;

    fn setup() -> (CoarseMap, Vec<AgvState>, RunIdentity) {
        let spec = MapSpec::Random {
            size: 20,
            density: 0.1,
        };
        let placed = hr_model::placement::place(&spec, None, 4, 3).unwrap();
        let starts = placed.starts();
        let states = (2..4u32)
            .map(|i| {
                rest_state(
                    &placed.map,
                    i,
                    starts[i as usize],
                    shm_types::heading::UP,
                    7,
                )
            })
            .collect();
        let id = RunIdentity {
            map: spec.to_string(),
            seed: 3,
            agents: 4,
            drivers: 2,
            driver: 1,
        };
        (placed.map, states, id)
    }
    fn tmp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("hirad_sf_{}_{name}", std::process::id()))
    }

    #[test]
    fn round_trips_and_missing_file_is_none() {
        let (map, states, id) = setup();
        let path = tmp("rt");
        let mut f = StateFile::new(&path, id);
        assert_eq!(f.load(&map, &(2..4)).unwrap(), None);
        f.save(7, &states).unwrap();
        let saved = f.load(&map, &(2..4)).unwrap().unwrap();
        assert_eq!(saved.step, 7);
        assert_eq!(saved.states, states);
        f.remove().unwrap();
        assert!(!path.exists());
    }

    #[test]
    fn foreign_and_broken_files_name_file_and_cause() {
        let (map, states, id) = setup();
        let path = tmp("bad");
        let mut other = StateFile::new(
            &path,
            RunIdentity {
                driver: 0,
                ..id.clone()
            },
        );
        other.save(7, &states).unwrap();
        let f = StateFile::new(&path, id);
        let e = f.load(&map, &(2..4)).unwrap_err().to_string();
        assert!(e.contains(&path.display().to_string()), "{e}");
        assert!(
            e.contains("driver 0 of 2") && e.contains("driver 1 of 2"),
            "{e}"
        );

        let mut good = StateFile::new(&path, f.id.clone());
        good.save(7, &states).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        // Heading 9 for AGV 3 (line 8): rejected by the controller's checks.
        let lines: Vec<&str> = text.lines().collect();
        let mut w: Vec<String> = lines[7].split(' ').map(String::from).collect();
        w[6] = "9".into();
        let broken = text.replace(lines[7], &w.join(" "));
        std::fs::write(&path, broken).unwrap();
        let e = f.load(&map, &(2..4)).unwrap_err().to_string();
        assert!(
            e.contains("line 8") && e.contains("AGV 3") && e.contains("heading"),
            "{e}"
        );

        std::fs::write(&path, text.replace(lines[7], "3 x")).unwrap();
        let e = f.load(&map, &(2..4)).unwrap_err().to_string();
        assert!(e.contains("line 8") && e.contains("AGV 3"), "{e}");

        std::fs::write(&path, lines[..7].join("\n")).unwrap();
        let e = f.load(&map, &(2..4)).unwrap_err().to_string();
        assert!(e.contains("1 AGV lines") && e.contains("owns 2"), "{e}");

        std::fs::write(&path, "garbage").unwrap();
        let e = f.load(&map, &(2..4)).unwrap_err().to_string();
        assert!(e.contains("line 1"), "{e}");
        let _ = std::fs::remove_file(&path);
    }
}
