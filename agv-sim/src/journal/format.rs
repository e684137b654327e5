//! The journal's text: one event or the header per line, each sealed
//! with the CRC-32 of its text.

use crate::tasks::{Arrival, Task};
use hr_model::map::GridId;

/// First word of the header line.
const MAGIC: &str = "hirad-task-journal";
/// Format version written and accepted.
const VERSION: &str = "v1";

/// One journaled change of the task source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JournalEvent {
    /// `assign(agv, step)` returned `task`.
    Issued {
        /// HR-step.
        step: u64,
        /// The AGV.
        agv: u32,
        /// The task.
        task: Task,
    },
    /// `arrive(agv, grid, step)` returned `PickedUp(task)`; `grid` is the
    /// pick-up grid.
    PickedUp(Reached),
    /// `arrive(agv, grid, step)` returned `Completed(task)`; `grid` is the
    /// goal grid.
    Completed(Reached),
}

/// The call `arrive(agv, grid, step)` that advanced task `task`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reached {
    /// HR-step.
    pub step: u64,
    /// The AGV.
    pub agv: u32,
    /// Task id.
    pub task: u32,
    /// The grid reached.
    pub grid: GridId,
}

impl JournalEvent {
    /// The event for an arrival that changed the source, if any.
    pub fn of_arrival(arrival: Arrival, agv: u32, grid: GridId, step: u64) -> Option<JournalEvent> {
        let reached = |t: Task| Reached {
            step,
            agv,
            task: t.id,
            grid,
        };
        match arrival {
            Arrival::PickedUp(t) => Some(JournalEvent::PickedUp(reached(t))),
            Arrival::Completed(t) => Some(JournalEvent::Completed(reached(t))),
            Arrival::NotTarget | Arrival::Idle => None,
        }
    }

    /// HR-step of the call.
    pub fn step(&self) -> u64 {
        match *self {
            JournalEvent::Issued { step, .. } => step,
            JournalEvent::PickedUp(r) | JournalEvent::Completed(r) => r.step,
        }
    }

    /// The line's first field.
    fn kind(&self) -> char {
        match self {
            JournalEvent::Issued { .. } => 'I',
            JournalEvent::PickedUp(_) => 'P',
            JournalEvent::Completed(_) => 'C',
        }
    }

    pub(super) fn body(&self) -> String {
        let kind = self.kind();
        match *self {
            JournalEvent::Issued { step, agv, task } => {
                let pickup = task.pickup.map_or("-".to_string(), |p| p.to_string());
                format!("{kind} {step} {agv} {} {pickup} {}", task.id, task.goal)
            }
            JournalEvent::PickedUp(r) | JournalEvent::Completed(r) => {
                format!("{kind} {} {} {} {}", r.step, r.agv, r.task, r.grid)
            }
        }
    }

    pub(super) fn parse(body: &str) -> Result<JournalEvent, String> {
        let f: Vec<&str> = body.split(' ').collect();
        let num = |i: usize, what: &str| -> Result<u64, String> {
            f.get(i)
                .ok_or_else(|| format!("missing {what}"))?
                .parse::<u64>()
                .map_err(|_| format!("bad {what} {:?}", f[i]))
        };
        let small = |i: usize, what: &str| -> Result<u32, String> {
            u32::try_from(num(i, what)?).map_err(|_| format!("{what} out of range"))
        };
        let want = |n: usize| -> Result<(), String> {
            if f.len() == n {
                Ok(())
            } else {
                Err(format!("{} fields, expected {n}", f.len()))
            }
        };
        let (step, agv) = (num(1, "step")?, small(2, "AGV id")?);
        match f[0] {
            "I" => {
                want(6)?;
                let pickup = match f[4] {
                    "-" => None,
                    _ => Some(small(4, "pick-up grid")?),
                };
                let task = Task {
                    id: small(3, "task id")?,
                    pickup,
                    goal: small(5, "goal grid")?,
                };
                Ok(JournalEvent::Issued { step, agv, task })
            }
            "P" | "C" => {
                want(5)?;
                let r = Reached {
                    step,
                    agv,
                    task: small(3, "task id")?,
                    grid: small(4, "grid")?,
                };
                Ok(if f[0] == "P" {
                    JournalEvent::PickedUp(r)
                } else {
                    JournalEvent::Completed(r)
                })
            }
            other => Err(format!("unknown event kind {other:?}")),
        }
    }
}

/// What a journal was written for; a replay must match it exactly.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JournalHeader {
    /// Fleet size.
    pub agents: usize,
    /// Scenario seed.
    pub seed: u64,
    /// `lifelong` or `one-shot`.
    pub workload: String,
    /// Tasks in the lifelong stream.
    pub tasks: u32,
    /// Map spec as given on the command line.
    pub map: String,
}

impl JournalHeader {
    pub(super) fn body(&self) -> String {
        format!(
            "{MAGIC} {VERSION} agents={} seed={} workload={} tasks={} map={}",
            self.agents, self.seed, self.workload, self.tasks, self.map
        )
    }

    pub(super) fn parse(body: &str) -> Result<JournalHeader, String> {
        let rest = body
            .strip_prefix(MAGIC)
            .and_then(|r| r.strip_prefix(' '))
            .ok_or_else(|| format!("not a task journal (no {MAGIC:?} header)"))?;
        let rest = rest
            .strip_prefix(VERSION)
            .and_then(|r| r.strip_prefix(' '))
            .ok_or_else(|| format!("unsupported journal version (want {VERSION})"))?;
        let (fields, map) = rest
            .split_once(" map=")
            .ok_or_else(|| "header lacks map=".to_string())?;
        let mut h = JournalHeader {
            agents: 0,
            seed: 0,
            workload: String::new(),
            tasks: 0,
            map: map.to_string(),
        };
        for kv in fields.split(' ') {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| format!("bad header field {kv:?}"))?;
            let bad = || format!("bad header value {kv:?}");
            match k {
                "agents" => h.agents = v.parse().map_err(|_| bad())?,
                "seed" => h.seed = v.parse().map_err(|_| bad())?,
                "workload" => h.workload = v.to_string(),
                "tasks" => h.tasks = v.parse().map_err(|_| bad())?,
                _ => return Err(format!("unknown header field {k:?}")),
            }
        }
        Ok(h)
    }
}

/// CRC-32: detection of a garbled line.
fn checksum(s: &str) -> u32 {
    crc32fast::hash(s.as_bytes())
}

/// `body` as a journal line: checksum and newline appended.
pub(super) fn seal(body: &str) -> String {
    format!("{body} *{:08x}\n", checksum(body))
}

/// The text of a line without its checksum, if the checksum matches.
pub(super) fn unseal(line: &str) -> Result<&str, String> {
    let (body, sum) = line
        .rsplit_once(" *")
        .ok_or_else(|| "no checksum".to_string())?;
    let want = u32::from_str_radix(sum, 16).map_err(|_| format!("bad checksum {sum:?}"))?;
    if sum.len() != 8 || checksum(body) != want {
        return Err("checksum mismatch (garbled line)".into());
    }
    Ok(body)
}
