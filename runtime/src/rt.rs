//! Real-time set-up of the control loop (`--rt`): memory locked and
//! prefaulted, a real-time scheduling class for the loop thread, and the
//! loop thread pinned to one CPU.
//!
//! Each part is tried on its own. A refusal names the permission that is
//! missing and the run goes on without that part: a controller that cannot
//! lock its memory still serves its fleet, only with page faults and
//! preemption in the window.
//!
//! - **Memory.** `mlockall(MCL_CURRENT | MCL_FUTURE)` keeps every page of
//!   the process resident. `MCL_CURRENT` also faults in every page mapped
//!   so far, so the zero-filled buffers the controller sized at start-up are
//!   touched here, not on their first big batch inside a step. Needs
//!   `CAP_IPC_LOCK` or an unlimited `RLIMIT_MEMLOCK` (`ulimit -l
//!   unlimited`): under a finite limit `MCL_FUTURE` would make a later
//!   allocation fail, so it is not tried there.
//! - **Scheduling.** `SCHED_FIFO` at the given priority (1-99) for the
//!   calling thread, through the `thread-priority` crate. Needs
//!   `CAP_SYS_NICE` or an `RLIMIT_RTPRIO` at least that high, and in a
//!   container a real-time CPU budget (`cpu.rt_runtime_us`).
//! - **CPU.** `sched_setaffinity` to one CPU of the allowed set (the last
//!   one unless given): the loop keeps its caches and is not migrated.
//!
//! Call it from the loop thread after every helper thread that must not
//! inherit the real-time class was started (threads inherit the scheduling
//! class of the thread that creates them).

use std::fmt;
use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
    set_thread_priority_and_policy, thread_native_id,
};

/// What `--rt` asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtConfig {
    /// `SCHED_FIFO` priority, 1-99.
    pub priority: u8,
    /// CPU to pin the loop thread to (None: the last allowed one).
    pub cpu: Option<usize>,
}

impl Default for RtConfig {
    fn default() -> Self {
        RtConfig {
            priority: 80,
            cpu: None,
        }
    }
}

/// How one part of the set-up went.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// Applied, with what was done.
    Applied(String),
    /// Refused, with why and what would allow it.
    Refused(String),
}

impl Outcome {
    /// True when applied.
    pub fn applied(&self) -> bool {
        matches!(self, Outcome::Applied(_))
    }
}

impl fmt::Display for Outcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Outcome::Applied(s) => write!(f, "{s}"),
            Outcome::Refused(s) => write!(f, "refused: {s}"),
        }
    }
}

/// The outcome of each part of [`setup`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtReport {
    /// Locked and prefaulted memory.
    pub memory: Outcome,
    /// Real-time scheduling class of the loop thread.
    pub scheduler: Outcome,
    /// CPU affinity of the loop thread.
    pub cpu: Outcome,
}

impl RtReport {
    /// `{"memory": ..., "scheduler": ..., "cpu": ...}`, each with
    /// `applied` and `detail`.
    pub fn to_json(&self) -> serde_json::Value {
        let part = |o: &Outcome| {
            let (applied, detail) = match o {
                Outcome::Applied(s) => (true, s),
                Outcome::Refused(s) => (false, s),
            };
            serde_json::json!({ "applied": applied, "detail": detail })
        };
        serde_json::json!({
            "memory": part(&self.memory),
            "scheduler": part(&self.scheduler),
            "cpu": part(&self.cpu),
        })
    }
}

/// Applies `cfg` to the process and the calling thread; see the module
/// docs.
pub fn setup(cfg: &RtConfig) -> RtReport {
    RtReport {
        memory: lock_memory(),
        scheduler: realtime_class(cfg.priority),
        cpu: pin(cfg.cpu),
    }
}

fn lock_memory() -> Outcome {
    use rustix::mm::{MlockAllFlags, mlockall};
    use rustix::process::{Resource, getrlimit};
    let limit = getrlimit(Resource::Memlock);
    let unlimited = limit.current.is_none();
    let root = rustix::process::geteuid().is_root();
    if !unlimited && !root {
        let kb = limit.current.unwrap_or(0) / 1024;
        return Outcome::Refused(format!(
            "memory not locked: RLIMIT_MEMLOCK is {kb} kB; needs CAP_IPC_LOCK or `ulimit -l unlimited`"
        ));
    }
    match mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE) {
        Ok(()) => Outcome::Applied(
            "mlockall(MCL_CURRENT | MCL_FUTURE): every page resident and prefaulted".into(),
        ),
        Err(e) => Outcome::Refused(format!(
            "mlockall failed ({e}); needs CAP_IPC_LOCK or `ulimit -l unlimited`"
        )),
    }
}

fn realtime_class(priority: u8) -> Outcome {
    let p = match ThreadPriority::try_from(priority.clamp(1, 99)) {
        Ok(p) => p,
        Err(e) => return Outcome::Refused(format!("priority {priority}: {e:?}")),
    };
    let policy = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    match set_thread_priority_and_policy(thread_native_id(), p, policy) {
        Ok(()) => Outcome::Applied(format!("SCHED_FIFO priority {priority}")),
        Err(e) => Outcome::Refused(format!(
            "SCHED_FIFO priority {priority} failed ({e:?}); needs CAP_SYS_NICE or `ulimit -r {priority}`, and in a container a real-time CPU budget"
        )),
    }
}

fn pin(cpu: Option<usize>) -> Outcome {
    use rustix::thread::{CpuSet, sched_getaffinity, sched_setaffinity};
    let allowed = match sched_getaffinity(None) {
        Ok(s) => s,
        Err(e) => return Outcome::Refused(format!("CPU affinity unreadable ({e})")),
    };
    let usable: Vec<usize> = (0..CpuSet::MAX_CPU)
        .filter(|&c| allowed.is_set(c))
        .collect();
    let Some(&last) = usable.last() else {
        return Outcome::Refused("no CPU in the affinity set".into());
    };
    let want = cpu.unwrap_or(last);
    if want >= CpuSet::MAX_CPU || !allowed.is_set(want) {
        return Outcome::Refused(format!("CPU {want} is not in the allowed set {usable:?}"));
    }
    let mut one = CpuSet::new();
    one.set(want);
    match sched_setaffinity(None, &one) {
        Ok(()) => Outcome::Applied(format!("loop thread pinned to CPU {want}")),
        Err(e) => Outcome::Refused(format!("pinning to CPU {want} failed ({e})")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_outside_the_allowed_set_is_refused_with_the_set() {
        match pin(Some(100_000)) {
            Outcome::Refused(s) => {
                assert!(s.contains("CPU 100000") && s.contains("allowed"), "{s}")
            }
            o => panic!("{o:?}"),
        }
    }

    #[test]
    fn the_report_names_each_part() {
        let r = RtReport {
            memory: Outcome::Applied("locked".into()),
            scheduler: Outcome::Refused("needs CAP_SYS_NICE".into()),
            cpu: Outcome::Applied("cpu 1".into()),
        };
        let j = r.to_json();
        assert_eq!(j["memory"]["applied"], true);
        assert_eq!(j["scheduler"]["applied"], false);
        assert_eq!(j["scheduler"]["detail"], "needs CAP_SYS_NICE");
        assert_eq!(r.scheduler.to_string(), "refused: needs CAP_SYS_NICE");
    }
}
