//! Result rows of the experiment suites and their CSV / JSON / Markdown
//! files (paper, "Experiment Setup", "Metrics": MS, FP, FT, SN, CA, RT;
//! "Warehouse Lifelong Task Testing": throughput in tasks per 1,000
//! HR-steps).

use crate::runner::EpisodeReport;
use hr_model::map::spec::MapSpec;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One run of a suite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Suite name.
    pub suite: String,
    /// Map label (`random:80:0.1`, `warehouse-a:g1`, a file).
    pub map: String,
    /// AGVs.
    pub agents: usize,
    /// Method (asy, alt, stop-and-go, pibt).
    pub method: String,
    /// Macro policy (`-` for PIBT).
    pub policy: String,
    /// Seed of map, starts, goals, tasks and faults.
    pub seed: u64,
    /// Faulty share of the fleet in percent (0 = no fault layer).
    pub faults_pct: f64,
    /// HR-steps run.
    pub steps: u64,
    /// MS, HR-steps.
    pub makespan: u64,
    /// FP, grids.
    pub flowpath: u64,
    /// FT, HR-steps.
    pub flowtime: u64,
    /// SN: AGVs that reached their goal (one-shot).
    pub success: usize,
    /// Tasks finished (lifelong).
    pub tasks: u64,
    /// Tasks per 1,000 HR-steps (lifelong).
    pub throughput: f64,
    /// Everything arrived / finished within the limits.
    pub finished: bool,
    /// CA: collisions seen by the safety monitor.
    pub collisions: u64,
    /// Kinematic violations.
    pub kinematic: u64,
    /// Obstacle hits.
    pub obstacle: u64,
    /// Off-map positions.
    pub off_map: u64,
    /// RT: wall time of the episode, s.
    pub runtime_s: f64,
    /// Controller step latency p50, us.
    pub p50_us: u64,
    /// p99, us.
    pub p99_us: u64,
    /// Max, us.
    pub max_us: u64,
    /// Fault spells started.
    pub fault_spells: u64,
}

impl Row {
    /// The row of one episode.
    pub fn new(
        suite: &str,
        map: &MapSpec,
        method: &str,
        policy: &str,
        seed: u64,
        faults: Option<f64>,
        r: &EpisodeReport,
    ) -> Row {
        let throughput = if r.steps == 0 {
            0.0
        } else {
            r.tasks_completed as f64 * 1000.0 / r.steps as f64
        };
        Row {
            suite: suite.to_string(),
            map: map_label(map),
            agents: r.agents,
            method: method.to_string(),
            policy: policy.to_string(),
            seed,
            faults_pct: faults.unwrap_or(0.0) * 100.0,
            steps: r.steps,
            makespan: r.makespan_steps,
            flowpath: r.flowpath_grids,
            flowtime: r.flowtime_steps,
            success: r.success,
            tasks: r.tasks_completed,
            throughput,
            finished: r.finished,
            collisions: r.safety.collisions,
            kinematic: r.safety.kinematic_violations,
            obstacle: r.safety.obstacle_hits,
            off_map: r.safety.off_map,
            runtime_s: r.runtime_s,
            p50_us: r.step_p50_us,
            p99_us: r.step_p99_us,
            max_us: r.step_max_us,
            fault_spells: r.faults.spells,
        }
    }

    fn csv_header() -> &'static str {
        "suite,map,agents,method,policy,seed,faults_pct,steps,makespan,flowpath,flowtime,\
         success,tasks,throughput,finished,collisions,kinematic,obstacle,off_map,runtime_s,\
         p50_us,p99_us,max_us,fault_spells"
    }

    fn csv_line(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{},{},{},{},{},{:.3},{},{},{},{}",
            self.suite,
            self.map,
            self.agents,
            self.method,
            self.policy,
            self.seed,
            self.faults_pct,
            self.steps,
            self.makespan,
            self.flowpath,
            self.flowtime,
            self.success,
            self.tasks,
            self.throughput,
            self.finished,
            self.collisions,
            self.kinematic,
            self.obstacle,
            self.off_map,
            self.runtime_s,
            self.p50_us,
            self.p99_us,
            self.max_us,
            self.fault_spells
        )
    }
}

