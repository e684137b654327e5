//! Experiment suites of the paper's "Experiment" section, run through the
//! in-process runner: "Random Map Testing" (worlds 40/80/160, fleets
//! 64..2048, infeasible cells skipped), "Warehouse Lifelong Task Testing"
//! (Layout-A G1/G2, lifelong tasks) and MovingAI benchmark maps; each
//! optionally with the OHSMD-style fault layer. Every method runs on the
//! same maps with the same seeds. Results go to `--out` as CSV, JSON and a
//! Markdown table (see [`crate::results`]).

use crate::baselines::PibtFleet;
use crate::eval::EvalArgs;
use crate::fleet::FleetControl;
use crate::policy::PolicyName;
use crate::results::{Row, SuiteOutput};
use crate::runner::{Episode, EpisodeLimits, EpisodeReport};
use crate::scenario::{self, Scenario};
use agv_driver::faults::FaultConfig;
use clap::Args;
use controller::dvc::{Controller, ControllerConfig, Scheduler};
use hr_model::map::spec::MapSpec;
use hr_model::map::warehouse::WarehouseSize;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

type BoxError = Box<dyn std::error::Error>;

/// The suites.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SuiteName {
    /// Random worlds, one-shot start/goal pairs.
    Random,
    /// Warehouse Layout-A, lifelong tasks.
    Warehouse,
    /// A MovingAI `--map X.map --scen Y.scen` pair, first N agents.
    Movingai,
}

impl SuiteName {
    /// Lower-case name.
    pub fn label(self) -> &'static str {
        match self {
            SuiteName::Random => "random",
            SuiteName::Warehouse => "warehouse",
            SuiteName::Movingai => "movingai",
        }
    }
}

/// Fleet-control methods compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// HiRAD with the Asy-DVC or the Alt-DVC (O(n^2) per step) scheduler.
    Hirad(Scheduler),
    /// Discrete stop-and-go baseline (Asy, every move one Mvx).
    StopAndGo,
    /// PIBT executed as synchronous Mvx rounds.
    Pibt,
}

impl Method {
    /// Every method, in the order `--help` lists them.
    pub const ALL: [Method; 4] = [
        Method::Hirad(Scheduler::Asy),
        Method::Hirad(Scheduler::Alt),
        Method::StopAndGo,
        Method::Pibt,
    ];

    /// Lower-case name.
    pub fn label(self) -> &'static str {
        match self {
            Method::Hirad(s) => s.label(),
            Method::StopAndGo => "stop-and-go",
            Method::Pibt => "pibt",
        }
    }
    fn uses_policy(self) -> bool {
        self != Method::Pibt
    }
}

impl clap::ValueEnum for Method {
    fn value_variants<'a>() -> &'a [Method] {
        &Method::ALL
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.label()))
    }
}

/// Options of `agv-sim eval --suite NAME` (the eval options --tasks,
/// --max-steps, --endurance, --seed (first seed), --map/--scen (movingai)
/// apply too).
#[derive(Args, Debug, Clone)]
pub struct SuiteArgs {
    /// Run an experiment suite instead of one episode.
    #[arg(long)]
    pub suite: Option<SuiteName>,
    /// Output directory of the suite's CSV, JSON and Markdown files.
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// Obstacle density of random worlds.
    #[arg(long, default_value_t = 0.1)]
    pub density: f64,
    /// Seeded maps (random) or seeds (warehouse) per cell.
    #[arg(long, default_value_t = 3)]
    pub maps: u64,
    /// Random world sizes.
    #[arg(long, value_delimiter = ',', default_value = "40,80,160")]
    pub worlds: Vec<u32>,
    /// Fleet sizes (default: the paper's for each suite; required for movingai).
    #[arg(long, value_delimiter = ',')]
    pub fleets: Vec<usize>,
    /// Methods: asy, alt, stop-and-go, pibt.
    #[arg(long, value_delimiter = ',', default_value = "asy,stop-and-go,pibt")]
    pub methods: Vec<Method>,
    /// Macro policies of the HiRAD methods: greedy, learned.
    #[arg(long, value_delimiter = ',', default_value = "greedy")]
    pub policies: Vec<PolicyName>,
}

/// One run of a suite.
#[derive(Debug, Clone)]
struct Cell {
    map: MapSpec,
    agents: usize,
    seed: u64,
    method: Method,
    policy: Option<PolicyName>,
}

/// The paper's infeasible cells: 256+ AGVs on 40x40, 1024+ on 80x80.
pub fn random_cell_feasible(world: u32, agents: usize) -> bool {
    match world {
        0..=40 => agents < 256,
        41..=80 => agents < 1024,
        _ => true,
    }
}

