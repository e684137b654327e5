//! The snapshot record of a compacted journal: the task source's complete
//! state ([`SourceState`]) as sealed lines right after the header, so
//! that recovery is "restore the snapshot, replay the events after it".
//!
//! ```text
//! S step=<s> events=<e> agents=<n> issued=<i> completed=<c> retain=<all|first> rng=<key>/<stream>/<word>|- active=<k> done=<m> *...
//! A <agv> <task> <pickup|-> <goal> <issued_at> <picked_at|-> *...                 k tasks in flight
//! D <agv> <task> <pickup|-> <goal> <issued_at> <picked_at|-> <completed_at> *...  m kept completions
//! ```
//!
//! `step` is the HR-step of the last event the snapshot covers and
//! `events` how many events it covers since the journal began; the counts
//! `k` and `m` make a cut-off snapshot detectable (it never is one on disk:
//! see the module doc of [`crate::journal`]).

use super::format::{JournalEvent, JournalHeader, seal};
use crate::tasks::{Active, Completion, Retain, RngState, SourceState, Task};

/// A source state and where in the event sequence it stands.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Snapshot {
    /// HR-step of the last event covered (0 for none).
    pub step: u64,
    /// Events covered since the journal began.
    pub events: u64,
    /// The state after them.
    pub state: SourceState,
}

/// `-` for None.
fn opt(v: Option<impl ToString>) -> String {
    v.map_or("-".to_string(), |v| v.to_string())
}

fn task_fields(agv: u32, a: &Active) -> String {
    let t = a.task;
    let (pickup, picked) = (opt(t.pickup), opt(a.picked_at));
    format!(
        "{agv} {} {pickup} {} {} {picked}",
        t.id, t.goal, a.issued_at
    )
}

impl Snapshot {
    /// The record's line bodies (S, then A, then D lines).
    pub(super) fn bodies(&self) -> Vec<String> {
        let s = &self.state;
        let rng = s.rng.map_or("-".to_string(), |r| {
            let key: String = r.seed.iter().map(|b| format!("{b:02x}")).collect();
            format!("{key}/{}/{}", r.stream, r.word_pos)
        });
        let retain = match s.retain {
            Retain::All => "all",
            Retain::FirstPerAgv => "first",
        };
        let mut out = vec![format!(
            "S step={} events={} agents={} issued={} completed={} retain={retain} rng={rng} active={} done={}",
            self.step,
            self.events,
            s.agents,
            s.issued,
            s.completed,
            s.active.len(),
            s.done.len()
        )];
        out.extend(
            s.active
                .iter()
                .map(|(agv, a)| format!("A {}", task_fields(*agv, a))),
        );
        out.extend(s.done.iter().map(|c| {
            let a = Active {
                task: c.task,
                issued_at: c.issued_at,
                picked_at: c.picked_at,
            };
            format!("D {} {}", task_fields(c.agv, &a), c.completed_at)
        }));
        out
    }

    /// The record as sealed text.
    pub(super) fn text(&self) -> String {
        self.bodies().iter().map(|b| seal(b)).collect()
    }
}

/// An S line read, waiting for its A and D lines.
pub(super) struct Partial {
    snap: Snapshot,
    active: usize,
    done: usize,
}

impl Partial {
    /// Parses an S line body.
    pub(super) fn parse(body: &str) -> Result<Partial, String> {
        let rest = body.strip_prefix("S ").ok_or("not a snapshot line")?;
        let want = [
            "step",
            "events",
            "agents",
            "issued",
            "completed",
            "retain",
            "rng",
            "active",
            "done",
        ];
        let kv: Vec<(&str, &str)> = rest
            .split(' ')
            .map(|f| f.split_once('=').ok_or_else(|| format!("bad field {f:?}")))
            .collect::<Result<_, _>>()?;
        if kv.len() != want.len() || kv.iter().zip(want).any(|((k, _), w)| *k != w) {
            return Err(format!("snapshot fields are not {}", want.join(",")));
        }
        let v = |i: usize| kv[i].1;
        let num = |i: usize| -> Result<u64, String> {
            v(i).parse()
                .map_err(|_| format!("bad {} {:?}", want[i], v(i)))
        };
        let retain = match v(5) {
            "all" => Retain::All,
            "first" => Retain::FirstPerAgv,
            r => return Err(format!("bad retain {r:?}")),
        };
        let rng = match v(6) {
            "-" => None,
            r => Some(parse_rng(r).ok_or_else(|| format!("bad rng {r:?}"))?),
        };
        let small =
            |i: usize| usize::try_from(num(i)?).map_err(|_| format!("{} too large", want[i]));
        Ok(Partial {
            snap: Snapshot {
                step: num(0)?,
                events: num(1)?,
                state: SourceState {
                    agents: small(2)?,
                    issued: num(3)?,
                    completed: num(4)?,
                    retain,
                    rng,
                    active: Vec::new(),
                    done: Vec::new(),
                },
            },
            active: small(7)?,
            done: small(8)?,
        })
    }

