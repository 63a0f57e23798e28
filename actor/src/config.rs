//! The configuration of one actor process.
//!
//! A serde struct read from TOML by the `stride actor` CLI (which may override a
//! few fields from flags). Unknown fields are rejected so that a typo does not
//! silently fall back to a default; [`ActorConfig::validate`] reports every
//! problem at once. The `///` docs of the fields are what `--help` shows.
//!
//! `actor_id` and `seed` have no defaults: two actors sharing an id would break
//! the replay's per-actor sequence checks, and two sharing a seed would collect
//! the same trajectories.
//!
//! # Layout
//! - [`ActorConfig`] — the top level, with budgets, transport and pacing.
//! - [`EnvConfig`], [`EnvName`] — which environment, δt, episode length, reward.
//! - Policy settings are [`crate::policy::PolicyConfig`].

use std::time::Duration;

use iceoryx2::prelude::ServiceName;
use serde::{Deserialize, Serialize};
use stride_proto::chunk_channel::ChannelNames;

use crate::chunk_builder::DEFAULT_CHUNK_STEPS;
use crate::episode::{EpisodeLength, TimeLimit};
use crate::error::{ActorError, Result};
use crate::pendulum::PendulumReward;
use crate::policy::PolicyConfig;

/// Largest accepted `chunk_steps` (keeps one chunk's shared memory small).
pub const MAX_CHUNK_STEPS: usize = 1 << 16;
/// Largest accepted `first_episode` (a Rust env draws that many resets first).
pub const MAX_FIRST_EPISODE: u64 = 1 << 30;
/// Episode length when neither `episode_seconds` nor `episode_steps` is given.
pub const DEFAULT_EPISODE_SECONDS: f64 = 10.0;

/// Settings of one actor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ActorConfig {
    /// Stable id of this actor, unique among the actors of one replay (required).
    pub actor_id: u32,
    /// Seed of the actor's random numbers (resets, noise); give every actor its own (required).
    pub seed: u64,
    /// Environment, control period and episode length.
    #[serde(default)]
    pub env: EnvConfig,
    /// Behaviour policy and its noise.
    #[serde(default)]
    pub policy: PolicyConfig,
    /// Steps per chunk; a chunk is also emitted at every episode end.
    #[serde(default = "default_chunk_steps")]
    pub chunk_steps: usize,
    /// Stop after this many complete episodes; absent: no episode budget.
    #[serde(default)]
    pub episodes: Option<u64>,
    /// Index of the first episode (default 0), for evaluators: a fresh actor
    /// then plays the start states of a long-running one's episodes k, k+1, …
    /// (`bench/peers/offline_peers.py` evaluates each policy version with the
    /// episodes stride's evaluator played). Python envs seed episode k
    /// directly; a Rust env draws and discards k resets of the actor's
    /// generator first, which matches when the policy draws no random numbers
    /// (a deterministic learned policy). `episodes` counts from it.
    #[serde(default)]
    pub first_episode: u64,
    /// Stop after the episode during which this many steps were reached; absent: no step budget.
    /// Without either budget the actor runs until shutdown.
    #[serde(default)]
    pub total_steps: Option<u64>,
    /// Prefix of the iceoryx2 service names; must match the replay's.
    #[serde(default = "default_service_prefix")]
    pub service_prefix: String,
    /// A replay on another host, `http://host:port`: chunks go over gRPC
    /// `Insert` (durable replies, re-sent until confirmed) instead of iceoryx2.
    #[serde(default)]
    pub replay: Option<String>,
    /// A file holding the bearer token for the replay's `Insert` and the
    /// learner's policy RPCs, when they require one.
    #[serde(default)]
    pub token_file: Option<std::path::PathBuf>,
    /// CA certificate (PEM) that `https://` replay and learner addresses are verified against.
    #[serde(default)]
    pub tls_ca: Option<std::path::PathBuf>,
    /// Pace steps to wall-clock time (one step per δt) instead of running as fast as possible.
    #[serde(default)]
    pub realtime: bool,
    /// Minimum gap between "chunks ready" notifications in ms (episode ends are always notified).
    #[serde(default = "default_notify_interval_ms")]
    pub notify_interval_ms: f64,
    /// How long to wait for the replay to subscribe before giving up, seconds.
    #[serde(default = "default_wait_for_replay_seconds")]
    pub wait_for_replay_seconds: f64,
    /// How long a learned policy waits for a learner that does not answer
    /// (neither its policy stream nor its gRPC health check) before the actor
    /// gives up, seconds. A learner that answers is waited for as long as it
    /// takes to publish its first version.
    #[serde(default = "default_wait_for_learner_seconds")]
    pub wait_for_learner_seconds: f64,
    /// Minimum gap between two per-episode info log lines, seconds (0 logs every episode).
    #[serde(default = "default_log_interval_seconds")]
    pub log_interval_seconds: f64,
    /// Publish chunks to the replay. Off for evaluators: they only play
    /// episodes and report returns.
    #[serde(default = "default_publish")]
    pub publish: bool,
    /// Append one JSON line per finished episode here (actor, δt, episode,
    /// return, steps, policy version, time): evaluation return over training.
    #[serde(default)]
    pub metrics_path: Option<std::path::PathBuf>,
    /// Run this actor in Python (`actor/python`, `stride_actor`) on this
    /// Gymnasium env instead of a built-in Rust env. `env.name`, `env.dt`,
    /// `env.reward` and the Rust policy's `scripted`/`noise` do not apply:
    /// δt is read from the simulator ([`crate::python::describe`]).
    #[serde(default)]
    pub python: Option<crate::python::PythonEnvConfig>,
}

