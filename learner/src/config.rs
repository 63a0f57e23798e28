//! Learner configuration: one serde struct, every option one field of the run
//! config, defaults from the paper (pendulum), unknown fields refused.
//!
//! # Layout
//! - [`LearnerConfig`] — the service.
//! - [`SamplerConfig`] — which n-step batches to request.
//! - [`RegulariserAt`] — where the CQL regulariser is evaluated.
//! - [`one_or_many`] — `replay = "…"` or `replay = ["…", "…"]` (shards).

use serde::{Deserialize, Serialize};

use crate::cql::RegulariserState;

/// Which batches the learner asks the replay for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplerConfig {
    /// `one_step` (naive mixing), `adaptive` (n = N/δt), `max_n`, or `fixed`.
    pub mode: String,
    /// n for `fixed`.
    pub fixed_n: u32,
    /// Horizon N in seconds (0: the largest δt).
    pub horizon_seconds: f64,
    /// γ per step of the coarsest δt.
    pub gamma: f64,
    /// Only these δts (individual training); empty: all.
    pub dt_filter: Vec<f64>,
    /// Batches in flight on the stream.
    pub prefetch: u32,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            mode: "adaptive".into(),
            fixed_n: 0,
            horizon_seconds: 0.0,
            gamma: 0.99,
            dt_filter: Vec::new(),
            prefetch: 8,
        }
    }
}

/// Where the CQL regulariser is evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegulariserAt {
    /// `s_{t+n}` with the data action `a_{t+n}` (the paper).
    Bootstrap,
    /// `s_t` with the batch action (the public code).
    First,
}

impl From<RegulariserAt> for RegulariserState {
    fn from(value: RegulariserAt) -> Self {
        match value {
            RegulariserAt::Bootstrap => RegulariserState::Bootstrap,
            RegulariserAt::First => RegulariserState::First,
        }
    }
}

/// The learner service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// Replay address, e.g. `http://127.0.0.1:50051`, or a list of them: the
    /// shards of a sharded replay, sampled together (`learner/src/shards.rs`).
    #[serde(deserialize_with = "one_or_many")]
    pub replay: Vec<String>,
    /// How long a replay shard may be unreachable (its stream broken, its
    /// process restarting) before the learner stops with an error naming it.
    pub shard_timeout_seconds: f64,
    /// PolicyService listen address (port 0: any free port).
    pub listen: String,
    /// The batches to train on.
    pub sampler: SamplerConfig,
    /// Append the normalised δt to observations (the paper does for pendulum).
    pub dt_conditioning: bool,
    /// Where the CQL regulariser is evaluated.
    pub regulariser: RegulariserAt,
    /// Hidden widths of every network.
    pub hidden: Vec<usize>,
    /// Critic learning rate.
    pub q_lr: f32,
    /// Policy and α learning rate.
    pub policy_lr: f32,
    /// CQL regulariser weight.
    pub cql_weight: f32,
    /// Rows per batch.
    pub batch_size: u32,
    /// Updates to run (then the learner keeps serving its last policy until stopped).
    pub updates: u64,
    /// Publish a new policy version every this many updates.
    pub publish_every: u64,
    /// Environment action units per policy unit (symmetric bound; pendulum: 2 N·m).
    pub action_scale: f32,
    /// Checkpoint directory (absent: no checkpoints).
    pub checkpoint_dir: Option<std::path::PathBuf>,
    /// Write a checkpoint every this many updates (and at the end).
    pub checkpoint_every: u64,
    /// Continue from the checkpoint in `checkpoint_dir` if there is one.
    pub resume: bool,
    /// Append training metrics as JSON lines here (losses, α, mean Q per δt,
    /// updates/s, batch-wait fraction, policy version).
    pub metrics_path: Option<std::path::PathBuf>,
    /// Updates between two metrics lines.
    pub metrics_every: u64,
    /// Seed of initialisation, noise and sampling.
    pub seed: u64,
    /// Run the two critics on two threads; turn off when several learners
    /// share the machine's cores.
    pub parallel_critics: bool,
    /// A file holding the bearer token that `WatchPolicy`, `GetPolicy` and
    /// `Act` require (absent: no token).
    pub token_file: Option<std::path::PathBuf>,
    /// TLS certificate chain (PEM); with `tls_key`, the service speaks TLS only.
    pub tls_cert: Option<std::path::PathBuf>,
    /// TLS private key (PEM).
    pub tls_key: Option<std::path::PathBuf>,
    /// CA certificate (PEM) that an `https://` replay address is verified against.
    pub tls_ca: Option<std::path::PathBuf>,
    /// Allow a non-loopback listen address without TLS and a token.
    pub insecure: bool,
    /// Serve Prometheus metrics at `http://<this>/metrics` (absent: none).
    pub metrics_listen: Option<String>,
    /// Serve only the gRPC health service, plaintext, here (absent: none).
    pub health_listen: Option<String>,
}

/// The longest `shard_timeout_seconds`: a day.
pub const MAX_SHARD_TIMEOUT_SECONDS: f64 = 86_400.0;