/// Short label of a map spec.
pub fn map_label(spec: &MapSpec) -> String {
    match spec {
        MapSpec::Random { size, density } => format!("random:{size}:{density}"),
        MapSpec::WarehouseA(s) => format!("warehouse-a:{}", s.label()),
        MapSpec::File(p) => p.file_name().map_or_else(
            || p.display().to_string(),
            |f| f.to_string_lossy().into_owned(),
        ),
    }
}

/// The JSON document of one suite run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SuiteFile {
    /// Suite name.
    pub suite: String,
    /// Faulty share in percent (0: none).
    pub faults_pct: f64,
    /// Wall time of the whole suite so far, s.
    pub elapsed_s: f64,
    /// Runs.
    pub rows: Vec<Row>,
    /// Runs that failed: (description, error).
    pub failures: Vec<(String, String)>,
}

/// Collects rows and writes `<out>/<suite>[-faults<P>].{csv,json,md}`.
pub struct SuiteOutput {
    file: SuiteFile,
    stem: PathBuf,
}

impl SuiteOutput {
    /// Creates `out` if needed.
    pub fn new(suite: &str, faults: Option<f64>, out: &Path) -> std::io::Result<SuiteOutput> {
        std::fs::create_dir_all(out)?;
        let pct = faults.unwrap_or(0.0) * 100.0;
        let name = match faults {
            Some(_) => format!("{suite}-faults{pct}"),
            None => suite.to_string(),
        };
        Ok(SuiteOutput {
            file: SuiteFile {
                suite: suite.to_string(),
                faults_pct: pct,
                elapsed_s: 0.0,
                rows: vec![],
                failures: vec![],
            },
            stem: out.join(name),
        })
    }
    /// Path without extension.
    pub fn stem(&self) -> &Path {
        &self.stem
    }
    /// Adds a run.
    pub fn push(&mut self, row: Row) {
        self.file.rows.push(row);
    }
    /// Records a failed run.
    pub fn fail(&mut self, what: String, error: String) {
        self.file.failures.push((what, error));
    }
    /// True when no run saw a collision or kinematic violation.
    pub fn all_safe(&self) -> bool {
        self.file
            .rows
            .iter()
            .all(|r| r.collisions == 0 && r.kinematic == 0)
    }

    /// Writes all three files.
    pub fn write(&mut self, elapsed_s: f64) -> std::io::Result<()> {
        self.file.elapsed_s = elapsed_s;
        let mut csv = String::from(Row::csv_header());
        csv.push('\n');
        for r in &self.file.rows {
            csv.push_str(&r.csv_line());
            csv.push('\n');
        }
        std::fs::write(self.stem.with_extension("csv"), csv)?;
        let json = serde_json::to_string_pretty(&self.file).map_err(std::io::Error::other)?;
        std::fs::write(self.stem.with_extension("json"), json)?;
        std::fs::write(self.stem.with_extension("md"), markdown(&self.file))
    }
}

/// Aggregated over seeds: one line per (map, agents, method, policy).
#[derive(Debug, Default, Clone)]
struct Agg {
    runs: u32,
    finished: u32,
    ms: f64,
    fp: f64,
    ft: f64,
    sn_pct: f64,
    tput: f64,
    ca: u64,
    rt: f64,
    p99: f64,
}

impl Agg {
    fn add(&mut self, r: &Row) {
        self.runs += 1;
        self.finished += r.finished as u32;
        self.ms += r.makespan as f64;
        self.fp += r.flowpath as f64;
        self.ft += r.flowtime as f64;
        self.sn_pct += 100.0 * r.success as f64 / r.agents.max(1) as f64;
        self.tput += r.throughput;
        self.ca += r.collisions + r.kinematic;
        self.rt += r.runtime_s;
        self.p99 += r.p99_us as f64;
    }
}

