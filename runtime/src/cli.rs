//! `hirad run`: the controller process with static one-shot goals. Goals
//! come from the map spec (random maps: the seeded start/goal pairs;
//! MovingAI maps: the first N pairs of `--scen`), set once at start; the
//! run stops when every AGV rests on its goal, or after `--steps`. Lifelong
//! warehouse tasks need the task source of the simulator: use
//! `agv-sim control` (or `agv-sim demo`) for those. Drivers are started
//! separately (`agv-sim drive`) with the same map, seed, fleet and prefix.

use super::policy::{GuidePlanning, PolicyName};
use super::{Clock, Flow, HookError, RuntimeConfig, StepHook, StepView, run};
use crate::rt::RtConfig;
use controller::dvc::{Controller, ControllerConfig, Following, Scheduler};
use controller::policy::MacroPolicy;
use controller::policy::guide_path::GuidePathConfig;
use controller::policy::learned::PolicyLoadError;
use hr_model::fleet_args::FleetArgs;
use hr_model::map::{CoarseMap, GridId};
use hr_model::placement::{Fleet, Placement};
use shm_types::link::{LinkArgs, LinkConfig};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// The options of a controller process (`hirad run`, `agv-sim control`,
/// and the demo, which passes them on): clock and deadline, scheduler,
/// policy, vehicle latency, clearance, and where it serves its live view
/// and metrics. Every one is also a key of the site file (`--config`).
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct ControllerArgs {
    /// Site config file (hirad.toml): its keys are taken as if written
    /// first on the command line, so flags override single keys.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// lockstep, wall (100 ms) or wall:MS.
    #[arg(long, default_value = "lockstep")]
    pub clock: Clock,
    /// Latency above which a step counts as a deadline miss, in ms
    /// (default: the clock's period).
    #[arg(long, value_name = "MS")]
    pub deadline_ms: Option<f64>,
    /// asy (Asy-DVC) or alt (Alt-DVC).
    #[arg(long, alias = "mode", default_value = "asy")]
    pub scheduler: Scheduler,
    /// Macro policy: learned (default), learned-only or greedy.
    #[arg(long, default_value = "learned")]
    pub policy: PolicyName,
    /// Weights of the learned policy (burnpack; default: the shipped ones).
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// Seconds a silent driver is waited for before it is held as lost.
    #[arg(long, default_value_t = 2.0)]
    pub driver_timeout: f64,
    /// HR-steps a vehicle may execute a command late
    /// (`ControllerConfig::command_latency_steps`).
    #[arg(long, default_value_t = ControllerConfig::default().command_latency_steps, value_name = "K")]
    pub command_latency: u32,
    /// Site clearance margin in grids: AGVs are granted no grid within
    /// this many grids of another's claims; the monitor counts pairs that
    /// come closer than `(1 + K) * 10` cells.
    #[arg(long, default_value_t = 0, value_name = "K")]
    pub clearance: u32,
    /// Turn platoon following off (`controller::follow`): a follower then
    /// waits until its leader's claim is released. Following assumes that
    /// a vehicle never brakes harder than 1 cell per HR-step per HR-step;
    /// a site whose emergency stops do, and whose vehicles cannot sense
    /// the one ahead, should turn it off.
    #[arg(long)]
    pub no_following: bool,
    /// Where guide paths are planned (default: lockstep under the
    /// lockstep clock, so a run decides as it would again; off-step under
    /// a wall clock, where the step never waits for the planner).
    #[arg(long, value_enum, value_name = "WHERE")]
    pub guide_planning: Option<GuidePlanning>,
    /// Helper threads for the step's per-AGV phases (observations, the
    /// learned policy's forward pass, decoding, priority keys, the look
    /// ahead of requests), besides
    /// the loop's own: 0 keeps the step on one thread. Decisions are the
    /// same for every count.
    #[arg(long, default_value_t = 0, value_name = "N", value_parser = clap::value_parser!(u32).range(0..=MAX_WORKERS))]
    pub workers: u32,
    /// Real-time set-up of the loop: lock and prefault memory, SCHED_FIFO
    /// for the loop thread, pin it to one CPU. Each part that the system
    /// refuses is reported with the permission missing; the run goes on.
    #[arg(long)]
    pub rt: bool,
    /// With `--rt`: the SCHED_FIFO priority (1-99).
    #[arg(long, default_value_t = 80, value_name = "P", value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: u8,
    /// With `--rt`: the CPU to pin the loop thread to (default: the last
    /// one the process may use).
    #[arg(long, value_name = "CPU")]
    pub rt_cpu: Option<usize>,
    /// Serve the live view (fleet, latency, operator buttons) on ADDR:
    /// IP:PORT, or PORT alone for 127.0.0.1:PORT (this host only).
    #[arg(long, value_name = "ADDR", value_parser = listen_addr)]
    pub web: Option<SocketAddr>,
    /// Serve Prometheus metrics on ADDR (`/metrics`): IP:PORT, or PORT
    /// alone for 127.0.0.1:PORT.
    #[arg(long, value_name = "ADDR", value_parser = listen_addr)]
    pub metrics: Option<SocketAddr>,
}

