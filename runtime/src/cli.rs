//! `hirad run`: the controller process with static one-shot goals. Goals
//! come from the map spec (random maps: the seeded start/goal pairs;
//! MovingAI maps: the first N pairs of `--scen`), set once at start; the
//! run stops when every AGV rests on its goal, or after `--steps`. Lifelong
//! warehouse tasks need the task source of the simulator: use
//! `agv-sim control` (or `agv-sim demo`) for those. Drivers are started
//! separately (`agv-sim drive`) with the same map, seed, fleet and prefix.

use super::{Clock, Flow, HookError, RuntimeConfig, StepHook, StepView, run};
use controller::dvc::{Controller, ControllerConfig, Scheduler};
use hr_model::fleet_args::FleetArgs;
use hr_model::map::{CoarseMap, GridId};
use hr_model::placement::{Fleet, Placement};
use shm_types::link::{LinkArgs, LinkConfig};
use std::time::Duration;

/// Options of `hirad run`.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// Prefix and drivers of the run (the drivers use the same).
    #[command(flatten)]
    pub link: LinkArgs,
    /// Map (random:SIZE:DENSITY or a .map file with --scen), fleet, seed.
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// lockstep, wall (100 ms) or wall:MS.
    #[arg(long, default_value = "lockstep")]
    pub clock: Clock,
    /// asy (Asy-DVC) or alt (Alt-DVC).
    #[arg(long, default_value = "asy")]
    pub mode: Scheduler,
    /// Hard cap on HR-steps.
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    /// Seconds a silent driver is waited for before it is held as lost.
    #[arg(long, default_value_t = 2.0)]
    pub driver_timeout: f64,
    /// Print one JSON object as the last line.
    #[arg(long)]
    pub json: bool,
}