    /// True once every announced line was added.
    pub(super) fn is_complete(&self) -> bool {
        let s = &self.snap.state;
        s.active.len() == self.active && s.done.len() == self.done
    }

    /// What the next line must be.
    pub(super) fn expecting(&self) -> String {
        let s = &self.snap.state;
        if s.active.len() < self.active {
            format!(
                "active task {} of {} (A line)",
                s.active.len() + 1,
                self.active
            )
        } else {
            format!("completion {} of {} (D line)", s.done.len() + 1, self.done)
        }
    }

    /// Adds the next A or D line.
    pub(super) fn add(&mut self, body: &str) -> Result<(), String> {
        let s = &mut self.snap.state;
        let f: Vec<&str> = body.split(' ').collect();
        let (kind, n) = if s.active.len() < self.active {
            ("A", 7)
        } else {
            ("D", 8)
        };
        if f[0] != kind || f.len() != n {
            return Err(format!("expected {}", self.expecting()));
        }
        let num = |i: usize| -> Result<u64, String> {
            f[i].parse().map_err(|_| format!("bad number {:?}", f[i]))
        };
        let small =
            |i: usize| u32::try_from(num(i)?).map_err(|_| format!("{:?} out of range", f[i]));
        let maybe = |i: usize, x: fn(usize) -> bool| -> Result<Option<u64>, String> {
            if f[i] == "-" && x(i) {
                Ok(None)
            } else {
                num(i).map(Some)
            }
        };
        let pickup = maybe(3, |_| true)?
            .map(|p| u32::try_from(p).map_err(|_| format!("pick-up {p} out of range")))
            .transpose()?;
        let agv = small(1)?;
        let a = Active {
            task: Task {
                id: small(2)?,
                pickup,
                goal: small(4)?,
            },
            issued_at: num(5)?,
            picked_at: maybe(6, |_| true)?,
        };
        if kind == "A" {
            s.active.push((agv, a));
        } else {
            s.done.push(Completion {
                task: a.task,
                agv,
                issued_at: a.issued_at,
                picked_at: a.picked_at,
                completed_at: num(7)?,
            });
        }
        Ok(())
    }

    /// The snapshot, once complete.
    pub(super) fn finish(self) -> Snapshot {
        self.snap
    }
}

fn parse_rng(r: &str) -> Option<RngState> {
    let mut it = r.split('/');
    let (key, stream, word) = (it.next()?, it.next()?, it.next()?);
    if it.next().is_some() || key.len() != 64 || !key.is_ascii() {
        return None;
    }
    let mut seed = [0u8; 32];
    for (i, b) in seed.iter_mut().enumerate() {
        *b = u8::from_str_radix(&key[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(RngState {
        seed,
        stream: stream.parse().ok()?,
        word_pos: word.parse().ok()?,
    })
}

/// Largest size in bytes a journal of `header`'s fleet reaches when it is
/// compacted every `every` events and its source keeps each AGV's first
/// completion only ([`Retain::FirstPerAgv`]): header + S line + per AGV
/// one A and one D line + `every` event lines, each at its widest (every
/// number at its type's maximum). With 1,000 AGVs and the default 4,096
/// events that is about 0.53 MB.
pub fn size_bound(header: &JournalHeader, every: u64) -> u64 {
    let (w, s) = (u32::MAX, u64::MAX);
    let task = Task {
        id: w,
        pickup: Some(w),
        goal: w,
    };
    let active = Active {
        task,
        issued_at: s,
        picked_at: Some(s),
    };
    let widest = Snapshot {
        step: s,
        events: s,
        state: SourceState {
            agents: usize::MAX,
            issued: s,
            completed: s,
            retain: Retain::FirstPerAgv,
            rng: Some(RngState {
                seed: [0xff; 32],
                stream: s,
                word_pos: u128::MAX,
            }),
            active: vec![(w, active)],
            done: vec![Completion {
                task,
                agv: w,
                issued_at: s,
                picked_at: Some(s),
                completed_at: s,
            }],
        },
    };
    let len = |b: &String| seal(b).len() as u64;
    let b = widest.bodies();
    let event = JournalEvent::Issued {
        step: s,
        agv: w,
        task,
    };
    len(&header.body())
        + len(&b[0])
        + header.agents as u64 * (len(&b[1]) + len(&b[2]))
        + every * len(&event.body())
}