/// Most helper threads `--workers` takes.
pub const MAX_WORKERS: i64 = 255;

/// `IP:PORT`, or a bare `PORT` on the loopback address: nothing is served
/// beyond this host unless an address says so.
pub fn listen_addr(text: &str) -> Result<SocketAddr, String> {
    let t = text.trim();
    if let Ok(port) = t.parse::<u16>() {
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    t.parse()
        .map_err(|_| format!("`{t}` is neither IP:PORT (127.0.0.1:8080) nor a port"))
}

/// Errors of [`ControllerArgs`]' checks.
#[derive(Debug, thiserror::Error)]
pub enum ControllerArgsError {
    /// Bad timing value.
    #[error("--{flag} {value} is not a positive number")]
    Timing {
        /// The option.
        flag: &'static str,
        /// Its value.
        value: f64,
    },
    /// Run configuration.
    #[error(transparent)]
    Config(#[from] super::RuntimeConfigError),
    /// The macro policy could not be loaded.
    #[error("macro policy: {0}")]
    Policy(#[from] PolicyLoadError),
}

impl Default for ControllerArgs {
    fn default() -> ControllerArgs {
        use clap::{Args, FromArgMatches};
        let cmd = ControllerArgs::augment_args(clap::Command::new("c").no_binary_name(true));
        let m = cmd
            .try_get_matches_from::<_, &str>([])
            .expect("the defaults of the controller options parse");
        ControllerArgs::from_arg_matches(&m).expect("the defaults of the controller options parse")
    }
}

impl ControllerArgs {
    /// The run configuration for `agents` AGVs over `link`, capped at
    /// `steps` HR-steps.
    pub fn runtime_config(
        &self,
        agents: usize,
        link: &LinkArgs,
        steps: u64,
    ) -> Result<RuntimeConfig, ControllerArgsError> {
        let positive = |flag, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(Duration::from_secs_f64(value))
            } else {
                Err(ControllerArgsError::Timing { flag, value })
            }
        };
        let mut b = RuntimeConfig::builder(agents, link.drivers)
            .prefix(&link.prefix)
            .clock(self.clock)
            .max_steps(steps)
            .driver_timeout(positive("driver-timeout", self.driver_timeout)?)
            .web(self.web)
            .metrics(self.metrics)
            .rt(self.rt.then_some(RtConfig {
                priority: self.rt_priority,
                cpu: self.rt_cpu,
            }));
        if let Some(ms) = self.deadline_ms {
            b = b.deadline(positive("deadline-ms", ms / 1000.0)?);
        }
        Ok(b.build()?)
    }

    /// The decision core's configuration for a fleet on `drivers` driver
    /// processes (guidance always off the loop's thread: new goals wait
    /// for their field instead of stalling a step).
    pub fn controller_config(&self, drivers: u32) -> ControllerConfig {
        ControllerConfig {
            following: if self.no_following {
                Following::Off
            } else {
                Following::WithinDrivers(drivers)
            },
            scheduler: self.scheduler,
            command_latency_steps: self.command_latency,
            clearance_grids: self.clearance,
            guidance_off_thread: true,
            workers: self.workers as usize,
            ..ControllerConfig::default()
        }
    }

    /// The macro policy for `agents` AGVs (guide paths planned off the
    /// loop's thread, like the fields: `--guide-planning`).
    pub fn policy(&self, agents: usize) -> Result<Box<dyn MacroPolicy>, PolicyLoadError> {
        let planning = match (self.guide_planning, self.clock) {
            (Some(p), _) => p,
            (None, Clock::Lockstep) => GuidePlanning::Lockstep,
            (None, _) => GuidePlanning::OffStep,
        };
        let traffic = GuidePathConfig {
            planning: planning.into(),
            ..GuidePathConfig::default()
        };
        self.policy
            .make_with_traffic(agents, self.weights.as_deref(), Some(traffic))
    }

    /// The same options as command-line arguments, for a child process.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        let mut put = |flag: &str, v: String| a.extend([flag.to_string(), v]);
        if let Some(c) = &self.config {
            put("--config", c.display().to_string());
        }
        put("--clock", self.clock.label());
        if let Some(d) = self.deadline_ms {
            put("--deadline-ms", d.to_string());
        }
        put("--scheduler", self.scheduler.to_string());
        put("--policy", self.policy.label().to_string());
        if let Some(w) = &self.weights {
            put("--weights", w.display().to_string());
        }
        put("--driver-timeout", self.driver_timeout.to_string());
        put("--command-latency", self.command_latency.to_string());
        put("--clearance", self.clearance.to_string());
        put("--workers", self.workers.to_string());
        put("--rt-priority", self.rt_priority.to_string());
        if let Some(c) = self.rt_cpu {
            put("--rt-cpu", c.to_string());
        }
        if let Some(w) = self.web {
            put("--web", w.to_string());
        }
        if let Some(m) = self.metrics {
            put("--metrics", m.to_string());
        }
        if self.rt {
            a.push("--rt".to_string());
        }
        if let Some(p) = self.guide_planning {
            a.extend(["--guide-planning".to_string(), p.label().to_string()]);
        }
        if self.no_following {
            a.push("--no-following".to_string());
        }
        a
    }
}

