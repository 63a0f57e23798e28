//! Python actors: an [`ActorConfig`] with a `[python]` section runs as
//! `python -m stride_actor --config <file>` (the package in `actor/python`),
//! which reads the same config (parsed by this crate through the extension
//! module `stride_actor._native`, `actor/python-ext`), steps a Gymnasium env at
//! its frame skip with δt read from the simulator, and publishes through this
//! crate's [`crate::ReplayChannel`] and [`crate::ChunkBuilder`]. [`run`] starts it, forwards the shutdown flag
//! as SIGTERM, and reads its [`PythonReport`] back.
//!
//! The interpreter is the project's own venv with the pins of
//! `actor/python/requirements.txt` and `stride_actor` installed, created on
//! first use by `actor/python/setup_venv.sh` (idempotent, locked, rebuilt when
//! the pins change; the extension is rebuilt by cargo whenever its sources change); `STRIDE_PYTHON` names another interpreter that has
//! `stride_actor` (a user's own environment after `pip install ./actor/python`).
//!
//! # Layout
//! - [`PythonEnvConfig`] — the `[python]` section: env id, frame skip, kwargs, noise.
//! - [`interpreter`], [`package_dir`], [`INTERPRETER_ENV`] — the Python, the venv created if needed.
//! - [`describe`] — δt and dims of a Python env, read from its simulator.
//! - [`PythonReport`] — what the Python actor reports at exit (`--report-out`).
//! - [`run`] — the process, as an [`ActorReport`].

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tracing::info;

use crate::actor::{ActorReport, StopReason};
use crate::config::ActorConfig;
use crate::error::{ActorError, Result};

/// The environment of a Python actor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PythonEnvConfig {
    /// `door-open` (Meta-World `door-open-v3`), `kitchen` (FrankaKitchen-v1),
    /// or any registered Gymnasium id, e.g. `Pendulum-v1`, `HalfCheetah-v5`.
    pub gym_id: String,
    /// Physics steps per control step: δt = the simulator's timestep × frame_skip
    /// (MuJoCo envs), or the env's `dt` × frame_skip with the action repeated.
    #[serde(default = "default_frame_skip")]
    pub frame_skip: u32,
    /// Keyword arguments of `gymnasium.make`, as a JSON object.
    #[serde(default)]
    pub env_kwargs: Option<String>,
    /// Scripted behaviour: std of the Gaussian noise added to each action.
    #[serde(default)]
    pub noise_std: f64,
    /// Scripted behaviour: probability of a uniform random action per step.
    #[serde(default)]
    pub epsilon: f64,
    /// Meta-World only: one fixed task variant (door position) for every
    /// episode, frozen by this seed (MT1 built with it, its first task), as
    /// the paper's goal-observable door runs; absent: one of MT1's 50 positions
    /// per episode. Dataset actors and evaluators of one spec share it.
    #[serde(default)]
    pub fixed_task: Option<u64>,
}

fn default_frame_skip() -> u32 {
    1
}

impl PythonEnvConfig {
    /// Every problem, fields prefixed with `field`.
    pub fn problems(&self, field: &str) -> Vec<String> {
        let mut problems = Vec::new();
        if self.gym_id.is_empty() {
            problems.push(format!("{field}.gym_id: must name an environment"));
        }
        if self.frame_skip == 0 {
            problems.push(format!("{field}.frame_skip: must be >= 1"));
        }
        if !(self.noise_std.is_finite() && self.noise_std >= 0.0) {
            problems.push(format!("{field}.noise_std: must be finite and >= 0, got {}", self.noise_std));
        }
        if !(0.0..=1.0).contains(&self.epsilon) {
            problems.push(format!("{field}.epsilon: must be in [0, 1], got {}", self.epsilon));
        }
        if self.fixed_task.is_some() && !matches!(self.gym_id.as_str(), "door-open" | "door-open-v3") {
            problems.push(format!(
                "{field}.fixed_task: only Meta-World tasks have task variants (door-open), not `{}`",
                self.gym_id
            ));
        }
        problems
    }
}

