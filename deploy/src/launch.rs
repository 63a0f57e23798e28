//! Starting a run's services as `stride` child processes and waiting for
//! them, for `stride run` and `stride experiment` alike.
//!
//! Every wait here has a deadline and says what it waits for (a log line
//! every [`LOG_EVERY`] when no progress bar shows it), and every wait loop
//! checks every child: a needed process that exits stops the wait within
//! [`POLL`] with an error naming it, its exit status and its log file.
//!
//! # Layout
//! - [`Launch`] — where a run's configs and logs go, the binary, the stop flag.
//! - [`Launch::start_server`] — a replay or learner, up to the address it serves.
//! - [`Launch::spawn_actor`] — an actor process from its config.
//! - [`EvaluationPlan`], [`Launch::train_with_evaluators`] — a learner and the
//!   evaluators that follow it, until they have played its final version.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use stride_actor::ActorConfig;
use stride_learner::LearnerConfig;
use stride_proto::metric_lines::{EpisodeRecord, read_records};
use stride_proto::pb::{self, GetPolicyRequest, policy_service_client::PolicyServiceClient};
use tracing::info;

use crate::supervisor::{GRACE, Supervisor};

/// How long a replay may take to load datasets, or a learner to bind, before it serves.
pub const SERVER_START_TIMEOUT: Duration = Duration::from_secs(300);
/// How often wait loops check their children.
pub const POLL: Duration = Duration::from_millis(250);
/// How often a wait without a progress bar logs what it waits for.
pub const LOG_EVERY: Duration = Duration::from_secs(10);
/// A learner that neither publishes nor writes a metrics line for this long has stalled.
pub const STALL_TIMEOUT: Duration = Duration::from_secs(300);
/// How long evaluators may take to play the final version after training.
pub const FINAL_EVAL_TIMEOUT: Duration = Duration::from_secs(600);

/// Writes `value` as TOML (the per-process config files of a run).
pub fn write_toml<T: serde::Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    std::fs::write(path, toml::to_string_pretty(value)?).with_context(|| format!("writing {}", path.display()))
}

/// Where one run's children get their configs and logs.
#[derive(Debug, Clone, Copy)]
pub struct Launch<'a> {
    /// The `stride` binary (children run its subcommands).
    pub exe: &'a Path,
    /// Per-process config files and ready files go here.
    pub dir: &'a Path,
    /// `<name>.log` of every child goes here.
    pub logs: &'a Path,
    /// Set on Ctrl-C / SIGTERM: every wait returns an error.
    pub stop: &'a AtomicBool,
}

