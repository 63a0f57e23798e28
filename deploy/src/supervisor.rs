//! Child processes of a run. Each child logs to its own file; on drop (normal
//! end, error or panic) every child still running gets SIGTERM, then SIGKILL
//! after a grace period, so no run leaves orphans behind.
//!
//! Every check polls every child, so a child that exits is reaped at once
//! (no zombie waits for the end of the run), and the checks name the child
//! that ended, its exit status and its log file.
//!
//! # Layout
//! - [`Supervisor`] — spawn, poll, check, terminate.

use std::ffi::OsStr;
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
        self.spawn_with_env(name, program, args, &[], log)
    }

    /// [`Supervisor::spawn`] with `env` added to the inherited environment.
    pub fn spawn_with_env(
        &mut self,
        name: &str,
        program: &Path,
        args: &[String],
        env: &[(&str, &OsStr)],
        log: &Path,
    ) -> anyhow::Result<usize> {
        let out = File::create(log).with_context(|| format!("creating log {}", log.display()))?;
        let err = out.try_clone().context("cloning the log handle")?;
        let child = Command::new(program)
            .args(args)
            .envs(env.iter().copied())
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

    /// Reaps every child that has exited (so none stays a zombie).
    pub fn reap(&mut self) {
        for idx in 0..self.children.len() {
            let _ = self.poll(idx);
        }
    }

    /// Reaps every child; an error naming the first of `needed` that has
    /// exited at all (they must run until the supervisor stops them) and the
    /// first of `finite` that has exited unsuccessfully (they may end, but well).
    pub fn check(&mut self, needed: &[usize], finite: &[usize]) -> anyhow::Result<()> {
        self.reap();
        for &idx in needed {
            if let Some(status) = self.children[idx].status {
                let Managed { name, log, .. } = &self.children[idx];
                anyhow::bail!("{name} exited early ({status}); see {}", log.display());
            }
        }
        for &idx in finite {
            if let Some(status) = self.children[idx].status
                && !status.success()
            {
                let Managed { name, log, .. } = &self.children[idx];
                anyhow::bail!("{name} failed ({status}); see {}", log.display());
            }
        }
        Ok(())
    }

    /// Whether child `idx` has exited (reaping it if so).
    pub fn exited(&mut self, idx: usize) -> bool {
        matches!(self.poll(idx), Ok(Some(_)))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn sh(sup: &mut Supervisor, name: &str, script: &str, dir: &Path) -> usize {
        let args = vec!["-c".to_owned(), script.to_owned()];
        sup.spawn(name, Path::new("/bin/sh"), &args, &dir.join(format!("{name}.log"))).expect("spawn sh")
    }

    /// Polls `check` until it fails (the children below end within milliseconds).
    fn first_failure(sup: &mut Supervisor, needed: &[usize], finite: &[usize]) -> String {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Err(e) = sup.check(needed, finite) {
                return e.to_string();
            }
            assert!(Instant::now() < deadline, "no child ended");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn a_needed_child_that_exits_is_named_with_status_and_log() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut sup = Supervisor::default();
        let server = sh(&mut sup, "learner", "sleep 30", dir.path());
        let quitter = sh(&mut sup, "eval-0", "exit 0", dir.path());
        let err = first_failure(&mut sup, &[server, quitter], &[]);
        assert!(err.starts_with("eval-0 exited early (exit status: 0); see "), "{err}");
        assert!(err.ends_with("eval-0.log"), "{err}");
        assert!(!sup.exited(server));
    }

    #[test]
    fn a_child_gets_the_environment_it_is_given() {
        let dir = tempfile::tempdir().expect("tempdir");
        let out = dir.path().join("seen");
        let mut sup = Supervisor::default();
        let args = vec!["-c".to_owned(), format!("printf %s \"$STRIDE_SUPERVISOR_TEST\" > {}", out.display())];
        let env = [("STRIDE_SUPERVISOR_TEST", OsStr::new("/venv/bin/python"))];
        let idx =
            sup.spawn_with_env("env", Path::new("/bin/sh"), &args, &env, &dir.path().join("env.log")).expect("spawn");
        let deadline = Instant::now() + Duration::from_secs(10);
        while !sup.exited(idx) {
            assert!(Instant::now() < deadline, "the child did not end");
            sup.reap();
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(std::fs::read_to_string(&out).expect("written"), "/venv/bin/python");
    }

    #[test]
    fn a_finite_child_may_succeed_but_not_fail() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut sup = Supervisor::default();
        let ok = sh(&mut sup, "random-0", "exit 0", dir.path());
        let bad = sh(&mut sup, "random-1", "sleep 0.2; exit 3", dir.path());
        let err = first_failure(&mut sup, &[], &[ok, bad]);
        assert!(err.starts_with("random-1 failed (exit status: 3)"), "{err}");
        assert!(sup.exited(ok) && sup.exited(bad));
    }
}
