//! MovingAI benchmark files as coarse maps M and task sets (paper, section
//! "Problem Formulation": a map of m x k grids and tasks <s_i, d_i>).
//!
//! `.map`: header lines `type octile`, `height H`, `width W`, `map`, then H
//! rows of W characters, row 0 on top. `.` and `G` are passable; `@ O T S W`
//! are obstacles. `.scen`: `version 1`, then one tab-separated line per agent
//! `bucket map width height start_x start_y goal_x goal_y optimal_length`,
//! with x the column and y the row.
//!
//! Hand-parsed so that every error names the file, the 1-based line and what
//! is wrong there.

use std::collections::HashMap;
use std::path::Path;

use super::grid::{CoarseMap, GridId, MapError};

/// One agent's task <s_i, d_i> on a coarse map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StartGoal {
    /// Start grid s_i.
    pub start: GridId,
    /// Destination grid d_i.
    pub goal: GridId,
}

/// Terrain characters that an AGV may occupy.
const PASSABLE: &[char] = &['.', 'G'];
/// Terrain characters that are static obstacles.
const BLOCKED: &[char] = &['@', 'O', 'T', 'S', 'W'];
/// Fields of a `.scen` line.
const SCEN_FIELDS: usize = 9;

/// Parses MovingAI `.map` text. `file` names the source in errors and its
/// stem becomes the map name.
pub fn parse_map(file: &str, text: &str) -> Result<CoarseMap, MapError> {
    let mut lines = numbered_lines(text);
    let (width, height, map_line) = parse_map_header(file, &mut lines)?;
    let blocked = parse_map_rows(file, &mut lines, width, height, map_line)?;
    let map = CoarseMap::from_blocked(&map_name(file), width, height, blocked)?;
    super::diameter::check_distances(&map).map_err(|e| match e {
        MapError::Invalid(reason) => MapError::Invalid(format!("{file}: {reason}")),
        e => e,
    })?;
    Ok(map)
}

/// Reads and parses a MovingAI `.map` file.
pub fn load_map(path: &Path) -> Result<CoarseMap, MapError> {
    let file = path.display().to_string();
    parse_map(&file, &read_text(path, &file)?)
}

/// Parses MovingAI `.scen` text for `map`. Rejects agents off the map, on
/// obstacles, or sharing a start or a goal with an earlier line.
pub fn parse_scenario(file: &str, text: &str, map: &CoarseMap) -> Result<Vec<StartGoal>, MapError> {
    let mut lines = numbered_lines(text);
    parse_scen_header(file, &mut lines)?;
    let mut tasks = Vec::new();
    let mut starts: HashMap<GridId, usize> = HashMap::new();
    let mut goals: HashMap<GridId, usize> = HashMap::new();
    for (line, content) in lines {
        if content.is_empty() {
            continue;
        }
        let err = |what: String| parse_err(file, line, what);
        let task = parse_scen_line(content, map).map_err(err)?;
        claim(&mut starts, task.start, line, "start", map).map_err(err)?;
        claim(&mut goals, task.goal, line, "goal", map).map_err(err)?;
        tasks.push(task);
    }
    if tasks.is_empty() {
        return Err(parse_err(file, 2, "no agent lines after the header".into()));
    }
    Ok(tasks)
}

/// Reads and parses a MovingAI `.scen` file for `map`.
pub fn load_scenario(path: &Path, map: &CoarseMap) -> Result<Vec<StartGoal>, MapError> {
    let file = path.display().to_string();
    parse_scenario(&file, &read_text(path, &file)?, map)
}

/// Lines numbered from 1, with CR, trailing whitespace and a BOM removed.
fn numbered_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim_end()))
}

fn parse_err(file: &str, line: usize, what: String) -> MapError {
    MapError::Parse {
        file: file.to_string(),
        line,
        what,
    }
}

/// Map name from a file name: the stem without directories or extension.
fn map_name(file: &str) -> String {
    Path::new(file)
        .file_stem()
        .map_or_else(|| file.to_string(), |s| s.to_string_lossy().into_owned())
}

/// Reads a file as UTF-8; invalid bytes are reported with their line.
fn read_text(path: &Path, file: &str) -> Result<String, MapError> {
    let bytes = std::fs::read(path).map_err(|e| MapError::Io {
        file: file.to_string(),
        reason: e.to_string(),
    })?;
    String::from_utf8(bytes).map_err(|e| {
        let good = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let line = 1 + good.iter().filter(|&&b| b == b'\n').count();
        parse_err(file, line, "not valid UTF-8 text".into())
    })
}