impl Launch<'_> {
    fn log(&self, name: &str) -> PathBuf {
        self.logs.join(format!("{name}.log"))
    }

    /// Starts `stride <service>` (`replay` or `learner`) with `config` written
    /// to `<dir>/<service>.toml` and waits until it writes the address it
    /// serves on; returns the child and the address.
    pub fn start_server<T: serde::Serialize>(
        &self,
        sup: &mut Supervisor,
        service: &str,
        config: &T,
    ) -> anyhow::Result<(usize, String)> {
        self.start_named_server(sup, service, service, config)
    }

    /// [`Launch::start_server`] under its own `name` (config, ready file and
    /// log), e.g. `replay-1` for the second shard of a sharded replay.
    pub fn start_named_server<T: serde::Serialize>(
        &self,
        sup: &mut Supervisor,
        subcommand: &str,
        name: &str,
        config: &T,
    ) -> anyhow::Result<(usize, String)> {
        let toml_path = self.dir.join(format!("{name}.toml"));
        write_toml(&toml_path, config)?;
        let ready = self.dir.join(format!("{name}.addr"));
        let _ = std::fs::remove_file(&ready);
        let args = vec![
            subcommand.to_owned(),
            "--config".into(),
            toml_path.display().to_string(),
            "--ready-file".into(),
            ready.display().to_string(),
        ];
        let idx = sup.spawn(name, self.exe, &args, &self.log(name))?;
        let deadline = Instant::now() + SERVER_START_TIMEOUT;
        let mut last_log = Instant::now();
        loop {
            if let Ok(addr) = std::fs::read_to_string(&ready) {
                return Ok((idx, addr.trim().to_owned()));
            }
            if let Some(status) = sup.poll(idx)? {
                bail!("{name} exited before serving ({status}); see {}", self.log(name).display());
            }
            if self.stop.load(Ordering::Relaxed) {
                bail!("interrupted while the {name} was starting");
            }
            if Instant::now() > deadline {
                bail!("{name} did not serve within {SERVER_START_TIMEOUT:?}; see {}", self.log(name).display());
            }
            if last_log.elapsed() >= LOG_EVERY {
                last_log = Instant::now();
                info!(name, log = %self.log(name).display(), "waiting for the service to serve");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Starts `stride actor` with `config` written to `<dir>/<name>.toml`.
    ///
    /// A Python actor is handed the venv's interpreter (`STRIDE_PYTHON`), prepared
    /// once by this process: a child that ran `setup_venv.sh` itself would call
    /// cargo for the native extension, which waits for any other cargo command on
    /// the same target directory (a user's `cargo test` beside the run), and an
    /// evaluator that waits misses the learner's versions meanwhile.
    pub fn spawn_actor(&self, sup: &mut Supervisor, name: &str, config: &ActorConfig) -> anyhow::Result<usize> {
        let path = self.dir.join(format!("{name}.toml"));
        std::fs::write(&path, config.to_toml()?).with_context(|| format!("writing {}", path.display()))?;
        let args = vec!["actor".into(), "--config".into(), path.display().to_string()];
        let python = if config.python.is_some() { Some(stride_actor::python::interpreter()?) } else { None };
        let env: Vec<(&str, &std::ffi::OsStr)> =
            python.iter().map(|p| (stride_actor::python::INTERPRETER_ENV, p.as_os_str())).collect();
        sup.spawn_with_env(name, self.exe, &args, &env, &self.log(name))
    }

    /// Starts the learner of `plan` and its actors, follows training to its
    /// last update, waits until every evaluator has played
    /// `plan.final_episodes` episodes of the final version and every finite
    /// actor has finished, then stops them all. `servers` are children
    /// started earlier that must keep running meanwhile (the replay);
    /// `on_version` sees the learner's latest version on every poll.
    pub fn train_with_evaluators(
        &self,
        sup: &mut Supervisor,
        plan: &EvaluationPlan,
        servers: &[usize],
        on_version: &mut dyn FnMut(&pb::PolicyVersion),
    ) -> anyhow::Result<Trained> {
        // The Python actors' venv is made ready before the learner starts, so that
        // no evaluator starts late (see `spawn_actor`).
        if plan.evaluators.iter().chain(&plan.companions).any(|(_, config)| config.python.is_some()) {
            stride_actor::python::interpreter()?;
        }
        let (learner, addr) = self.start_server(sup, "learner", &plan.learner)?;
        let url = format!("http://{addr}");
        // Learned-policy actors follow this learner, wherever it was bound.
        let follow = |config: &ActorConfig| {
            let mut config = config.clone();
            if config.policy.kind == stride_actor::PolicyKind::Learned {
                config.policy.learner = Some(url.clone());
                config.token_file = config.token_file.or_else(|| plan.learner.serving.token_file.clone());
            }
            config
        };
        let token = stride_service::auth::BearerToken::from_optional_file(plan.learner.serving.token_file.as_deref())?;
        let mut evaluators = Vec::new();
        for (name, config) in &plan.evaluators {
            let config = follow(config);
            let idx = self.spawn_actor(sup, name, &config)?;
            evaluators.push((name.as_str(), config, idx));
        }
        let (mut running, mut finite) = (Vec::new(), Vec::new());
        for (name, config) in &plan.companions {
            let idx = self.spawn_actor(sup, name, &follow(config))?;
            if config.episodes.is_some() || config.total_steps.is_some() { finite.push(idx) } else { running.push(idx) }
        }
        let mut needed = servers.to_vec();
        needed.push(learner);
        needed.extend(evaluators.iter().map(|e| e.2));
        needed.extend(&running);

        let blocking = stride_service::client::Blocking::new()?;
        let channel = blocking
            .within("connecting to the learner", SERVER_START_TIMEOUT, async {
                stride_proto::tonic::transport::Endpoint::from_shared(url.clone())?.connect().await
            })?
            .with_context(|| format!("connecting to the learner at {addr}"))?;
        let mut policy = PolicyServiceClient::new(stride_service::client::authed(channel, token.clone()))
            .max_decoding_message_size(stride_proto::MAX_MESSAGE_BYTES);
        let updates = plan.learner.updates;
        let started = Instant::now();
        let (mut step, mut version, mut moved_at, mut last_log) = (None::<u64>, 0, Instant::now(), Instant::now());
        // Progress is a new published step or a growing metrics file: versions
        // alone can be further apart than the stall timeout.
        let metrics_len =
            || plan.learner.metrics_path.as_deref().and_then(|p| std::fs::metadata(p).ok()).map(|m| m.len());
        let mut metrics_seen = metrics_len();
        // Training: until the learner has published the version of its last update.
        while step.is_none_or(|s| s < updates) {
            if self.stop.load(Ordering::Relaxed) {
                bail!("interrupted");
            }
            sup.check(&needed, &finite)?;
            let call = blocking.within("GetPolicy", Duration::from_secs(5), policy.get_policy(GetPolicyRequest {}));
            if let Ok(Ok(latest)) = call {
                let latest = latest.into_inner();
                if step != Some(latest.step) {
                    moved_at = Instant::now();
                }
                (step, version) = (Some(latest.step), latest.version);
                on_version(&latest);
            }
            let metrics_now = metrics_len();
            if metrics_now != metrics_seen {
                (metrics_seen, moved_at) = (metrics_now, Instant::now());
            }
            if moved_at.elapsed() > STALL_TIMEOUT {
                bail!(
                    "the learner made no progress for {STALL_TIMEOUT:?} (step {}); see {}",
                    step.map_or_else(|| "none published".into(), |s| s.to_string()),
                    self.log("learner").display()
                );
            }
            if last_log.elapsed() >= LOG_EVERY {
                last_log = Instant::now();
                info!(step, version, updates, "training");
            }
            std::thread::sleep(POLL);
        }
        drop(policy);
        drop(blocking);
        info!(seconds = started.elapsed().as_secs_f64(), version, "training done; evaluating the final version");

        // Evaluation of the final version (episodes tagged with its step).
        let deadline = Instant::now() + FINAL_EVAL_TIMEOUT;
        let want = plan.final_episodes as usize;
        loop {
            if self.stop.load(Ordering::Relaxed) {
                bail!("interrupted");
            }
            sup.check(&needed, &finite)?;
            let played: Vec<(&str, usize)> = evaluators
                .iter()
                .map(|(name, config, _)| Ok((*name, episodes_at_step(config.metrics_path.as_deref(), updates)?)))
                .collect::<anyhow::Result<_>>()?;
            let finite_left = finite.iter().filter(|&&idx| !sup.exited(idx)).count();
            if played.iter().all(|&(_, n)| n >= want) && finite_left == 0 {
                break;
            }
            let waiting = played
                .iter()
                .filter(|&&(_, n)| n < want)
                .map(|(name, n)| format!("{name} {n}/{want}"))
                .collect::<Vec<_>>()
                .join(", ");
            if Instant::now() > deadline {
                bail!(
                    "evaluation of version {version} did not finish within {FINAL_EVAL_TIMEOUT:?} \
                     (episodes of the final version: {waiting}; {finite_left} baseline actors running)"
                );
            }
            if last_log.elapsed() >= LOG_EVERY {
                last_log = Instant::now();
                info!(version, episodes = %waiting, baselines_running = finite_left, "waiting for the final evaluation");
            }
            std::thread::sleep(POLL);
        }
        let actors: Vec<usize> = evaluators.iter().map(|e| e.2).chain(running).chain(finite).collect();
        sup.stop_all(&actors, GRACE);
        sup.stop_all(&[learner], GRACE);
        Ok(Trained { version, step: updates })
    }
}

/// A learner and the actors that run beside it.
#[derive(Debug, Clone)]
pub struct EvaluationPlan {
    /// The learner (its `replay` set); `updates` is where training ends.
    pub learner: LearnerConfig,
    /// Evaluators by process name: learned-policy actors with a
    /// `metrics_path`, running until stopped. Every learned-policy actor of
    /// the plan is pointed at the plan's learner when it starts.
    pub evaluators: Vec<(String, ActorConfig)>,
    /// Other actors by process name: with an episode or step budget they
    /// must finish successfully (baselines), without one they run until
    /// stopped (online actors).
    pub companions: Vec<(String, ActorConfig)>,
    /// Episodes each evaluator plays with the final version.
    pub final_episodes: u64,
}

/// How training ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Trained {
    /// The final policy version.
    pub version: u64,
    /// Its learner step (the update budget).
    pub step: u64,
}

/// The per-episode records an actor appended to `path` (none if it has not
/// written any yet). Read strictly: a line that is not an [`EpisodeRecord`]
/// is an error naming the file and line (actors write each line with one
/// `write`, so a reader never sees half of one).
pub fn episode_records(path: &Path) -> anyhow::Result<Vec<EpisodeRecord>> {
    Ok(read_records::<EpisodeRecord>(path)?)
}

/// Episodes in `path` played by the version published at `step`.
fn episodes_at_step(path: Option<&Path>, step: u64) -> anyhow::Result<usize> {
    let Some(path) = path else { return Ok(0) };
    Ok(episode_records(path)?.iter().filter(|e| e.policy_step == Some(step)).count())
}

/// An evaluator for `actor`'s environment: deterministic episodes of every
/// policy version the plan's learner publishes (`episodes` per version),
/// returns appended to `metrics` (emptied first), nothing published.
pub fn evaluator(actor: &ActorConfig, actor_id: u32, episodes: u64, metrics: &Path) -> ActorConfig {
    let mut eval = actor.clone();
    eval.seed = crate::companion_ids::Companion::Evaluator.seed(actor.seed, actor_id);
    eval.actor_id = actor_id;
    eval.episodes = None;
    eval.total_steps = None;
    eval.publish = false;
    eval.policy = stride_actor::PolicyConfig {
        kind: stride_actor::PolicyKind::Learned,
        deterministic: true,
        episodes_per_version: Some(episodes),
        ..stride_actor::PolicyConfig::default()
    };
    let _ = std::fs::remove_file(metrics);
    eval.metrics_path = Some(metrics.to_owned());
    eval
}