fn default_publish() -> bool {
    true
}

/// Environments an actor can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum EnvName {
    /// Gym's Pendulum-v1 at control period `dt`.
    #[default]
    Pendulum,
}

/// Environment settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// Which environment.
    #[serde(default)]
    pub name: EnvName,
    /// Control period δt in seconds (the paper's pendulum: 0.02, 0.01, 0.005).
    #[serde(default = "default_dt")]
    pub dt: f64,
    /// Episode length in simulated seconds, rounded up to whole steps (default 10 s).
    #[serde(default)]
    pub episode_seconds: Option<f64>,
    /// Episode length in steps; give this or `episode_seconds`, not both.
    #[serde(default)]
    pub episode_steps: Option<u64>,
    /// Reward: `{ kind = "sparse", scale, theta_window, theta_dot_window }` or
    /// `{ kind = "dense", scale_by_dt }`.
    #[serde(default)]
    pub reward: PendulumReward,
}

fn default_chunk_steps() -> usize {
    DEFAULT_CHUNK_STEPS
}
fn default_service_prefix() -> String {
    "stride/default".to_owned()
}
fn default_notify_interval_ms() -> f64 {
    1.0
}
fn default_wait_for_replay_seconds() -> f64 {
    30.0
}
fn default_wait_for_learner_seconds() -> f64 {
    60.0
}
fn default_log_interval_seconds() -> f64 {
    5.0
}
fn default_dt() -> f64 {
    0.02
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            name: EnvName::default(),
            dt: default_dt(),
            episode_seconds: None,
            episode_steps: None,
            reward: PendulumReward::default(),
        }
    }
}

impl EnvConfig {
    /// The configured episode length (steps win; both set is a validation error).
    pub fn episode_length(&self) -> EpisodeLength {
        match (self.episode_steps, self.episode_seconds) {
            (Some(steps), _) => EpisodeLength::Steps(steps),
            (None, Some(seconds)) => EpisodeLength::Seconds(seconds),
            (None, None) => EpisodeLength::Seconds(DEFAULT_EPISODE_SECONDS),
        }
    }

    fn problems(&self, field: &str) -> Vec<String> {
        let mut problems = Vec::new();
        if !(self.dt.is_finite() && self.dt > 0.0) {
            problems.push(format!("{field}.dt: must be finite and > 0, got {}", self.dt));
        }
        if self.episode_seconds.is_some() && self.episode_steps.is_some() {
            problems.push(format!("{field}: give `episode_seconds` or `episode_steps`, not both"));
        } else if let Err(ActorError::InvalidConfig { problems: length }) =
            TimeLimit::new(self.episode_length(), self.dt)
        {
            problems.extend(length.into_iter().map(|p| format!("{field}: {p}")));
        }
        problems.extend(self.reward.problems(&format!("{field}.reward")));
        problems
    }
}

impl ActorConfig {
    /// All defaults, with the two settings that have none.
    pub fn new(actor_id: u32, seed: u64) -> Self {
        Self {
            actor_id,
            seed,
            env: EnvConfig::default(),
            policy: PolicyConfig::default(),
            chunk_steps: default_chunk_steps(),
            episodes: None,
            first_episode: 0,
            total_steps: None,
            service_prefix: default_service_prefix(),
            replay: None,
            token_file: None,
            tls_ca: None,
            realtime: false,
            notify_interval_ms: default_notify_interval_ms(),
            wait_for_replay_seconds: default_wait_for_replay_seconds(),
            wait_for_learner_seconds: default_wait_for_learner_seconds(),
            log_interval_seconds: default_log_interval_seconds(),
            publish: true,
            metrics_path: None,
            python: None,
        }
    }

