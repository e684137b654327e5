//! The demo's child processes and temporary files.

use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, ExitStatus};
use std::time::{Duration, Instant};

/// A child process could not be started.
#[derive(Debug, thiserror::Error)]
#[error("starting {what}: {source}")]
pub struct SpawnError {
    /// Which process.
    pub what: String,
    /// Cause.
    pub source: std::io::Error,
}

/// A demo file or directory could not be created.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {source}")]
pub struct FileError {
    /// What was being done.
    pub what: String,
    /// Cause.
    pub source: std::io::Error,
}

/// Child processes, killed (SIGKILL) and reaped on drop unless they
/// exited. Index 0 is the controller, 1 + d driver d.
#[derive(Default)]
pub struct Children(Vec<(String, Child)>);

impl Children {
    pub fn spawn(&mut self, what: String, cmd: &mut Command) -> Result<(), SpawnError> {
        let child = cmd.spawn().map_err(|source| SpawnError {
            what: what.clone(),
            source,
        })?;
        self.0.push((what, child));
        Ok(())
    }

    /// SIGKILLs child `i`, reaps it and starts `cmd` in its place.
    pub fn restart(&mut self, i: usize, cmd: &mut Command) -> Result<(), SpawnError> {
        let (what, c) = &mut self.0[i];
        let _ = c.kill();
        let _ = c.wait();
        *c = cmd.spawn().map_err(|source| SpawnError {
            what: format!("restarting {what}"),
            source,
        })?;
        Ok(())
    }

    pub fn controller_pid(&self) -> u32 {
        self.0[0].1.id()
    }

    /// The controller's stdout pipe, once.
    pub fn controller_stdout(&mut self) -> Option<ChildStdout> {
        self.0[0].1.stdout.take()
    }

    pub fn controller_status(&mut self) -> std::io::Result<Option<ExitStatus>> {
        self.0[0].1.try_wait()
    }

    pub fn controller_exited(&mut self) -> bool {
        matches!(self.controller_status(), Ok(Some(_)))
    }

    /// VmRSS of every child (controller first), kB.
    pub fn rss(&self) -> Vec<Option<u64>> {
        self.0.iter().map(|(_, c)| rss_kb(c.id())).collect()
    }

    /// SIGTERM to every child but the controller and the first one after
    /// it (the VDA 5050 vehicles, which run until told to stop).
    pub fn terminate_rest(&mut self) {
        for (_, c) in self.0.iter().skip(2) {
            if let Ok(pid) = i32::try_from(c.id())
                && let Some(pid) = rustix::process::Pid::from_raw(pid)
            {
                let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
            }
        }
    }

    /// Waits up to `grace` for every child to exit, then kills the rest.
    pub fn stop(&mut self, grace: Duration) {
        let until = Instant::now() + grace;
        while Instant::now() < until
            && self
                .0
                .iter_mut()
                .any(|(_, c)| matches!(c.try_wait(), Ok(None)))
        {
            std::thread::sleep(Duration::from_millis(20));
        }
        for (what, c) in &mut self.0 {
            if let Ok(None) = c.try_wait() {
                tracing::warn!(pid = c.id(), "demo: killing {what}");
                let _ = c.kill();
            }
            let _ = c.wait();
        }
        self.0.clear();
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.stop(Duration::ZERO);
    }
}

/// Resident set size of `pid` in kB (VmRSS of /proc/<pid>/status).
fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// The demo's files: a temp directory (removed on drop) for the drivers'
/// vehicle states and, unless `--ledger` names one, the task journal.
pub struct DemoFiles {
    dir: PathBuf,
    pub ledger: PathBuf,
}

impl DemoFiles {
    pub fn new(ledger: Option<&Path>) -> Result<DemoFiles, FileError> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let dir = std::env::temp_dir().join(format!("hirad-demo-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|source| FileError {
            what: format!("creating {}", dir.display()),
            source,
        })?;
        let ledger = ledger.map_or_else(|| dir.join("tasks.journal"), Path::to_path_buf);
        Ok(DemoFiles { dir, ledger })
    }

    /// A file of this run's temp directory.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    pub fn vehicle_state(&self, d: u32) -> PathBuf {
        self.dir.join(format!("driver-{d}.state"))
    }
}

impl Drop for DemoFiles {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}
