//! `hirad.toml`: one file that describes a site (map, stations, fleet and
//! driver split, clock and deadline, scheduler, policy, latency, clearance,
//! journal, recording, web, metrics and log addresses). The controller
//! (`hirad run`, `agv-sim control`), the drivers (`agv-sim drive`,
//! `agv-driver`) and the demo read the same file with `--config FILE`.
//!
//! Every key stands for one command-line option of the programs
//! ([`KEYS`]). A program takes the keys whose option it has, as if they
//! had been written first on its command line, so a flag given on the
//! command line overrides a single key (the parser is built with
//! `args_override_self`). Values are checked by the same parsers as the
//! flags, so a file is accepted exactly when the same options would be.
//! Every refusal names the file, the line and the key; unknown keys and
//! sections are refused, never ignored.
//!
//! ```
//! let text = "[fleet]\nagents = 200\ndrivers = 4\n";
//! let site = hirad_config::SiteConfig::parse(text, "hirad.toml".as_ref()).unwrap();
//! let cmd = clap::Command::new("demo")
//!     .arg(clap::Arg::new("agents").long("agents"))
//!     .arg(clap::Arg::new("drivers").long("drivers"));
//! assert_eq!(site.args_for(&cmd).unwrap(), ["--agents", "200", "--drivers", "4"]);
//!
//! let bad = "[fleet]\nagents = 0\n";
//! let e = hirad_config::SiteConfig::parse(bad, "hirad.toml".as_ref()).unwrap_err();
//! assert_eq!(e.to_string(), "hirad.toml:2: `fleet.agents` must be > 0 (got 0)");
//! ```

pub mod log;

use std::ffi::OsString;
use std::path::{Path, PathBuf};

/// What kind of value a key takes (checked before the program's parser).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Text, passed as written.
    Text,
    /// A file path; relative paths are taken from the config file's folder.
    Path,
    /// A map: a built-in spec (`random:40:0.1`, `warehouse-a:g1`) as
    /// written, or a `.map` file resolved like [`Kind::Path`].
    Map,
    /// An integer of at least `min`.
    Int {
        /// Smallest value accepted.
        min: i64,
    },
    /// A number (integer or float); `positive` refuses 0 and below.
    Number {
        /// Only values > 0.
        positive: bool,
    },
    /// On/off: `true` writes the flag, `false` leaves it out.
    Bool,
}

/// One key of the file and the option it stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Key {
    /// `section.name` as written in the file.
    pub name: &'static str,
    /// The long option, without `--`.
    pub flag: &'static str,
    /// Its value kind.
    pub kind: Kind,
}

const fn key(name: &'static str, flag: &'static str, kind: Kind) -> Key {
    Key { name, flag, kind }
}

const POS: Kind = Kind::Int { min: 1 };
const NAT: Kind = Kind::Int { min: 0 };

/// Every key a site file may hold.
pub const KEYS: &[Key] = &[
    key("site.map", "map", Kind::Map),
    key("site.scen", "scen", Kind::Path),
    key("site.stations", "stations", Kind::Path),
    key("site.seed", "seed", NAT),
    key("fleet.agents", "agents", POS),
    key("fleet.drivers", "drivers", POS),
    key("fleet.tasks", "tasks", POS),
    key("run.steps", "steps", POS),
    key("run.clock", "clock", Kind::Text),
    key(
        "run.deadline_ms",
        "deadline-ms",
        Kind::Number { positive: true },
    ),
    key(
        "run.driver_timeout",
        "driver-timeout",
        Kind::Number { positive: true },
    ),
    key("link.prefix", "prefix", Kind::Text),
    key("controller.scheduler", "scheduler", Kind::Text),
    key("controller.policy", "policy", Kind::Text),
    key("controller.weights", "weights", Kind::Path),
    key("controller.command_latency", "command-latency", NAT),
    key("controller.clearance", "clearance", NAT),
    key("controller.workers", "workers", NAT),
    key("controller.no_following", "no-following", Kind::Bool),
    key("controller.guide_planning", "guide-planning", Kind::Text),
    key("controller.rt", "rt", Kind::Bool),
    key("controller.rt_priority", "rt-priority", POS),
    key("controller.rt_cpu", "rt-cpu", NAT),
    key("controller.journal", "ledger", Kind::Path),
    key("telemetry.record", "record", Kind::Path),
    key("telemetry.json", "json", Kind::Bool),
    key("web.addr", "web", Kind::Text),
    key("metrics.addr", "metrics", Kind::Text),
    key("log.format", "log-format", Kind::Text),
    key("vehicles.faults", "faults", Kind::Text),
    key("vehicles.late", "late", NAT),
];