    /// The config as the actor runs it, as TOML: every default filled in, and
    /// the settings that do not apply left out (a Python actor has no
    /// `env.name`, `env.dt`, `env.reward`, `policy.scripted` or `policy.noise`:
    /// its env, δt and noise are its `[python]` section's). What run
    /// directories keep and what every episode record carries.
    pub fn to_toml(&self) -> Result<String> {
        let invalid = |e: &dyn std::fmt::Display| ActorError::InvalidConfig { problems: vec![format!("as TOML: {e}")] };
        let mut value = toml::Table::try_from(self).map_err(|e| invalid(&e))?;
        if self.python.is_some() {
            if let Some(toml::Value::Table(env)) = value.get_mut("env") {
                for key in ["name", "dt", "reward"] {
                    env.remove(key);
                }
            }
            if let Some(toml::Value::Table(policy)) = value.get_mut("policy") {
                for key in ["scripted", "noise"] {
                    policy.remove(key);
                }
            }
        }
        toml::to_string_pretty(&value).map_err(|e| invalid(&e))
    }

    /// Checks every setting; the error lists all problems, one per field.
    pub fn validate(&self) -> Result<()> {
        let mut problems = self.env.problems("env");
        problems.extend(self.policy.problems("policy"));
        if let Some(python) = &self.python {
            problems.extend(python.problems("python"));
        }
        if !(1..=MAX_CHUNK_STEPS).contains(&self.chunk_steps) {
            problems.push(format!("chunk_steps: must be in 1..={MAX_CHUNK_STEPS}, got {}", self.chunk_steps));
        }
        if self.episodes == Some(0) {
            problems.push("episodes: must be >= 1 (leave it out to run until shutdown)".to_owned());
        }
        if self.first_episode > MAX_FIRST_EPISODE {
            problems.push(format!("first_episode: must be <= {MAX_FIRST_EPISODE}, got {}", self.first_episode));
        }
        if self.total_steps == Some(0) {
            problems.push("total_steps: must be >= 1 (leave it out to run until shutdown)".to_owned());
        }
        if let Some(replay) = &self.replay
            && !(replay.starts_with("http://") || replay.starts_with("https://"))
        {
            problems.push(format!("replay: `{replay}` is not an http(s)://host:port address"));
        }
        if self.service_prefix.is_empty() {
            problems.push("service_prefix: must not be empty".to_owned());
        }
        let names = ChannelNames::new(&self.service_prefix);
        for name in [&names.chunks, &names.ready] {
            if let Err(e) = ServiceName::new(name) {
                problems.push(format!("service_prefix: `{name}` is not a valid iceoryx2 service name ({e:?})"));
            }
        }
        for (field, value) in [
            ("notify_interval_ms", self.notify_interval_ms / 1000.0),
            ("wait_for_replay_seconds", self.wait_for_replay_seconds),
            ("wait_for_learner_seconds", self.wait_for_learner_seconds),
            ("log_interval_seconds", self.log_interval_seconds),
        ] {
            if Duration::try_from_secs_f64(value).is_err() {
                problems.push(format!("{field}: must be a finite duration >= 0, got {value}"));
            }
        }
        if problems.is_empty() { Ok(()) } else { Err(ActorError::InvalidConfig { problems }) }
    }

    /// [`Self::notify_interval_ms`] as a duration (0 if invalid; validate first).
    pub fn notify_interval(&self) -> Duration {
        Duration::try_from_secs_f64(self.notify_interval_ms / 1000.0).unwrap_or_default()
    }

    /// [`Self::wait_for_replay_seconds`] as a duration (0 if invalid; validate first).
    pub fn wait_for_replay(&self) -> Duration {
        Duration::try_from_secs_f64(self.wait_for_replay_seconds).unwrap_or_default()
    }

    /// [`Self::wait_for_learner_seconds`] as a duration (0 if invalid; validate first).
    pub fn wait_for_learner(&self) -> Duration {
        Duration::try_from_secs_f64(self.wait_for_learner_seconds).unwrap_or_default()
    }

