//! Child processes of a run. Each child logs to its own file; on drop (normal
//! end, error or panic) every child still running gets SIGTERM, then SIGKILL
//! after a grace period, so no run leaves orphans behind.
//!
//! # Layout
//! - [`Supervisor`] — spawn, poll, terminate.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use rustix::process::{Pid, Signal, kill_process};
use tracing::{info, warn};

/// How long children get to stop after SIGTERM before SIGKILL.
pub const GRACE: Duration = Duration::from_secs(10);

struct Managed {
    name: String,
    child: Child,
    log: PathBuf,
    status: Option<ExitStatus>,
}

/// The children of one run.
#[derive(Default)]
pub struct Supervisor {
    children: Vec<Managed>,
}

impl std::fmt::Debug for Supervisor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.children.iter().map(|c| &c.name)).finish()
    }
}

impl Supervisor {
    /// Starts `program args`, stdout and stderr appended to `log`; returns its index.
    pub fn spawn(&mut self, name: &str, program: &Path, args: &[String], log: &Path) -> anyhow::Result<usize> {
        let out = File::create(log).with_context(|| format!("creating log {}", log.display()))?;
        let err = out.try_clone().context("cloning the log handle")?;
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .with_context(|| format!("starting {name} ({})", program.display()))?;
        info!(name, pid = child.id(), log = %log.display(), "process started");
        self.children.push(Managed { name: name.into(), child, log: log.into(), status: None });
        Ok(self.children.len() - 1)
    }

    /// The exit status of child `idx` if it has exited.
    pub fn poll(&mut self, idx: usize) -> anyhow::Result<Option<ExitStatus>> {
        let managed = &mut self.children[idx];
        if managed.status.is_none() {
            managed.status = managed.child.try_wait().with_context(|| format!("polling {}", managed.name))?;
        }
        Ok(managed.status)
    }

    /// Name and log file of child `idx`.
    pub fn describe(&self, idx: usize) -> (&str, &Path) {
        (&self.children[idx].name, &self.children[idx].log)
    }

    /// SIGTERM to child `idx`.
    pub fn terminate(&mut self, idx: usize) {
        let managed = &mut self.children[idx];
        if managed.status.is_some() {
            return;
        }
        if let Some(pid) = Pid::from_raw(managed.child.id() as i32) {
            let _ = kill_process(pid, Signal::TERM);
        }
    }

    /// Waits up to `grace` for child `idx`, then kills it.
    pub fn wait(&mut self, idx: usize, grace: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + grace;
        loop {
            match self.poll(idx) {
                Ok(Some(status)) => return Some(status),
                Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
                _ => break,
            }
        }
        let managed = &mut self.children[idx];
        warn!(name = %managed.name, "process did not stop in time; killing it");
        let _ = managed.child.kill();
        managed.status = managed.child.wait().ok();
        managed.status
    }

    /// SIGTERM to each of `children` at once, then wait for each (SIGKILL after
    /// `grace`), so they stop in parallel rather than one after another.
    pub fn stop_all(&mut self, children: &[usize], grace: Duration) {
        for &idx in children {
            self.terminate(idx);
        }
        for &idx in children {
            self.wait(idx, grace);
        }
    }

    /// SIGTERM to every running child, then wait for all (SIGKILL after `grace`).
    pub fn shutdown_all(&mut self, grace: Duration) {
        let all: Vec<usize> = (0..self.children.len()).collect();
        self.stop_all(&all, grace);
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        self.shutdown_all(GRACE);
    }
}