/// `actor/python` of the source tree this binary was built from.
pub fn package_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python")
}

/// The Python interpreter for Python actors (found or created once per process).
pub fn interpreter() -> Result<PathBuf> {
    static PYTHON: OnceLock<std::result::Result<PathBuf, String>> = OnceLock::new();
    PYTHON.get_or_init(find_or_create).clone().map_err(ActorError::Python)
}

/// The environment variable that names the Python actors' interpreter; where it
/// is set, `setup_venv.sh` is not run.
pub const INTERPRETER_ENV: &str = "STRIDE_PYTHON";

fn find_or_create() -> std::result::Result<PathBuf, String> {
    if let Some(python) = std::env::var_os(INTERPRETER_ENV) {
        return Ok(PathBuf::from(python));
    }
    let script = package_dir().join("setup_venv.sh");
    info!(script = %script.display(), "preparing the Python actors' venv (the first time: about a minute)");
    let out = Command::new("bash").arg(&script).output().map_err(|e| format!("running {}: {e}", script.display()))?;
    if !out.status.success() {
        return Err(format!("{} failed ({}): {}", script.display(), out.status, stderr_tail(&out.stderr, 20)));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    stdout
        .lines()
        .last()
        .map(|l| PathBuf::from(l.trim()))
        .filter(|p| !p.as_os_str().is_empty())
        .ok_or_else(|| format!("{} printed no interpreter path", script.display()))
}

/// What a Python env is, read from its simulator (`--describe`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PythonEnvInfo {
    /// The env name the chunks carry.
    pub env_id: String,
    /// Control period: the simulator's timestep × frame skip.
    pub dt: f64,
    /// Floats per observation.
    pub obs_dim: u32,
    /// Floats per action.
    pub act_dim: u32,
}

/// The Python actor's exit report (`--report-out`): this type owns the JSON
/// that `stride_actor/__main__.py` writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PythonReport {
    /// The actor's id.
    pub actor_id: u32,
    /// Control period, seconds (from the simulator).
    pub dt: f64,
    /// Complete episodes.
    pub episodes: u64,
    /// Steps taken.
    pub steps: u64,
    /// Chunks published.
    pub chunks: u64,
    /// Mean undiscounted return of the complete episodes.
    pub mean_return: Option<f64>,
    /// Every chunk confirmed by the replay (true when nothing was published).
    pub confirmed: bool,
    /// Chunks not confirmed at exit.
    pub unconfirmed_chunks: u64,
    /// Stopped by a signal rather than by its budget.
    pub interrupted: bool,
    /// Wall-clock seconds of the loop.
    pub seconds: f64,
}

fn write_config(config: &ActorConfig, dir: &Path) -> Result<PathBuf> {
    let path = dir.join(format!("python-actor-{}-{}.toml", config.actor_id, std::process::id()));
    let text = config.to_toml()?;
    std::fs::write(&path, text).map_err(|e| ActorError::Python(format!("writing {}: {e}", path.display())))?;
    Ok(path)
}

/// δt and dims of `config`'s Python env, read from the simulator (once per
/// env, frame skip and kwargs in a process: a run and the experiment around it
/// ask for the same envs).
pub fn describe(config: &ActorConfig) -> Result<PythonEnvInfo> {
    type Key = (String, u32, Option<String>);
    static KNOWN: std::sync::Mutex<Vec<(Key, PythonEnvInfo)>> = std::sync::Mutex::new(Vec::new());
    let python = config.python.as_ref().ok_or_else(|| ActorError::Python("no [python] section".into()))?;
    let key: Key = (python.gym_id.clone(), python.frame_skip, python.env_kwargs.clone());
    let known = |k: &Key| KNOWN.lock().ok()?.iter().find(|(have, _)| have == k).map(|(_, info)| info.clone());
    if let Some(info) = known(&key) {
        return Ok(info);
    }
    let info = describe_now(config)?;
    if let Ok(mut cache) = KNOWN.lock() {
        cache.push((key, info.clone()));
    }
    Ok(info)
}

