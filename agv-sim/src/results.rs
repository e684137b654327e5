//! Result rows of the experiment suites and their CSV / JSON / Markdown
//! files (paper, "Experiment Setup", "Metrics": MS, FP, FT, SN, CA, RT;
//! "Warehouse Lifelong Task Testing": throughput in tasks per 1,000
//! HR-steps).

use crate::bounds::{Bounds, Ratios};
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
    /// The kinematic bounds of the run.
    #[serde(flatten)]
    pub bounds: Bounds,
    /// MS, FT and the throughput over them.
    #[serde(flatten)]
    pub ratios: Ratios,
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
            throughput: r.throughput_per_1000(),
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
            bounds: r.bounds,
            ratios: r.ratios(),
        }
    }

    fn csv_header() -> &'static str {
        "suite,map,agents,method,policy,seed,faults_pct,steps,makespan,flowpath,flowtime,\
         success,tasks,throughput,finished,collisions,kinematic,obstacle,off_map,runtime_s,\
         p50_us,p99_us,max_us,fault_spells,makespan_lb_steps,makespan_over_lb,\
         flowtime_lb_steps,flowtime_over_lb,task_lb_steps_mean,throughput_ub_per_1000,\
         throughput_over_ub"
    }

    fn csv_line(&self) -> String {
        // An empty field where a bound does not apply.
        let int = |x: Option<u64>| x.map_or(String::new(), |x| x.to_string());
        let real = |x: Option<f64>| x.map_or(String::new(), |x| format!("{x:.3}"));
        let (b, q) = (&self.bounds, &self.ratios);
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{},{},{},{},{},{:.3},{},{},{},{},{},{},{},{},{},{},{}",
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
            self.fault_spells,
            int(b.makespan_lb_steps),
            real(q.makespan_over_lb),
            int(b.flowtime_lb_steps),
            real(q.flowtime_over_lb),
            real(b.task_lb_steps_mean),
            real(b.throughput_ub_per_1000),
            real(q.throughput_over_ub)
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

/// Mean of a column some rows have (a bound that does not apply is left
/// out).
#[derive(Debug, Default, Clone, Copy)]
struct Mean {
    sum: f64,
    n: u32,
}

impl Mean {
    fn add(&mut self, x: Option<f64>) {
        if let Some(x) = x {
            self.sum += x;
            self.n += 1;
        }
    }
    fn show(self, decimals: usize) -> String {
        match self.n {
            0 => "-".into(),
            n => format!("{:.*}", decimals, self.sum / n as f64),
        }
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
    ms_lb: Mean,
    ft_lb: Mean,
    tput_ub: Mean,
    tput_ratio: Mean,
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
        self.ms_lb.add(r.ratios.makespan_over_lb);
        self.ft_lb.add(r.ratios.flowtime_over_lb);
        self.tput_ub.add(r.bounds.throughput_ub_per_1000);
        self.tput_ratio.add(r.ratios.throughput_over_ub);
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
         RT = episode wall time (s), p99 = controller step latency (us); LB and UB are the \
         kinematic bounds of one AGV alone on the empty map (MS/LB, FT/LB; UB = throughput \
         upper bound, tasks/UB the throughput over it).\n",
        f.suite,
        f.faults_pct,
        f.rows.len(),
        f.elapsed_s
    );
    if lifelong {
        s.push_str("| map | AGVs | method | policy | runs | done | MS | tasks/1k steps | UB | tasks/UB | FT/task | FP | CA | RT | p99 |\n");
    } else {
        s.push_str("| map | AGVs | method | policy | runs | done | MS | MS/LB | FP | FT | FT/LB | SN % | CA | RT | p99 |\n");
    }
    s.push_str("|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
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
                "{:.0} | {:.2} | {} | {} | {:.0} | {:.0}",
                a.ms / k,
                a.tput / k,
                a.tput_ub.show(2),
                a.tput_ratio.show(3),
                a.ft / tasks.max(1.0),
                a.fp / k
            )
        } else {
            format!(
                "{:.0} | {} | {:.0} | {:.0} | {} | {:.1}",
                a.ms / k,
                a.ms_lb.show(3),
                a.fp / k,
                a.ft / k,
                a.ft_lb.show(3),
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
        row_of(method, &r)
    }

    /// A suite file of `rows`.
    fn file(suite: &str, rows: Vec<Row>) -> SuiteFile {
        SuiteFile {
            suite: suite.into(),
            faults_pct: 0.0,
            elapsed_s: 1.0,
            rows,
            failures: vec![],
        }
    }

    fn row_of(method: &str, r: &EpisodeReport) -> Row {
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
            r,
        )
    }

    #[test]
    fn markdown_averages_over_seeds() {
        let rows = vec![row("asy", 100), row("asy", 200), row("pibt", 50)];
        let md = markdown(&file("random", rows));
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

    #[test]
    fn bounds_and_ratios_reach_csv_json_and_markdown() {
        let r = EpisodeReport {
            makespan_steps: 150,
            flowtime_steps: 400,
            bounds: Bounds {
                makespan_lb_steps: Some(100),
                flowtime_lb_steps: Some(320),
                ..Bounds::default()
            },
            ..Default::default()
        };
        let row = row_of("asy", &r);
        assert_eq!(row.ratios.makespan_over_lb, Some(1.5));
        assert_eq!(row.ratios.flowtime_over_lb, Some(1.25));
        assert!(
            row.csv_line().ends_with(",100,1.500,320,1.250,,,"),
            "{}",
            row.csv_line()
        );
        let json = serde_json::to_value(&row).unwrap();
        assert_eq!(json["makespan_lb_steps"], 100, "flat in the row: {json}");
        assert_eq!(serde_json::from_value::<Row>(json).unwrap(), row);
        let md = markdown(&file("random", vec![row]));
        assert!(md.contains("| MS | MS/LB | FP | FT | FT/LB |"), "{md}");
        assert!(md.contains("| 150 | 1.500 | 0 | 400 | 1.250 |"), "{md}");
    }

    #[test]
    fn lifelong_rows_carry_the_throughput_bound() {
        // One task on a 10 x 1 corridor: 3 grids to the pick-up, 6 on.
        let map = hr_model::map::CoarseMap::new_free("t", 10, 1).unwrap();
        let bounds = Bounds::lifelong(&map, 2, [(0, Some(3), 9)]);
        let r = EpisodeReport {
            agents: 2,
            steps: 1000,
            tasks_completed: 5,
            bounds,
            ..Default::default()
        };
        let row = Row::new(
            "warehouse",
            &MapSpec::WarehouseA(hr_model::map::warehouse::WarehouseSize::G1),
            "asy",
            "greedy",
            1,
            None,
            &r,
        );
        // 11 + 17 HR-steps: a run of k grids takes 2k + 5.
        assert_eq!(bounds.task_lb_steps_mean, Some(28.0));
        assert_eq!(bounds.throughput_ub_per_1000, Some(2000.0 / 28.0));
        assert_eq!(row.ratios.throughput_over_ub, Some(5.0 / (2000.0 / 28.0)));
        assert!(
            row.csv_line().ends_with(",28.000,71.429,0.070"),
            "{}",
            row.csv_line()
        );
        let md = markdown(&file("warehouse", vec![row]));
        assert!(md.contains("| tasks/1k steps | UB | tasks/UB |"), "{md}");
        assert!(md.contains("| 5.00 | 71.43 | 0.070 |"), "{md}");
    }
}