    /// [`Self::log_interval_seconds`] as a duration (0 if invalid; validate first).
    pub fn log_interval(&self) -> Duration {
        Duration::try_from_secs_f64(self.log_interval_seconds).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::{BalanceGains, PolicyKind};

    const EXAMPLE: &str = r#"
        actor_id = 3
        seed = 1234
        chunk_steps = 32
        episodes = 100
        service_prefix = "stride/pendulum"
        realtime = false
        notify_interval_ms = 2.5
        wait_for_replay_seconds = 10

        [env]
        name = "pendulum"
        dt = 0.005
        episode_seconds = 10.0
        reward = { kind = "sparse", scale = 100.0, theta_window = 0.1 }

        [policy]
        kind = "scripted"
        scripted = { balance = "pd" }
        noise = { ou_theta = 2.0, ou_sigma = 0.5, epsilon = 0.05, segment_rate_hz = 0.1, segment_seconds = 0.5 }
    "#;

    #[test]
    fn parses_a_toml_example() {
        let config: ActorConfig = toml::from_str(EXAMPLE).expect("valid toml");
        config.validate().expect("valid config");
        assert_eq!((config.actor_id, config.seed, config.chunk_steps), (3, 1234, 32));
        assert_eq!(config.episodes, Some(100));
        assert_eq!(config.total_steps, None);
        assert_eq!(config.env.dt, 0.005);
        assert_eq!(config.env.episode_length(), EpisodeLength::Seconds(10.0));
        assert_eq!(
            config.env.reward,
            PendulumReward::Sparse { scale: 100.0, theta_window: 0.1, theta_dot_window: 0.5 }
        );
        assert_eq!(config.policy.kind, PolicyKind::Scripted);
        assert_eq!(config.policy.scripted.balance, BalanceGains::Pd);
        assert_eq!(config.policy.noise.epsilon, 0.05);
        assert_eq!(config.notify_interval(), Duration::from_micros(2500));
        assert_eq!(config.wait_for_replay(), Duration::from_secs(10));
    }

    #[test]
    fn minimal_config_takes_defaults() {
        let config: ActorConfig = toml::from_str("actor_id = 0\nseed = 7").expect("valid toml");
        config.validate().expect("valid config");
        assert_eq!(config, ActorConfig::new(0, 7));
        assert_eq!(config.env.episode_length(), EpisodeLength::Seconds(DEFAULT_EPISODE_SECONDS));
        assert_eq!(config.service_prefix, "stride/default");
        assert_eq!(config.chunk_steps, 64);
        assert!(!config.realtime);
    }

    #[test]
    fn seed_is_required_and_unknown_fields_are_rejected() {
        assert!(toml::from_str::<ActorConfig>("actor_id = 0").is_err());
        assert!(toml::from_str::<ActorConfig>("actor_id = 0\nseed = 1\nchunk_step = 3").is_err());
        assert!(toml::from_str::<ActorConfig>("actor_id = 0\nseed = 1\n[env]\ndtt = 0.1").is_err());
        let bad_reward = "actor_id = 0\nseed = 1\n[env]\nreward = { kind = \"dense\", scale = 2.0 }";
        assert!(toml::from_str::<ActorConfig>(bad_reward).is_err());
        let dense = "actor_id = 0\nseed = 1\n[env]\nreward = { kind = \"dense\", scale_by_dt = true }";
        let config: ActorConfig = toml::from_str(dense).expect("valid toml");
        assert_eq!(config.env.reward, PendulumReward::Dense { scale_by_dt: true });
    }

    #[test]
    fn validation_reports_every_problem_at_once() {
        let mut config = ActorConfig::new(0, 1);
        config.env.dt = -0.01;
        config.env.episode_seconds = Some(5.0);
        config.env.episode_steps = Some(100);
        config.policy.kind = PolicyKind::Learned;
        config.policy.noise.epsilon = 2.0;
        config.chunk_steps = 0;
        config.episodes = Some(0);
        config.service_prefix = String::new();
        config.notify_interval_ms = f64::NAN;
        let Err(ActorError::InvalidConfig { problems }) = config.validate() else {
            panic!("expected invalid config");
        };
        for needle in [
            "env.dt",
            "not both",
            "needs a learner",
            "policy.noise.epsilon",
            "chunk_steps",
            "episodes",
            "service_prefix",
            "notify_interval_ms",
        ] {
            assert!(problems.iter().any(|p| p.contains(needle)), "no `{needle}` in {problems:#?}");
        }
    }
}