/// Errors of reading a site file. Every variant names the file; all but
/// [`ConfigError::Io`] name the line.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{path}: {message}", path = path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// Not TOML.
    #[error("{path}:{line}: {message}", path = path.display())]
    Syntax {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// The parser's message.
        message: String,
    },
    /// A key or section that no program reads.
    #[error("{path}:{line}: unknown key `{key}` (known: {known})", path = path.display())]
    UnknownKey {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// The key as `section.name`.
        key: String,
        /// The keys of that section, or the sections.
        known: String,
    },
    /// A value the key does not take.
    #[error("{path}:{line}: `{key}` {message}", path = path.display())]
    BadValue {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// The key as `section.name`.
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// `--config` without a file after it.
    #[error("--config needs a file")]
    MissingPath,
}

/// One key found in the file.
#[derive(Debug, Clone, PartialEq)]
struct Entry {
    key: Key,
    line: usize,
    /// The option's value; `None` for a [`Kind::Bool`] key set to false.
    value: Option<String>,
}

/// A parsed site file: its keys, in file order, checked by kind.
#[derive(Debug, Clone, PartialEq)]
pub struct SiteConfig {
    path: PathBuf,
    entries: Vec<Entry>,
}

impl SiteConfig {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<SiteConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        SiteConfig::parse(&text, path)
    }

    /// Checks `text`, the contents of the file `path` (relative paths in
    /// it are taken from `path`'s folder).
    pub fn parse(text: &str, path: &Path) -> Result<SiteConfig, ConfigError> {
        let line = |span: Option<std::ops::Range<usize>>| {
            let at = span.map_or(0, |s| s.start).min(text.len());
            1 + text[..at].bytes().filter(|&b| b == b'\n').count()
        };
        let doc = toml_edit::Document::parse(text).map_err(|e| ConfigError::Syntax {
            path: path.to_path_buf(),
            line: line(e.span()),
            message: e.message().trim().to_string(),
        })?;
        let dir = path.parent().unwrap_or(Path::new(""));
        let mut entries = Vec::new();
        for (section, item) in doc.as_table().iter() {
            let at = line(doc.as_table().key(section).and_then(|k| k.span()));
            let known_section = sections().contains(&section);
            let Some(table) = item.as_table_like().filter(|_| known_section) else {
                return Err(ConfigError::UnknownKey {
                    path: path.to_path_buf(),
                    line: at,
                    key: section.to_string(),
                    known: format!("sections {}", sections().join(", ")),
                });
            };
            for (name, value) in table.iter() {
                let full = format!("{section}.{name}");
                let at = line(
                    table
                        .key(name)
                        .and_then(|k| k.span())
                        .or_else(|| value.span()),
                );
                let Some(&key) = KEYS.iter().find(|k| k.name == full) else {
                    let known: Vec<&str> = KEYS
                        .iter()
                        .filter(|k| k.name.split('.').next() == Some(section))
                        .map(|k| k.name)
                        .collect();
                    let known = known.join(", ");
                    return Err(ConfigError::UnknownKey {
                        path: path.to_path_buf(),
                        line: at,
                        key: full,
                        known,
                    });
                };
                let raw = value.span().and_then(|s| text.get(s)).unwrap_or("?");
                let value =
                    check(key, value, raw, dir).map_err(|message| ConfigError::BadValue {
                        path: path.to_path_buf(),
                        line: at,
                        key: key.name,
                        message,
                    })?;
                entries.push(Entry {
                    key,
                    line: at,
                    value,
                });
            }
        }
        Ok(SiteConfig {
            path: path.to_path_buf(),
            entries,
        })
    }

    /// The file this came from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The keys `cmd` has options for, as arguments (`--flag value`), each
    /// checked by `cmd`'s own parser for that option. Keys of options
    /// `cmd` does not have are left out: they are for the other programs.
    pub fn args_for(&self, cmd: &clap::Command) -> Result<Vec<String>, ConfigError> {
        // A parser that checks one option alone: nothing else required.
        let probe = cmd
            .clone()
            .no_binary_name(true)
            .mut_args(|a| a.required(false))
            .subcommand_required(false)
            .arg_required_else_help(false);
        let mut out = Vec::new();
        for e in &self.entries {
            let has = cmd
                .get_arguments()
                .any(|a| a.get_long() == Some(e.key.flag));
            let Some(value) = e.value.as_ref().filter(|_| has) else {
                continue;
            };
            let flag = format!("--{}", e.key.flag);
            let one = if e.key.kind == Kind::Bool {
                vec![flag.clone()]
            } else {
                vec![flag.clone(), value.clone()]
            };
            if let Err(err) = probe.clone().try_get_matches_from(&one) {
                return Err(ConfigError::BadValue {
                    path: self.path.clone(),
                    line: e.line,
                    key: e.key.name,
                    message: clap_message(&err),
                });
            }
            out.extend(one);
        }
        Ok(out)
    }
}