/// Errors of [`run_cli`].
#[derive(Debug, thiserror::Error)]
pub enum RunCliError {
    /// Map or scenario unusable.
    #[error("map: {0}")]
    Placement(#[from] hr_model::placement::PlacementError),
    /// Warehouse maps run lifelong tasks.
    #[error(
        "warehouse maps run lifelong tasks, which `hirad run` does not serve: use `agv-sim control` or `agv-sim demo`"
    )]
    Lifelong,
    /// Bad timing value.
    #[error("--driver-timeout {0} is not a positive number of seconds")]
    Timeout(f64),
    /// Configuration.
    #[error(transparent)]
    Config(#[from] super::RuntimeConfigError),
    /// Controller construction.
    #[error(transparent)]
    Build(#[from] controller::dvc::BuildError),
    /// The loop failed.
    #[error(transparent)]
    Run(#[from] super::RunError),
}

/// The one-shot goal hook: sets each AGV's goal once, stops when all rest on it.
pub struct OneShotGoals {
    map: CoarseMap,
    goals: Vec<GridId>,
    /// HR-step at which every AGV was first at rest on its goal.
    pub all_arrived_at: Option<u64>,
}

impl OneShotGoals {
    /// Goal `goals[i]` for AGV i.
    pub fn new(map: CoarseMap, goals: Vec<GridId>) -> OneShotGoals {
        OneShotGoals {
            map,
            goals,
            all_arrived_at: None,
        }
    }
    /// AGVs at rest on their goal in `view`.
    pub fn arrived(&self, view: &StepView<'_>) -> usize {
        view.states
            .iter()
            .zip(&self.goals)
            .filter(|(s, g)| {
                s.velocity == 0 && self.map.hr().grid_at_center(s.x_cells, s.y_cells) == Some(**g)
            })
            .count()
    }
}

impl StepHook for OneShotGoals {
    fn on_start(&mut self, _: &StepView<'_>, ctl: &mut Controller) -> Result<Flow, HookError> {
        for (i, &g) in self.goals.iter().enumerate() {
            ctl.set_goal(i as u32, g)?;
        }
        Ok(Flow::Continue)
    }
    fn after_step(&mut self, view: &StepView<'_>, _: &mut Controller) -> Result<Flow, HookError> {
        if self.arrived(view) == self.goals.len() {
            self.all_arrived_at = Some(view.step);
            return Ok(Flow::Stop);
        }
        Ok(Flow::Continue)
    }
}

/// Runs `hirad run`.
pub fn run_cli(a: &RunArgs) -> Result<(), RunCliError> {
    let Placement { map, fleet } = a.fleet.place()?;
    let Fleet::OneShot(pairs) = fleet else {
        return Err(RunCliError::Lifelong);
    };
    if !(a.driver_timeout.is_finite() && a.driver_timeout > 0.0) {
        return Err(RunCliError::Timeout(a.driver_timeout));
    }
    let cfg = RuntimeConfig::builder(a.fleet.agents, a.link.drivers)
        .prefix(&a.link.prefix)
        .clock(a.clock)
        .max_steps(a.steps)
        .driver_timeout(Duration::from_secs_f64(a.driver_timeout))
        .build()?;
    let mut ctl = Controller::builder(map.clone(), a.fleet.agents)
        .config(ControllerConfig {
            scheduler: a.mode,
            guidance_off_thread: true,
            ..ControllerConfig::default()
        })
        .build()?;
    let goals = pairs.iter().map(|p| p.goal).collect();
    let mut hook = OneShotGoals::new(map, goals);
    let r = run(&cfg, &mut ctl, &mut hook)?;
    let t = &r.telemetry;
    println!(
        "steps {}  end {:?}  all arrived {:?}  lost drivers {:?}",
        r.steps, r.end, hook.all_arrived_at, r.lost_drivers
    );
    println!(
        "step latency p50/p99/max {}/{}/{} us  deadline misses {}  frame faults {}  state faults {}",
        t.step_p50_us,
        t.step_p99_us,
        t.step_max_us,
        t.deadline_misses,
        t.frame_faults,
        t.state_faults
    );
    if a.json {
        println!(
            "{{\"agents\":{},\"steps\":{},\"all_arrived_at\":{},\"step_p50_us\":{},\"step_p99_us\":{},\"step_max_us\":{},\"deadline_misses\":{},\"frame_faults\":{},\"state_faults\":{},\"drivers_lost\":{}}}",
            a.fleet.agents,
            r.steps,
            hook.all_arrived_at
                .map_or("null".to_string(), |s| s.to_string()),
            t.step_p50_us,
            t.step_p99_us,
            t.step_max_us,
            t.deadline_misses,
            t.frame_faults,
            t.state_faults,
            t.drivers_lost
        );
    }
    Ok(())
}

/// Options of `hirad operator`.
#[derive(clap::Args, Debug, Clone)]
pub struct OperatorArgs {
    /// iceoryx2 prefix of the running controller.
    #[arg(long, default_value = "hirad_")]
    pub prefix: String,
    /// Seconds to wait for the controller's reply.
    #[arg(long, default_value_t = 2.0)]
    pub timeout: f64,
    /// What to do.
    #[command(subcommand)]
    pub action: OperatorAction,
}

/// One operator request.
#[derive(clap::Subcommand, Debug, Clone, Copy, PartialEq, Eq)]
pub enum OperatorAction {
    /// Pause one AGV: it brakes to a grid center and holds.
    Pause {
        /// AGV id.
        agv: u32,
    },
    /// Resume one AGV.
    Resume {
        /// AGV id.
        agv: u32,
    },
    /// Pause the whole fleet.
    PauseAll,
    /// Resume the whole fleet.
    ResumeAll,
    /// Mark a grid blocked (maintenance zone).
    Block {
        /// Grid id, `row * width + col`.
        grid: u32,
    },
    /// Mark a blocked grid free again.
    Unblock {
        /// Grid id, `row * width + col`.
        grid: u32,
    },
    /// Take an AGV out of service (it holds and loses its goal).
    OutOfService {
        /// AGV id.
        agv: u32,
    },
    /// Return an AGV to service.
    InService {
        /// AGV id.
        agv: u32,
    },
}

impl OperatorAction {
    /// The wire op code and target.
    pub fn request(self) -> (u8, u32) {
        use shm_types::operator_op as op;
        match self {
            OperatorAction::Pause { agv } => (op::PAUSE, agv),
            OperatorAction::Resume { agv } => (op::RESUME, agv),
            OperatorAction::PauseAll => (op::PAUSE_ALL, 0),
            OperatorAction::ResumeAll => (op::RESUME_ALL, 0),
            OperatorAction::Block { grid } => (op::BLOCK_GRID, grid),
            OperatorAction::Unblock { grid } => (op::UNBLOCK_GRID, grid),
            OperatorAction::OutOfService { agv } => (op::OUT_OF_SERVICE, agv),
            OperatorAction::InService { agv } => (op::IN_SERVICE, agv),
        }
    }
}

/// Errors of `hirad operator`.
#[derive(Debug, thiserror::Error)]
pub enum OperatorCliError {
    /// Bad timeout.
    #[error("--timeout {0} is not a positive number of seconds")]
    Timeout(f64),
    /// Configuration.
    #[error(transparent)]
    Config(#[from] shm_types::link::LinkConfigError),
    /// The request failed.
    #[error("{action:?}: {source}")]
    Request {
        /// What was asked.
        action: OperatorAction,
        /// Why it failed.
        source: shm_types::link::operator::OperatorRequestError,
    },
}

/// Runs `hirad operator`: sends one request, prints the controller's answer.
pub fn operator_cli(a: &OperatorArgs) -> Result<(), OperatorCliError> {
    if !(a.timeout.is_finite() && a.timeout > 0.0) {
        return Err(OperatorCliError::Timeout(a.timeout));
    }
    // Fleet and drivers do not matter to the operator service.
    let cfg = LinkConfig::builder(1, 1).prefix(&a.prefix).build()?;
    let wrap = |source| OperatorCliError::Request {
        action: a.action,
        source,
    };
    let client = shm_types::link::operator::OperatorClient::open(&cfg).map_err(wrap)?;
    let (op, target) = a.action.request();
    let reply = client
        .request(op, target, Duration::from_secs_f64(a.timeout))
        .map_err(wrap)?;
    println!(
        "{:?}: ok, effective from HR-step {}",
        a.action, reply.effective_step
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operator_cli_refuses_a_bad_timeout_before_connecting() {
        for timeout in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let a = OperatorArgs {
                prefix: "hirad_t_none_".into(),
                timeout,
                action: OperatorAction::PauseAll,
            };
            let e = operator_cli(&a).unwrap_err();
            assert!(matches!(e, OperatorCliError::Timeout(_)), "{e}");
            assert!(e.to_string().contains("--timeout"), "{e}");
        }
    }
}
