//! Helpers for integration tests that start real processes: locating the
//! workspace binaries next to the test executable (build them first with
//! `cargo build --release --workspace --bins`), unique iceoryx2 prefixes,
//! children that are killed on drop, reading the controller's stdout, and
//! checking that a run left no iceoryx2 files behind.

pub mod hostile;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

/// Path of workspace binary `name` in the target directory of the running
/// test executable (`target/<profile>/deps/test-..` -> `target/<profile>/name`).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("test executable lives in target/<profile>/deps");
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} is missing: run `cargo build --release --workspace --bins` before the tests",
        p.display()
    );
    p
}

/// A unique iceoryx2 prefix for one test.
pub fn unique_prefix(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("hirad_t_{tag}_{}_{nanos}_", std::process::id())
}

/// iceoryx2 files of `prefix` under /dev/shm and /tmp/iceoryx2.
pub fn leftovers(prefix: &str) -> Vec<PathBuf> {
    agv_sim::demo::run_files(prefix)
}

/// After every process of a run ended: no service, port or node file of the
/// run may be left (killed processes' included: their peers or successors
/// cleaned them up). iceoryx2 keeps one per-prefix `*.global_mgmt` file that
/// no process removes; the demo removes it, here the test does, and then
/// nothing of the prefix may remain.
pub fn assert_clean(prefix: &str) {
    let left: Vec<_> = leftovers(prefix)
        .into_iter()
        .filter(|p| !p.to_string_lossy().ends_with(".global_mgmt"))
        .collect();
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
    agv_sim::demo::remove_run_files(prefix);
    let left = leftovers(prefix);
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}

/// Unsigned field `k` of a JSON report; panics naming the key if absent.
pub fn u(r: &serde_json::Value, k: &str) -> u64 {
    r[k].as_u64()
        .unwrap_or_else(|| panic!("report lacks {k}: {r}"))
}

/// A child process that is killed and reaped when dropped.
pub struct Proc {
    /// What it is, for messages.
    pub name: String,
    /// The process.
    pub child: Child,
}