fn warehouse_layouts(fleets: &[usize]) -> Vec<(WarehouseSize, Vec<usize>)> {
    let pick = |default: &[usize]| {
        if fleets.is_empty() {
            default.to_vec()
        } else {
            fleets.to_vec()
        }
    };
    vec![
        (WarehouseSize::G1, pick(&[100, 200])),
        (WarehouseSize::G2, pick(&[100, 200, 300, 400])),
    ]
}

/// (map, agents, seed) of every cell of the suite, before methods.
fn instances(
    name: SuiteName,
    eval: &EvalArgs,
    a: &SuiteArgs,
) -> Result<Vec<(MapSpec, usize, u64)>, BoxError> {
    let seeds: Vec<u64> = (0..a.maps.max(1)).map(|k| eval.fleet.seed + k).collect();
    let mut out = vec![];
    match name {
        SuiteName::Random => {
            let fleets = if a.fleets.is_empty() {
                vec![64, 128, 256, 512, 1024, 2048]
            } else {
                a.fleets.clone()
            };
            for &w in &a.worlds {
                for &n in fleets.iter().filter(|&&n| random_cell_feasible(w, n)) {
                    let spec = MapSpec::Random {
                        size: w,
                        density: a.density,
                    };
                    out.extend(seeds.iter().map(|&s| (spec.clone(), n, s)));
                }
            }
        }
        SuiteName::Warehouse => {
            for (size, fleets) in warehouse_layouts(&a.fleets) {
                for n in fleets {
                    let spec = MapSpec::WarehouseA(size);
                    out.extend(seeds.iter().map(|&s| (spec.clone(), n, s)));
                }
            }
        }
        SuiteName::Movingai => {
            if !matches!(eval.fleet.map, MapSpec::File(_)) || eval.fleet.scen.is_none() {
                return Err("suite movingai needs --map X.map --scen Y.scen".into());
            }
            if a.fleets.is_empty() {
                return Err("suite movingai needs --fleets N[,N...]".into());
            }
            for &n in &a.fleets {
                out.push((eval.fleet.map.clone(), n, eval.fleet.seed));
            }
        }
    }
    Ok(out)
}

fn cells(name: SuiteName, eval: &EvalArgs, a: &SuiteArgs) -> Result<Vec<Cell>, BoxError> {
    if a.methods.is_empty() || a.policies.is_empty() {
        return Err("--methods and --policies must not be empty".into());
    }
    let mut out = vec![];
    for (map, agents, seed) in instances(name, eval, a)? {
        for &method in &a.methods {
            let policies: Vec<Option<PolicyName>> = if method.uses_policy() {
                a.policies.iter().copied().map(Some).collect()
            } else {
                vec![None]
            };
            for policy in policies {
                out.push(Cell {
                    map: map.clone(),
                    agents,
                    seed,
                    method,
                    policy,
                });
            }
        }
    }
    Ok(out)
}

fn run_with<C: FleetControl>(
    ctl: C,
    sc: &mut Scenario,
    limits: EpisodeLimits,
    faults: Option<FaultConfig>,
) -> Result<EpisodeReport, BoxError> {
    let one_shot = sc.workload.is_one_shot();
    let mut ep = Episode::new(ctl, &sc.starts, sc.workload.source(), one_shot)?;
    if let Some(f) = faults {
        ep = ep.with_faults(f);
    }
    Ok(ep.run(limits)?)
}

fn run_cell(cell: &Cell, eval: &EvalArgs) -> Result<EpisodeReport, BoxError> {
    let mut sc = scenario::build(
        &cell.map,
        eval.fleet.scen.as_deref(),
        cell.agents,
        cell.seed,
        eval.tasks,
    )?;
    let (limits, faults) = (eval.limits(), eval.fault_config(cell.seed)?);
    let (scheduler, stop_and_go) = match cell.method {
        Method::Pibt => {
            let fleet =
                PibtFleet::new(sc.map.clone(), cell.agents, cell.seed).cautious(faults.is_some());
            return run_with(fleet, &mut sc, limits, faults);
        }
        Method::Hirad(s) => (s, false),
        Method::StopAndGo => (Scheduler::Asy, true),
    };
    let config = ControllerConfig {
        scheduler,
        stop_and_go,
        command_latency_steps: eval.command_latency,
        ..ControllerConfig::default()
    };
    let policy = cell.policy.unwrap_or(PolicyName::Greedy);
    let ctl = Controller::builder(sc.map.clone(), cell.agents)
        .config(config)
        .policy(policy.make(cell.agents)?)
        .build()?;
    run_with(ctl, &mut sc, limits, faults)
}