fn describe_now(config: &ActorConfig) -> Result<PythonEnvInfo> {
    let path = write_config(config, &tempfile_dir()?)?;
    let out = Command::new(interpreter()?)
        .args(["-m", "stride_actor", "--config"])
        .arg(&path)
        .arg("--describe")
        .stderr(Stdio::piped())
        .output();
    let _ = std::fs::remove_file(&path);
    let out = out.map_err(|e| ActorError::Python(format!("starting the Python actor: {e}")))?;
    if !out.status.success() {
        let tail = stderr_tail(&out.stderr, 10);
        return Err(ActorError::Python(format!("describing the env failed ({}): {tail}", out.status)));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| ActorError::Python(format!("env description: {e}")))
}

/// The last `lines` lines of a child's stderr, in order (a traceback reads top down).
fn stderr_tail(stderr: &[u8], lines: usize) -> String {
    let text = String::from_utf8_lossy(stderr);
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// The environment variable naming the `stride actor` process that started a
/// Python actor (`stride_actor/__main__.py` watches it).
pub const PARENT_PID_VAR: &str = "STRIDE_PARENT_PID";

/// Runs the Python actor of `config` until it exits; `shutdown` is forwarded
/// as SIGTERM (it then stops after its current step and waits briefly for
/// the replay's receipt, as a Rust actor does).
pub fn run(config: &ActorConfig, shutdown: &AtomicBool) -> Result<ActorReport> {
    let dir = tempfile_dir()?;
    let path = write_config(config, &dir)?;
    let report_path = dir.join(format!("python-actor-{}-{}.report.json", config.actor_id, std::process::id()));
    let _ = std::fs::remove_file(&report_path);
    let started = Instant::now();
    let mut child = Command::new(interpreter()?)
        .args(["-m", "stride_actor", "--config"])
        .arg(&path)
        .arg("--report-out")
        .arg(&report_path)
        // If this process dies without a chance to forward a signal (kill -9),
        // the Python actor sees its parent change and stops by itself.
        .env(PARENT_PID_VAR, std::process::id().to_string())
        .stdin(Stdio::null())
        .spawn()
        .map_err(|e| ActorError::Python(format!("starting the Python actor: {e}")))?;
    let mut signalled = false;
    let status = loop {
        if let Some(status) = child.try_wait().map_err(|e| ActorError::Python(format!("waiting: {e}")))? {
            break status;
        }
        if shutdown.load(Ordering::Relaxed) && !signalled {
            signalled = true;
            // SIGTERM (the Python actor's own stop flag); `Child::kill` would be SIGKILL.
            let _ = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let _ = std::fs::remove_file(&path);
    let report = std::fs::read(&report_path).ok().and_then(|bytes| serde_json::from_slice::<PythonReport>(&bytes).ok());
    let _ = std::fs::remove_file(&report_path);
    let Some(report) = report else {
        return Err(ActorError::Python(format!("the Python actor exited ({status}) without a report")));
    };
    if !status.success() && report.confirmed {
        return Err(ActorError::Python(format!("the Python actor exited with {status}")));
    }
    Ok(ActorReport {
        actor_id: report.actor_id,
        dt: report.dt,
        episodes: report.episodes,
        steps: report.steps,
        unfinished_episode_steps: 0,
        chunks: report.chunks,
        mean_return: report.mean_return,
        stop: if report.interrupted { StopReason::Shutdown } else { StopReason::Budget },
        elapsed: started.elapsed(),
        confirmed: report.confirmed,
        publisher: None,
        unconfirmed_chunks: report.unconfirmed_chunks,
    })
}

fn tempfile_dir() -> Result<PathBuf> {
    let dir = std::env::temp_dir().join("stride-python-actors");
    std::fs::create_dir_all(&dir).map_err(|e| ActorError::Python(format!("creating {}: {e}", dir.display())))?;
    Ok(dir)
}