/// Reads `type`, `height`, `width` up to the `map` line, in any order.
/// Returns (width, height, line number of `map`).
fn parse_map_header<'a>(
    file: &str,
    lines: &mut impl Iterator<Item = (usize, &'a str)>,
) -> Result<(u32, u32, usize), MapError> {
    let (mut kind, mut width, mut height) = (false, None, None);
    let mut last = 0;
    for (line, content) in lines.by_ref() {
        last = line;
        let err = |what: String| parse_err(file, line, what);
        let mut words = content.split_whitespace();
        let (key, value) = (words.next(), words.next());
        if words.next().is_some() {
            return Err(err(format!(
                "header line \"{content}\" has more than two words"
            )));
        }
        match (key, value) {
            (Some("map"), None) => {
                let (w, h) = complete_header(kind, width, height).map_err(err)?;
                return Ok((w, h, line));
            }
            (Some("type"), Some(v)) => {
                set_once(&mut kind, content).map_err(err)?;
                if v != "octile" {
                    return Err(err(format!(
                        "unsupported map type \"{v}\": expected octile"
                    )));
                }
            }
            (Some("height"), Some(v)) => set_dim(&mut height, "height", v).map_err(err)?,
            (Some("width"), Some(v)) => set_dim(&mut width, "width", v).map_err(err)?,
            _ => {
                return Err(err(format!(
                    "expected a header line `type octile`, `height H`, `width W` or `map`, got \"{content}\""
                )));
            }
        }
    }
    Err(parse_err(
        file,
        last + 1,
        "missing `map` line: the file ends inside the header".into(),
    ))
}

/// (width, height) once `type`, `height` and `width` have all been read.
fn complete_header(
    kind: bool,
    width: Option<u32>,
    height: Option<u32>,
) -> Result<(u32, u32), String> {
    let missing = |key: &str| format!("`map` line comes before the `{key}` line");
    match (kind, width, height) {
        (false, _, _) => Err(missing("type")),
        (_, _, None) => Err(missing("height")),
        (_, None, _) => Err(missing("width")),
        (true, Some(w), Some(h)) => Ok((w, h)),
    }
}

fn set_once(seen: &mut bool, content: &str) -> Result<(), String> {
    if std::mem::replace(seen, true) {
        return Err(format!("repeated header line \"{content}\""));
    }
    Ok(())
}

/// Parses a `height` or `width` value into its (still unset) slot.
fn set_dim(slot: &mut Option<u32>, key: &str, value: &str) -> Result<(), String> {
    if slot.is_some() {
        return Err(format!("repeated `{key}` line"));
    }
    match value.parse::<u32>() {
        Ok(n) if n > 0 => {
            *slot = Some(n);
            Ok(())
        }
        _ => Err(format!("{key} must be a positive integer, got \"{value}\"")),
    }
}

/// Reads exactly `height` rows of `width` terrain characters; only empty
/// lines may follow them.
fn parse_map_rows<'a>(
    file: &str,
    lines: &mut impl Iterator<Item = (usize, &'a str)>,
    width: u32,
    height: u32,
    map_line: usize,
) -> Result<Vec<bool>, MapError> {
    // Capacity bounded by the text so a lying header cannot exhaust memory.
    let mut blocked = Vec::new();
    let mut last = map_line;
    for row in 0..height {
        let Some((line, content)) = lines.next() else {
            let what = format!("expected {height} map rows, found {row}");
            return Err(parse_err(file, last + 1, what));
        };
        last = line;
        parse_row(content, width, &mut blocked).map_err(|what| parse_err(file, line, what))?;
    }
    if let Some((line, _)) = lines.find(|(_, c)| !c.is_empty()) {
        let what = format!("unexpected text after the {height} map rows");
        return Err(parse_err(file, line, what));
    }
    Ok(blocked)
}

/// Appends one row's obstacle flags; names the first bad column.
fn parse_row(content: &str, width: u32, blocked: &mut Vec<bool>) -> Result<(), String> {
    let mut count = 0u32;
    for (x, ch) in content.chars().enumerate() {
        if BLOCKED.contains(&ch) {
            blocked.push(true);
        } else if PASSABLE.contains(&ch) {
            blocked.push(false);
        } else {
            return Err(format!(
                "bad terrain character {ch:?} at column {} (x = {x}): expected one of . G @ O T S W",
                x + 1
            ));
        }
        count += 1;
    }
    if count != width {
        return Err(format!(
            "row has {count} characters, expected width {width}"
        ));
    }
    Ok(())
}