fn describe(cell: &Cell) -> String {
    let policy = cell.policy.map_or("-", PolicyName::label);
    format!(
        "{} n={} seed={} {}/{}",
        crate::results::map_label(&cell.map),
        cell.agents,
        cell.seed,
        cell.method.label(),
        policy
    )
}

/// Runs the suite selected by `--suite`, writing results as it goes.
pub fn run_suite(eval: &EvalArgs, a: &SuiteArgs) -> Result<ExitCode, BoxError> {
    let name = a.suite.ok_or("no --suite given")?;
    if !(0.0..1.0).contains(&a.density) {
        return Err(format!("--density {} is not in [0, 1)", a.density).into());
    }
    let fault = eval.faults;
    let cells = cells(name, eval, a)?;
    let mut out = SuiteOutput::new(name.label(), fault, &a.out)?;
    let started = Instant::now();
    tracing::info!(
        "suite {}: {} runs -> {}",
        name.label(),
        cells.len(),
        a.out.display()
    );
    for (k, cell) in cells.iter().enumerate() {
        let t0 = Instant::now();
        let label = describe(cell);
        match run_cell(cell, eval) {
            Ok(r) => {
                let policy = cell.policy.map_or("-", PolicyName::label);
                let row = Row::new(
                    name.label(),
                    &cell.map,
                    cell.method.label(),
                    policy,
                    cell.seed,
                    fault,
                    &r,
                );
                tracing::info!(
                    "[{}/{}] {label}: MS {} SN {}/{} CA {} done in {:.1} s",
                    k + 1,
                    cells.len(),
                    r.makespan_steps,
                    r.success,
                    r.agents,
                    r.safety.collisions,
                    t0.elapsed().as_secs_f64()
                );
                out.push(row);
            }
            Err(e) => {
                tracing::error!("[{}/{}] {label}: FAILED: {e}", k + 1, cells.len());
                out.fail(label, e.to_string());
            }
        }
        out.write(started.elapsed().as_secs_f64())?;
    }
    let elapsed = started.elapsed().as_secs_f64();
    out.write(elapsed)?;
    tracing::info!(
        "suite {} took {elapsed:.1} s; wrote {}",
        name.label(),
        out.stem().display()
    );
    Ok(if out.all_safe() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::results::SuiteFile;
    use clap::FromArgMatches;

    fn parse<A: Args + FromArgMatches>(args: &[&str]) -> A {
        let cmd = A::augment_args(clap::Command::new("t").no_binary_name(true));
        A::from_arg_matches(&cmd.try_get_matches_from(args).unwrap()).unwrap()
    }

    #[test]
    fn every_row_is_at_or_above_its_lower_bounds() {
        let out = std::env::temp_dir().join(format!("hirad-suite-bounds-{}", std::process::id()));
        let dir = out.to_str().unwrap();
        let eval: EvalArgs = parse(&["--seed", "4"]);
        let suite: SuiteArgs = parse(&[
            "--suite",
            "random",
            "--worlds",
            "20,30",
            "--fleets",
            "8,32",
            "--maps",
            "2",
            "--methods",
            "asy,stop-and-go,pibt",
            "--out",
            dir,
        ]);
        assert_eq!(run_suite(&eval, &suite).unwrap(), ExitCode::SUCCESS);
        let text = std::fs::read_to_string(out.join("random.json")).unwrap();
        let file: SuiteFile = serde_json::from_str(&text).unwrap();
        assert_eq!((file.rows.len(), file.failures.len()), (2 * 2 * 2 * 3, 0));
        for r in &file.rows {
            // MS and FT count arrived AGVs only: every AGV must have arrived.
            assert!(r.finished && r.success == r.agents, "{r:?}");
            let (ms, ft) = (r.bounds.makespan_lb_steps, r.bounds.flowtime_lb_steps);
            assert!(ms.is_some_and(|lb| lb > 0 && r.makespan >= lb), "{r:?}");
            assert!(ft.is_some_and(|lb| r.flowtime >= lb), "{r:?}");
            assert!(r.ratios.makespan_over_lb.is_some_and(|x| x >= 1.0), "{r:?}");
        }
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn skips_the_papers_infeasible_cells() {
        assert!(random_cell_feasible(40, 128));
        assert!(!random_cell_feasible(40, 256));
        assert!(random_cell_feasible(80, 512));
        assert!(!random_cell_feasible(80, 1024));
        assert!(random_cell_feasible(160, 2048));
    }
}