/// (map kind, world size, map, agents, method, policy): random worlds sort
/// by size, not by label.
type AggKey = (String, u32, String, usize, String, String);

fn map_order(label: &str) -> (String, u32) {
    let mut parts = label.split(':');
    let kind = parts.next().unwrap_or_default().to_string();
    let size = parts.next().and_then(|p| p.parse().ok()).unwrap_or(0);
    (kind, size)
}

fn aggregate(rows: &[Row]) -> BTreeMap<AggKey, Agg> {
    let mut m: BTreeMap<AggKey, Agg> = BTreeMap::new();
    for r in rows {
        let (kind, size) = map_order(&r.map);
        let key = (
            kind,
            size,
            r.map.clone(),
            r.agents,
            r.method.clone(),
            r.policy.clone(),
        );
        m.entry(key).or_default().add(r);
    }
    m
}

/// The Markdown table of a suite file: means over seeds.
pub fn markdown(f: &SuiteFile) -> String {
    let lifelong = f.suite == "warehouse";
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Suite `{}`, faults {}%, {} runs, {:.0} s wall time. Means over seeds; \
         MS/FT in HR-steps, FP in grids, CA = collisions + kinematic violations (sum), \
         RT = episode wall time (s), p99 = controller step latency (us).\n",
        f.suite,
        f.faults_pct,
        f.rows.len(),
        f.elapsed_s
    );
    if lifelong {
        s.push_str("| map | AGVs | method | policy | runs | done | MS | tasks/1k steps | FT/task | FP | CA | RT | p99 |\n");
        s.push_str("|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    } else {
        s.push_str("| map | AGVs | method | policy | runs | done | MS | FP | FT | SN % | CA | RT | p99 |\n");
        s.push_str("|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    }
    for ((_, _, map, n, method, policy), a) in aggregate(&f.rows) {
        let k = a.runs.max(1) as f64;
        let mid = if lifelong {
            let tasks: f64 = f
                .rows
                .iter()
                .filter(|r| {
                    r.map == map && r.agents == n && r.method == method && r.policy == policy
                })
                .map(|r| r.tasks as f64)
                .sum();
            format!(
                "{:.0} | {:.2} | {:.0} | {:.0}",
                a.ms / k,
                a.tput / k,
                a.ft / tasks.max(1.0),
                a.fp / k
            )
        } else {
            format!(
                "{:.0} | {:.0} | {:.0} | {:.1}",
                a.ms / k,
                a.fp / k,
                a.ft / k,
                a.sn_pct / k
            )
        };
        let _ = writeln!(
            s,
            "| {map} | {n} | {method} | {policy} | {} | {} | {mid} | {} | {:.1} | {:.0} |",
            a.runs,
            a.finished,
            a.ca,
            a.rt / k,
            a.p99 / k
        );
    }
    for (what, err) in &f.failures {
        let _ = writeln!(s, "\nFailed: {what}: {err}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(method: &str, ms: u64) -> Row {
        let r = EpisodeReport {
            agents: 4,
            steps: 100,
            makespan_steps: ms,
            success: 4,
            finished: true,
            ..Default::default()
        };
        Row::new(
            "random",
            &MapSpec::Random {
                size: 40,
                density: 0.1,
            },
            method,
            "greedy",
            1,
            None,
            &r,
        )
    }

    #[test]
    fn markdown_averages_over_seeds() {
        let f = SuiteFile {
            suite: "random".into(),
            faults_pct: 0.0,
            elapsed_s: 1.0,
            rows: vec![row("asy", 100), row("asy", 200), row("pibt", 50)],
            failures: vec![],
        };
        let md = markdown(&f);
        assert!(
            md.contains("| random:40:0.1 | 4 | asy | greedy | 2 | 2 | 150 |"),
            "{md}"
        );
        assert!(md.contains("| pibt |"));
    }

    #[test]
    fn csv_line_has_every_column() {
        let r = row("asy", 10);
        let cols = Row::csv_header().split(',').count();
        assert_eq!(r.csv_line().split(',').count(), cols);
    }
}