/// The sections of [`KEYS`], in order.
fn sections() -> Vec<&'static str> {
    let mut s: Vec<&str> = KEYS
        .iter()
        .map(|k| k.name.split('.').next().unwrap_or(k.name))
        .collect();
    s.dedup();
    s
}

/// The option value of `item` for `key`, or why it is not one.
fn check(
    key: Key,
    item: &toml_edit::Item,
    raw: &str,
    dir: &Path,
) -> Result<Option<String>, String> {
    let v = item
        .as_value()
        .ok_or_else(|| "must be a value, not a table".to_string())?;
    let text = |v: &toml_edit::Value| v.as_str().map(str::to_string);
    let got = raw.trim();
    match key.kind {
        Kind::Text => text(v)
            .map(Some)
            .ok_or_else(|| format!("must be a string (got {got})")),
        Kind::Path => {
            let p = text(v).ok_or_else(|| format!("must be a file path string (got {got})"))?;
            Ok(Some(resolve(dir, &p)))
        }
        Kind::Map => {
            let m = text(v).ok_or_else(|| format!("must be a string (got {got})"))?;
            // A built-in spec has a `:`; anything else names a file.
            Ok(Some(if m.contains(':') { m } else { resolve(dir, &m) }))
        }
        Kind::Int { min } => match v.as_integer() {
            Some(n) if n >= min => Ok(Some(n.to_string())),
            Some(n) => Err(format!("must be {} (got {n})", bound(min))),
            None => Err(format!("must be an integer (got {got})")),
        },
        Kind::Number { positive } => {
            let n = v
                .as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .ok_or_else(|| format!("must be a number (got {got})"))?;
            if !n.is_finite() || (positive && n <= 0.0) {
                return Err(format!("must be a number > 0 (got {got})"));
            }
            Ok(Some(n.to_string()))
        }
        Kind::Bool => match v.as_bool() {
            Some(true) => Ok(Some(String::new())),
            Some(false) => Ok(None),
            None => Err(format!("must be true or false (got {got})")),
        },
    }
}