impl Proc {
    /// Starts `bin args`, stdout piped when `pipe`, stderr inherited.
    pub fn start(name: &str, bin: &PathBuf, args: &[String], pipe: bool) -> Proc {
        let mut c = Command::new(bin);
        c.args(args).stderr(Stdio::inherit());
        c.stdout(if pipe { Stdio::piped() } else { Stdio::null() });
        let child = c.spawn().unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc {
            name: name.into(),
            child,
        }
    }
    /// Process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
    /// Waits for exit up to `timeout`; None if still running.
    pub fn wait_for(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let until = Instant::now() + timeout;
        loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            if Instant::now() > until {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    /// SIGKILL.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// Lines of a child's stdout, read on a thread.
pub struct Lines(Receiver<String>);

impl Lines {
    /// Starts reading `out`.
    pub fn new(out: ChildStdout) -> Lines {
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        Lines(rx)
    }
    /// Next line within `timeout`; None on timeout or end of output.
    pub fn next(&self, timeout: Duration) -> Option<String> {
        self.0.recv_timeout(timeout).ok()
    }
    /// Waits for a `progress N` line with N >= `step`.
    pub fn until_progress(&self, step: u64, timeout: Duration) -> bool {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Some(l) = self.next(Duration::from_millis(100))
                && let Some(n) = l.strip_prefix("progress ")
                && n.trim().parse::<u64>().is_ok_and(|n| n >= step)
            {
                return true;
            }
        }
        false
    }
    /// The last JSON line before the output ends (within `timeout`).
    pub fn report(&self, timeout: Duration) -> Option<serde_json::Value> {
        let until = Instant::now() + timeout;
        let mut last = None;
        while Instant::now() < until {
            match self.0.recv_timeout(Duration::from_millis(100)) {
                Ok(l) if l.starts_with('{') => last = serde_json::from_str(&l).ok(),
                Ok(_) | Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        last
    }
}

/// Waits up to `wait` for the last JSON line `p` prints, then for its
/// successful exit; panics naming the process otherwise.
pub fn finish(p: &mut Proc, lines: &Lines, wait: Duration) -> serde_json::Value {
    let r = lines
        .report(wait)
        .unwrap_or_else(|| panic!("{} printed a JSON report", p.name));
    let status = p
        .wait_for(Duration::from_secs(30))
        .unwrap_or_else(|| panic!("{} exits", p.name));
    assert!(status.success(), "{} failed: {status}", p.name);
    r
}

/// Runs `cmd` to its end: whether it succeeded, and stdout + stderr.
pub fn output_text(cmd: &mut Command) -> (bool, String) {
    let out = cmd.output().expect("the program runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// Common arguments of `agv-sim control` / `agv-driver` for a run.
pub fn run_args(prefix: &str, map: &str, agents: usize, drivers: u32, seed: u64) -> Vec<String> {
    [
        "--prefix",
        prefix,
        "--map",
        map,
        "--agents",
        &agents.to_string(),
        "--drivers",
        &drivers.to_string(),
        "--seed",
        &seed.to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// The options every process of one multi-process test run shares.
#[derive(Debug, Clone, Copy)]
pub struct Run<'a> {
    /// iceoryx2 prefix.
    pub prefix: &'a str,
    /// Map spec.
    pub map: &'a str,
    /// Fleet size.
    pub agents: usize,
    /// Driver processes.
    pub drivers: u32,
    /// Seed.
    pub seed: u64,
}

impl<'a> Run<'a> {
    /// The run of `agents` AGVs over `drivers` drivers on `map`.
    pub fn new(prefix: &'a str, map: &'a str, agents: usize, drivers: u32, seed: u64) -> Run<'a> {
        Run {
            prefix,
            map,
            agents,
            drivers,
            seed,
        }
    }

    fn with(&self, head: &[&str], extra: &[&str]) -> Vec<String> {
        let mut args: Vec<String> = head.iter().map(|s| s.to_string()).collect();
        args.extend(run_args(
            self.prefix,
            self.map,
            self.agents,
            self.drivers,
            self.seed,
        ));
        args.extend(extra.iter().map(|s| s.to_string()));
        args
    }

    /// Starts `program args` as `name` with its stdout read.
    fn piped(name: &str, program: &str, args: &[String]) -> (Proc, Lines) {
        let mut p = Proc::start(name, &bin(program), args, true);
        let lines = Lines::new(p.child.stdout.take().expect("piped stdout"));
        (p, lines)
    }

    /// `agv-sim control` with the run's options and `extra`; its stdout.
    pub fn control(&self, extra: &[&str]) -> (Proc, Lines) {
        Run::piped("controller", "agv-sim", &self.with(&["control"], extra))
    }

    /// `agv-sim demo` with the run's options and `extra`; its stdout.
    pub fn demo(&self, extra: &[&str]) -> (Proc, Lines) {
        Run::piped("demo", "agv-sim", &self.with(&["demo"], extra))
    }

    /// `agv-driver --driver d` with the run's options and `extra`.
    pub fn driver(&self, d: u32, extra: &[&str]) -> Proc {
        let args = self.with(&["--driver", &d.to_string()], extra);
        Proc::start(&format!("driver {d}"), &bin("agv-driver"), &args, false)
    }

    /// Runs `agv-sim control` to its end (for runs that must be refused).
    pub fn control_output(&self, extra: &[&str]) -> std::process::Output {
        Command::new(bin("agv-sim"))
            .args(self.with(&["control"], extra))
            .output()
            .expect("agv-sim control runs")
    }

    /// Runs `agv-driver --driver d` to its end (for runs that must be refused).
    pub fn driver_output(&self, d: u32, extra: &[&str]) -> std::process::Output {
        Command::new(bin("agv-driver"))
            .args(self.with(&["--driver", &d.to_string()], extra))
            .output()
            .expect("agv-driver runs")
    }

    /// The same driver with its stdout read (for `--json` summaries).
    pub fn driver_lines(&self, d: u32, extra: &[&str]) -> (Proc, Lines) {
        let args = self.with(&["--driver", &d.to_string()], extra);
        Run::piped(&format!("driver {d}"), "agv-driver", &args)
    }
}

/// The headless browser of the browser tests (`HIRAD_CHROMIUM`, else
/// `chromium` or `chromium-browser` on PATH), or None: the test `test`
/// skips with a message, except in CI (`CI` set), where a missing browser
/// is a failure.
pub fn chromium(test: &str) -> Option<PathBuf> {
    let found = std::env::var_os("HIRAD_CHROMIUM")
        .map(PathBuf::from)
        .or_else(|| which("chromium"))
        .or_else(|| which("chromium-browser"));
    if found.is_none() {
        assert!(
            std::env::var_os("CI").is_none(),
            "chromium is required in CI (apt-get install -y chromium)"
        );
        eprintln!("SKIP {test}: chromium not found (set HIRAD_CHROMIUM or install it)");
    }
    found
}

fn which(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}