/// Options of `hirad run`.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// Prefix and drivers of the run (the drivers use the same).
    #[command(flatten)]
    pub link: LinkArgs,
    /// Map (random:SIZE:DENSITY or a .map file with --scen), fleet, seed.
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Clock, scheduler, policy, latency, clearance, web and metrics.
    #[command(flatten)]
    pub controller: ControllerArgs,
    /// Hard cap on HR-steps.
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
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
    /// Options.
    #[error(transparent)]
    Options(#[from] ControllerArgsError),
    /// The macro policy could not be loaded.
    #[error("macro policy: {0}")]
    Policy(#[from] PolicyLoadError),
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
    /// AGVs at rest on their goal after the last step.
    arrived_now: u64,
}

impl OneShotGoals {
    /// Goal `goals[i]` for AGV i.
    pub fn new(map: CoarseMap, goals: Vec<GridId>) -> OneShotGoals {
        OneShotGoals {
            map,
            goals,
            all_arrived_at: None,
            arrived_now: 0,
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
        self.arrived_now = self.arrived(view) as u64;
        if self.arrived_now == self.goals.len() as u64 {
            self.all_arrived_at = Some(view.step);
            return Ok(Flow::Stop);
        }
        Ok(Flow::Continue)
    }
    fn tasks_completed(&self) -> u64 {
        self.arrived_now
    }
}

/// Runs `hirad run`.
pub fn run_cli(a: &RunArgs) -> Result<(), RunCliError> {
    let Placement { map, fleet } = a.fleet.place()?;
    let Fleet::OneShot(pairs) = fleet else {
        return Err(RunCliError::Lifelong);
    };
    let c = &a.controller;
    let cfg = c.runtime_config(a.fleet.agents, &a.link, a.steps)?;
    let mut ctl = Controller::builder(map.clone(), a.fleet.agents)
        .config(c.controller_config(a.link.drivers))
        .policy(c.policy(a.fleet.agents)?)
        .build()?;
    let goals = pairs.iter().map(|p| p.goal).collect();
    let mut hook = OneShotGoals::new(map, goals);
    let r = run(&cfg, &mut ctl, &mut hook)?;
    let t = &r.telemetry;
    if let Some(rt) = &r.rt {
        println!(
            "rt: memory {}; scheduler {}; cpu {}",
            rt.memory, rt.scheduler, rt.cpu
        );
    }
    if let Some(w) = &r.window_allocations {
        println!(
            "allocations in the real-time windows (steady state): decide {}, publish {} for {} frames",
            w.decide, w.publish, w.frames
        );
    }
    println!(
        "policy {}  steps {}  end {:?}  all arrived {:?}  lost drivers {:?}",
        ctl.policy_name(),
        r.steps,
        r.end,
        hook.all_arrived_at,
        r.lost_drivers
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
            "{{\"policy\":\"{}\",\"agents\":{},\"steps\":{},\"all_arrived_at\":{},\"step_p50_us\":{},\"step_p99_us\":{},\"step_max_us\":{},\"deadline_misses\":{},\"frame_faults\":{},\"state_faults\":{},\"drivers_lost\":{}}}",
            c.policy.label(),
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
    fn a_bare_port_listens_on_this_host_only() {
        assert_eq!(listen_addr("8080"), Ok("127.0.0.1:8080".parse().unwrap()));
        assert_eq!(
            listen_addr("0.0.0.0:9464"),
            Ok("0.0.0.0:9464".parse().unwrap())
        );
        assert!(
            listen_addr("localhost")
                .unwrap_err()
                .contains("`localhost`")
        );
    }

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