/// Checks the `version 1` first line.
fn parse_scen_header<'a>(
    file: &str,
    lines: &mut impl Iterator<Item = (usize, &'a str)>,
) -> Result<(), MapError> {
    let content = lines.next().map_or("", |(_, c)| c);
    let mut words = content.split_whitespace();
    match (words.next(), words.next(), words.next()) {
        (Some("version"), Some("1" | "1.0"), None) => Ok(()),
        _ => Err(parse_err(
            file,
            1,
            format!("expected header `version 1`, got \"{content}\""),
        )),
    }
}

/// Parses one agent line against `map`.
fn parse_scen_line(content: &str, map: &CoarseMap) -> Result<StartGoal, String> {
    let fields: Vec<&str> = content.split('\t').map(str::trim).collect();
    if fields.len() != SCEN_FIELDS {
        return Err(format!(
            "expected {SCEN_FIELDS} tab-separated fields (bucket map width height start_x start_y goal_x goal_y optimal_length), found {}",
            fields.len()
        ));
    }
    let int = |i: usize, name: &str| -> Result<i64, String> {
        fields[i]
            .parse::<i64>()
            .map_err(|_| format!("{name} \"{}\" is not an integer", fields[i]))
    };
    int(0, "bucket")?;
    if fields[1].is_empty() {
        return Err("map name field is empty".into());
    }
    check_size(int(2, "width")?, int(3, "height")?, map)?;
    let start = grid_at(map, "start", int(4, "start_x")?, int(5, "start_y")?)?;
    let goal = grid_at(map, "goal", int(6, "goal_x")?, int(7, "goal_y")?)?;
    check_length(fields[8])?;
    Ok(StartGoal { start, goal })
}

fn check_size(width: i64, height: i64, map: &CoarseMap) -> Result<(), String> {
    if width != i64::from(map.width()) || height != i64::from(map.height()) {
        return Err(format!(
            "scenario is for a {width} x {height} map, but the map is {} x {}",
            map.width(),
            map.height()
        ));
    }
    Ok(())
}

/// Free grid at column x, row y.
fn grid_at(map: &CoarseMap, what: &str, x: i64, y: i64) -> Result<GridId, String> {
    let id = i32::try_from(y)
        .ok()
        .zip(i32::try_from(x).ok())
        .and_then(|(r, c)| map.id(r, c));
    match id {
        None => Err(format!(
            "{what} ({x}, {y}) lies outside the {} x {} map",
            map.width(),
            map.height()
        )),
        Some(g) if map.is_blocked(g) => Err(format!("{what} ({x}, {y}) is on an obstacle")),
        Some(g) => Ok(g),
    }
}

fn check_length(field: &str) -> Result<(), String> {
    match field.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(()),
        _ => Err(format!(
            "optimal_length \"{field}\" is not a non-negative number"
        )),
    }
}