fn bound(min: i64) -> String {
    match min {
        1 => "> 0".to_string(),
        0 => ">= 0".to_string(),
        m => format!(">= {m}"),
    }
}

fn resolve(dir: &Path, p: &str) -> String {
    let path = Path::new(p);
    if path.is_absolute() || dir.as_os_str().is_empty() {
        p.to_string()
    } else {
        dir.join(path).display().to_string()
    }
}

/// clap's message without its `error:` prefix and usage lines.
fn clap_message(err: &clap::Error) -> String {
    let text = err.to_string();
    let first = text.lines().next().unwrap_or("").trim();
    first.strip_prefix("error: ").unwrap_or(first).to_string()
}

/// Expands `--config FILE` (or `--config=FILE`) in a program's command
/// line: the file's keys for the subcommand that follows the program name
/// (or for `root` itself when it has no subcommands) are inserted before
/// the other options, so those override single keys. `--config` itself
/// stays when the program has that option (to pass the file on), else it
/// is taken out. Parse the result with
/// [`override_self`]`(root)`.
pub fn expand(root: &clap::Command, argv: Vec<OsString>) -> Result<Vec<OsString>, ConfigError> {
    let Some(at) = argv
        .iter()
        .position(|a| a == "--config" || a.to_str().is_some_and(|s| s.starts_with("--config=")))
    else {
        return Ok(argv);
    };
    let file = match argv[at].to_str().and_then(|s| s.strip_prefix("--config=")) {
        Some(f) => PathBuf::from(f),
        None => PathBuf::from(argv.get(at + 1).ok_or(ConfigError::MissingPath)?),
    };
    let site = SiteConfig::load(&file)?;
    // The subcommand is the first argument naming one of root's.
    let (cmd, insert_at) = match argv
        .iter()
        .enumerate()
        .skip(1)
        .find_map(|(i, a)| root.find_subcommand(a).map(|s| (s, i + 1)))
    {
        Some((sub, i)) => (sub, i),
        None => (root, 1.min(argv.len())),
    };
    let mut extra = site.args_for(cmd)?;
    // Options of root that hold for every subcommand (`global`).
    if !std::ptr::eq(cmd, root) {
        let globals = root.get_arguments().filter(|a| a.is_global_set()).cloned();
        let g = clap::Command::new("globals").args(globals);
        extra.extend(site.args_for(&g)?);
    }
    let mut out = argv;
    // A program without a `--config` option of its own (it does not pass
    // the file on) gets the keys only.
    if !cmd.get_arguments().any(|a| a.get_long() == Some("config")) && at >= insert_at {
        let inline = out[at].to_str().is_some_and(|s| s.starts_with("--config="));
        out.drain(at..at + if inline { 1 } else { 2 });
    }
    out.splice(insert_at..insert_at, extra.into_iter().map(OsString::from));
    Ok(out)
}

/// Parses the program's command line like [`clap::Parser::parse`], after
/// [`expand`]ing `--config FILE`. Exits with clap's message on a bad
/// option, as `parse` does; a bad site file is returned.
pub fn parse<P: clap::Parser>() -> Result<P, ConfigError> {
    let root = override_self(P::command());
    let argv = expand(&root, std::env::args_os().collect())?;
    let m = root.get_matches_from(argv);
    Ok(P::from_arg_matches(&m).unwrap_or_else(|e| e.exit()))
}

/// [`parse`], or exits with status 1 after printing `program: <error>`
/// (a bad site file), as clap exits on a bad option.
pub fn parse_or_exit<P: clap::Parser>(program: &str) -> P {
    parse().unwrap_or_else(|e| {
        eprintln!("{program}: {e}");
        std::process::exit(1)
    })
}

/// `root` with every option overriding itself (the last one written wins),
/// which [`expand`] relies on.
pub fn override_self(root: clap::Command) -> clap::Command {
    root.args_override_self(true)
}

#[cfg(test)]
mod tests;