/// One address or a list of them.
pub fn one_or_many<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<Vec<String>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum OneOrMany {
        One(String),
        Many(Vec<String>),
    }
    Ok(match OneOrMany::deserialize(deserializer)? {
        OneOrMany::One(address) => vec![address],
        OneOrMany::Many(addresses) => addresses,
    })
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            replay: vec!["http://127.0.0.1:50051".into()],
            shard_timeout_seconds: 30.0,
            listen: "127.0.0.1:50052".into(),
            sampler: SamplerConfig::default(),
            dt_conditioning: true,
            regulariser: RegulariserAt::Bootstrap,
            hidden: vec![256, 256],
            q_lr: 3e-4,
            policy_lr: 3e-4,
            cql_weight: 5.0,
            batch_size: 256,
            updates: 100_000,
            publish_every: 1000,
            action_scale: 2.0,
            checkpoint_dir: None,
            checkpoint_every: 5000,
            resume: false,
            metrics_path: None,
            metrics_every: 500,
            seed: 0,
            parallel_critics: true,
            token_file: None,
            tls_cert: None,
            tls_key: None,
            tls_ca: None,
            insecure: false,
            metrics_listen: None,
            health_listen: None,
        }
    }
}

impl LearnerConfig {
    /// The CQL settings this config trains with, for `obs_dim` observation
    /// features (before the δt feature) and `act_dim` actions.
    pub fn cql_config(&self, obs_dim: usize, act_dim: usize) -> crate::cql::CqlConfig {
        let mut cql =
            crate::cql::CqlConfig::paper(obs_dim + usize::from(self.dt_conditioning), act_dim, self.hidden.clone());
        cql.q_lr = self.q_lr;
        cql.policy_lr = self.policy_lr;
        cql.cql_weight = self.cql_weight;
        cql.regulariser_state = self.regulariser.into();
        cql.seed = self.seed;
        cql.parallel_critics = self.parallel_critics;
        cql
    }

    /// Every problem at once, each naming its field.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        let mut problems = Vec::new();
        if self.replay.is_empty() {
            problems.push("replay: at least one replay address".into());
        }
        let mut seen = std::collections::HashSet::new();
        if let Some(twice) = self.replay.iter().find(|a| !seen.insert(a.as_str())) {
            problems.push(format!("replay: `{twice}` is listed twice"));
        }
        if !(self.shard_timeout_seconds > 0.0 && self.shard_timeout_seconds <= MAX_SHARD_TIMEOUT_SECONDS) {
            problems
                .push(format!("shard_timeout_seconds: must be > 0 and at most {MAX_SHARD_TIMEOUT_SECONDS} (a day)"));
        }
        problems.extend(stride_proto::ops_ports::address_problems(
            self.metrics_listen.as_deref(),
            self.health_listen.as_deref(),
        ));
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            problems.push("tls_cert, tls_key: give both or neither".into());
        }
        if !matches!(self.sampler.mode.as_str(), "one_step" | "adaptive" | "max_n" | "fixed") {
            problems.push(format!("sampler.mode: `{}` is not one_step, adaptive, max_n or fixed", self.sampler.mode));
        }
        if self.sampler.mode == "fixed" && self.sampler.fixed_n == 0 {
            problems.push("sampler.fixed_n: mode fixed needs fixed_n >= 1".into());
        }
        if self.listen.parse::<std::net::SocketAddr>().is_err() {
            problems.push(format!("listen: `{}` is not an ip:port address", self.listen));
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            problems.push("hidden: at least one hidden layer, none of width 0".into());
        }
        for (name, lr) in [("q_lr", self.q_lr), ("policy_lr", self.policy_lr)] {
            if !(lr.is_finite() && lr > 0.0) {
                problems.push(format!("{name}: must be finite and > 0"));
            }
        }
        if self.batch_size == 0 {
            problems.push("batch_size: must be > 0".into());
        }
        if !(self.action_scale.is_finite() && self.action_scale > 0.0) {
            problems.push("action_scale: must be finite and > 0".into());
        }
        if self.checkpoint_every == 0 || self.metrics_every == 0 {
            problems.push("checkpoint_every, metrics_every: must be > 0".into());
        }
        if self.resume && self.checkpoint_dir.is_none() {
            problems.push("resume: needs checkpoint_dir".into());
        }
        if self.publish_every == 0 {
            problems.push("publish_every: must be > 0".into());
        }
        if problems.is_empty() { Ok(()) } else { Err(problems) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_paper_and_validate() {
        let c = LearnerConfig::default();
        c.validate().expect("valid");
        assert_eq!((c.hidden.as_slice(), c.cql_weight, c.batch_size), (&[256, 256][..], 5.0, 256));
        let parsed: LearnerConfig = toml::from_str("updates = 10\n[sampler]\nmode = \"max_n\"\n").expect("parses");
        assert_eq!(parsed.sampler.mode, "max_n");
        assert!(toml::from_str::<LearnerConfig>("update = 10").is_err());
        let one: LearnerConfig = toml::from_str("replay = \"http://a:1\"").expect("one address");
        let two: LearnerConfig = toml::from_str("replay = [\"http://a:1\", \"http://b:1\"]").expect("shards");
        assert_eq!((one.replay.len(), two.replay.len()), (1, 2));
        let twice =
            LearnerConfig { replay: vec!["http://a:1".into(), "http://a:1".into()], ..LearnerConfig::default() };
        assert!(twice.validate().unwrap_err()[0].contains("twice"));
        let bad = LearnerConfig { batch_size: 0, hidden: vec![], ..LearnerConfig::default() };
        assert_eq!(bad.validate().unwrap_err().len(), 2);
    }
}