/// Records that `line` uses grid `g` as its `what`; rejects reuse.
fn claim(
    seen: &mut HashMap<GridId, usize>,
    g: GridId,
    line: usize,
    what: &str,
    map: &CoarseMap,
) -> Result<(), String> {
    if let Some(&first) = seen.get(&g) {
        let (y, x) = map.row_col(g);
        return Err(format!(
            "{what} ({x}, {y}) is also the {what} on line {first}"
        ));
    }
    seen.insert(g, line);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAP: &str = "type octile\nheight 3\nwidth 4\nmap\n.@..\n..T.\nG...\n";

    fn parse_line(text: &str) -> usize {
        match parse_map("t.map", text) {
            Err(MapError::Parse { line, .. }) => line,
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    fn scen_error(text: &str) -> (usize, String) {
        let map = parse_map("t.map", MAP).unwrap();
        match parse_scenario("t.scen", text, &map) {
            Err(MapError::Parse { line, what, .. }) => (line, what),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn parses_terrain_and_name() {
        let m = parse_map("dir/t.map", MAP).unwrap();
        assert_eq!((m.width(), m.height(), m.name()), (4, 3, "t"));
        assert!(m.is_blocked(m.id(0, 1).unwrap()));
        assert!(m.is_blocked(m.id(1, 2).unwrap()));
        assert!(!m.is_blocked(m.id(2, 0).unwrap()));
        assert_eq!(m.free_count(), 10);
    }

    #[test]
    fn accepts_crlf_trailing_spaces_and_blank_tail() {
        let text = MAP.replace('\n', " \r\n") + "\r\n\r\n";
        assert_eq!(
            parse_map("t.map", &text).unwrap(),
            parse_map("t.map", MAP).unwrap()
        );
    }

    #[test]
    fn header_errors_name_their_line() {
        assert_eq!(parse_line("type octile\nheight 3\nmap\n"), 3);
        assert_eq!(parse_line("type octile\nheight x\nwidth 4\nmap\n"), 2);
        assert_eq!(parse_line("type octile\nheight 3\nwidth 0\nmap\n"), 3);
        assert_eq!(parse_line("type hex\nheight 3\nwidth 4\nmap\n"), 1);
        assert_eq!(parse_line("type octile\nheight 3\nwidth 4\n"), 4);
        assert_eq!(parse_line("type octile\nheight 3\nheight 3\n"), 3);
        assert_eq!(parse_line(""), 1);
    }

    #[test]
    fn row_errors_name_their_line() {
        assert_eq!(parse_line(&MAP.replace(".@..", ".@.")), 5);
        assert_eq!(parse_line(&MAP.replace("..T.", "..T..")), 6);
        assert_eq!(parse_line(&MAP.replace("G...", "G.x.")), 7);
        assert_eq!(parse_line(&MAP.replace("G...\n", "")), 7);
        assert_eq!(parse_line(&format!("{MAP}\n....\n")), 9);
    }

    #[test]
    fn bad_character_names_column() {
        let err = parse_map("t.map", &MAP.replace("G...", "G.x.")).unwrap_err();
        assert_eq!(
            err.to_string(),
            "t.map:7: bad terrain character 'x' at column 3 (x = 2): expected one of . G @ O T S W"
        );
    }

    #[test]
    fn parses_scenario_positions() {
        let map = parse_map("t.map", MAP).unwrap();
        let text = "version 1\n0\tt.map\t4\t3\t0\t0\t3\t2\t5\n0\tt.map\t4\t3\t3\t0\t0\t2\t5.5\n";
        let tasks = parse_scenario("t.scen", text, &map).unwrap();
        let expect = [(0, 11), (3, 8)].map(|(start, goal)| StartGoal { start, goal });
        assert_eq!(tasks, expect);
    }

    #[test]
    fn scenario_errors_name_line_and_cause() {
        let good = "0\tt.map\t4\t3\t0\t0\t3\t2\t5";
        assert_eq!(scen_error("version 2\n").0, 1);
        assert_eq!(scen_error("version 1\n").0, 2);
        let off = scen_error(&format!(
            "version 1\n{good}\n0\tt.map\t4\t3\t3\t200\t0\t2\t1\n"
        ));
        assert_eq!(off, (3, "start (3, 200) lies outside the 4 x 3 map".into()));
        let wall = scen_error("version 1\n0\tt.map\t4\t3\t0\t0\t1\t0\t1\n");
        assert_eq!(wall, (2, "goal (1, 0) is on an obstacle".into()));
        let size = scen_error("version 1\n0\tt.map\t5\t3\t0\t0\t3\t2\t5\n");
        assert_eq!(size.0, 2);
        assert!(size.1.contains("5 x 3"), "{}", size.1);
        let short = scen_error("version 1\n0\tt.map\t4\t3\t0\t0\t3\t2\n");
        assert!(short.1.contains("found 8"), "{}", short.1);
        let nonint = scen_error("version 1\n0\tt.map\t4\t3\ta\t0\t3\t2\t5\n");
        assert_eq!(nonint.1, "start_x \"a\" is not an integer");
        let len = scen_error("version 1\n0\tt.map\t4\t3\t0\t0\t3\t2\tNaN\n");
        assert!(len.1.starts_with("optimal_length"), "{}", len.1);
    }

    #[test]
    fn scenario_rejects_shared_start_or_goal() {
        let dup_start = "version 1\n0\tm\t4\t3\t0\t0\t3\t2\t5\n0\tm\t4\t3\t0\t0\t2\t2\t5\n";
        assert_eq!(
            scen_error(dup_start),
            (3, "start (0, 0) is also the start on line 2".into())
        );
        let dup_goal = "version 1\n0\tm\t4\t3\t0\t0\t3\t2\t5\n\n0\tm\t4\t3\t2\t0\t3\t2\t5\n";
        assert_eq!(
            scen_error(dup_goal),
            (4, "goal (3, 2) is also the goal on line 2".into())
        );
    }

    #[test]
    fn invalid_utf8_names_its_line() {
        let path = std::env::temp_dir().join(format!("hirad-utf8-{}.map", std::process::id()));
        std::fs::write(&path, b"type octile\nheight 1\nwidth 1\nmap\n\xff\n").unwrap();
        let err = load_map(&path);
        std::fs::remove_file(&path).unwrap();
        assert!(
            matches!(err, Err(MapError::Parse { line: 5, .. })),
            "{err:?}"
        );
    }

    #[test]
    fn missing_file_is_io_error() {
        let err = load_map(Path::new("/nonexistent/x.map")).unwrap_err();
        assert!(matches!(err, MapError::Io { ref file, .. } if file == "/nonexistent/x.map"));
    }
}
