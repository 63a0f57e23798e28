//! The config of a multi-process run: one replay (or several shards), many
//! actors, one run dir.
//!
//! `stride run` without a file uses [`DEFAULT_RUN_CONFIG`] (compiled in from
//! `deploy/configs/default.toml`), so the main job needs no file on disk.
//!
//! # Layout
//! - [`RunConfig`] — replay config, actor configs, run dir.
//! - [`RunConfig::load`] — a file or the embedded default, then validation.
//! - [`RunConfig::resolve`] — paths under the run dir and one service prefix.
//! - [`ShardingConfig`], [`ActorRoute`], [`Transport`] — replay shards, and
//!   which shard each actor publishes to and how.

use std::path::{Path, PathBuf};
use stride_proto::dt::Dt;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use stride_actor::ActorConfig;
use stride_learner::LearnerConfig;
use stride_replay::ReplayConfig;

/// The distinct δts of `actors`, coarsest first.
pub fn distinct_dts(actors: &[ActorConfig]) -> Vec<f64> {
    let mut dts: Vec<f64> = Vec::new();
    for actor in actors {
        if !dts.iter().any(|&d| Dt::new(d) == Dt::new(actor.env.dt)) {
            dts.push(actor.env.dt);
        }
    }
    dts.sort_by(|a, b| b.total_cmp(a));
    dts
}

/// The embedded default run.
pub const DEFAULT_RUN_CONFIG: &str = include_str!("../configs/default.toml");

/// A multi-process run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Logs, per-process configs and data of the run go here.
    #[serde(default = "default_run_dir")]
    pub run_dir: PathBuf,
    /// The replay.
    #[serde(default)]
    pub replay: ReplayConfig,
    /// One actor per entry (typically one per δt).
    #[serde(default)]
    pub actors: Vec<ActorConfig>,
    /// Train on the collected data (absent: collect only). The launcher sets
    /// its replay address, listen address, metrics and checkpoint paths.
    #[serde(default)]
    pub learner: Option<LearnerConfig>,
    /// How the trained policy is compared with the behaviour and random policies.
    #[serde(default)]
    pub evaluation: EvaluationConfig,
    /// Offline mode: MCAP datasets (globs) to train on; no data is collected and
    /// `actors` only describe the δts (and environments) to evaluate.
    #[serde(default)]
    pub dataset: Vec<String>,
    /// Online mode: while the learner trains, one actor per δt follows its latest
    /// policy (with the actor's noise) and publishes to the replay.
    #[serde(default)]
    pub online: bool,
    /// How the online actors act (with `online`).
    #[serde(default)]
    pub online_actor: OnlineActorConfig,
    /// Replay shards and where each actor publishes (default: one replay,
    /// every actor over iceoryx2).
    #[serde(default)]
    pub sharding: ShardingConfig,
}

/// The online actors of `stride run --online`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct OnlineActorConfig {
    /// One step per δt of wall-clock time, as a robot (the default). Off, the
    /// actors step as fast as they can, paced only by the replay's
    /// `rate_limit` (samples per insert): an online agent that makes a
    /// dataset, e.g. SAC with `learner.cql_weight = 0`.
    pub realtime: bool,
}

impl Default for OnlineActorConfig {
    fn default() -> Self {
        Self { realtime: true }
    }
}

/// How an actor reaches its replay shard.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// Co-located: shared memory on the replay's host.
    #[default]
    Iceoryx2,
    /// Remote: gRPC `Insert`, as from another host.
    Insert,
}

/// Where one actor publishes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ActorRoute {
    /// The actor (its `actor_id` in `actors`).
    pub actor_id: u32,
    /// Index of the shard it publishes to.
    pub shard: usize,
    /// How it publishes.
    #[serde(default)]
    pub transport: Transport,
}

/// Replay shards: each its own `stride replay` process with its own tables,
/// recording (`<record dir>/shard-<i>`) and iceoryx2 services; the learner
/// samples all of them (`learner/src/shards.rs`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ShardingConfig {
    /// Number of replay processes.
    pub shards: usize,
    /// Where named actors publish. An actor not listed goes to shard
    /// `actor_id % shards` over iceoryx2.
    pub route: Vec<ActorRoute>,
}

impl Default for ShardingConfig {
    fn default() -> Self {
        Self { shards: 1, route: Vec::new() }
    }
}

impl ShardingConfig {
    /// The shard and transport of `actor_id`.
    pub fn route_of(&self, actor_id: u32) -> (usize, Transport) {
        self.route
            .iter()
            .find(|r| r.actor_id == actor_id)
            .map_or((actor_id as usize % self.shards.max(1), Transport::Iceoryx2), |r| (r.shard, r.transport))
    }
}

/// Evaluation of a run: deterministic episodes of the final policy at every δt
/// next to the behaviour policy's episodes and uniform random ones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluationConfig {
    /// Episodes per δt for the final policy and for the random baseline.
    pub episodes: u64,
}

impl Default for EvaluationConfig {
    fn default() -> Self {
        Self { episodes: 5 }
    }
}

fn default_run_dir() -> PathBuf {
    PathBuf::from("runs/default")
}

impl RunConfig {
    /// Parses `path`, or the embedded default when `None`, and validates it.
    pub fn load(path: Option<&Path>) -> anyhow::Result<Self> {
        Self::load_with(path, &[])
    }

    /// [`Self::load`] with `--set key=value` overrides applied before validation.
    pub fn load_with(path: Option<&Path>, sets: &[String]) -> anyhow::Result<Self> {
        let text = match path {
            Some(p) => std::fs::read_to_string(p).with_context(|| format!("reading run config {}", p.display()))?,
            None => DEFAULT_RUN_CONFIG.to_owned(),
        };
        let name = path.map_or_else(|| "embedded default".to_string(), |p| p.display().to_string());
        let config: RunConfig = crate::overrides::parse_with(&text, sets, &format!("run config {name}"))?;
        config.validate().with_context(|| format!("validating run config {name}"))?;
        Ok(config)
    }

    /// Every problem at once.
    pub fn validate(&self) -> anyhow::Result<()> {
        let mut problems = Vec::new();
        if let Err(p) = self.replay.validate() {
            problems.extend(p.into_iter().map(|p| format!("replay.{p}")));
        }
        if self.actors.is_empty() {
            problems.push("actors: at least one actor is needed".into());
        }
        if let Some(learner) = &self.learner
            && let Err(p) = learner.validate()
        {
            problems.extend(p.into_iter().map(|p| format!("learner.{p}")));
        }
        if self.online && self.learner.is_none() {
            problems.push("online: needs a [learner] section".into());
        }
        if self.online && !self.dataset.is_empty() {
            problems.push("online, dataset: choose one mode".into());
        }
        if self.sharding.shards == 0 {
            problems.push("sharding.shards: at least one replay".into());
        }
        if self.sharding.shards > 1 && !self.dataset.is_empty() {
            problems.push("sharding.shards, dataset: a dataset is served by one replay".into());
        }
        if self.sharding.shards > 1 {
            // Every shard gets the replay section's addresses: a fixed port would be taken twice.
            let fixed_port = |addr: &str| addr.parse::<std::net::SocketAddr>().is_ok_and(|a| a.port() != 0);
            for (field, addr) in [
                ("listen", Some(self.replay.listen.as_str())),
                ("metrics_listen", self.replay.serving.metrics_listen.as_deref()),
                ("health_listen", self.replay.serving.health_listen.as_deref()),
            ] {
                if addr.is_some_and(fixed_port) {
                    problems.push(format!(
                        "replay.{field}: with sharding.shards > 1 every shard would bind it; use port 0"
                    ));
                }
            }
        }
        for (i, route) in self.sharding.route.iter().enumerate() {
            if route.shard >= self.sharding.shards {
                problems.push(format!(
                    "sharding.route[{i}].shard: {} is not below sharding.shards = {}",
                    route.shard, self.sharding.shards
                ));
            }
            if !self.actors.iter().any(|a| a.actor_id == route.actor_id) {
                problems.push(format!("sharding.route[{i}].actor_id: no actor has id {}", route.actor_id));
            }
            if self.sharding.route[..i].iter().any(|r| r.actor_id == route.actor_id) {
                problems.push(format!("sharding.route[{i}].actor_id: {} is routed twice", route.actor_id));
            }
        }
        if self.evaluation.episodes == 0 {
            problems.push("evaluation.episodes: must be > 0".into());
        }
        for (i, actor) in self.actors.iter().enumerate() {
            if let Err(e) = actor.validate() {
                problems.push(format!("actors[{i}]: {e}"));
            }
            if self.actors[..i].iter().any(|a| a.actor_id == actor.actor_id) {
                problems.push(format!("actors[{i}].actor_id: {} is used twice", actor.actor_id));
            }
            if actor.actor_id >= crate::companion_ids::FIRST_COMPANION_ID {
                problems.push(format!(
                    "actors[{i}].actor_id: {} is in the evaluators' and baselines' ids; use one below {}",
                    actor.actor_id,
                    crate::companion_ids::FIRST_COMPANION_ID
                ));
            }
        }
        if !problems.is_empty() {
            bail!("{}", problems.join("; "));
        }
        Ok(())
    }

    /// Makes relative record paths live under the run dir, gives replay and
    /// actors one service prefix unique to this run (so two runs never share
    /// iceoryx2 services), and sets each Python actor's `env.dt` to the
    /// control period its simulator steps ([`stride_actor::python::describe`]),
    /// so that δt conditioning and evaluation use the δt the chunks will carry.
    pub fn resolve(&mut self, run_tag: &str) -> anyhow::Result<()> {
        if let Some(record) = &mut self.replay.record
            && record.dir.is_relative()
        {
            record.dir = self.run_dir.join(&record.dir);
        }
        if !self.dataset.is_empty() {
            // Serve the given dataset; recording it again would only duplicate it.
            self.replay.load = self.dataset.clone();
            self.replay.record = None;
        }
        if self.replay.service_prefix == ReplayConfig::default().service_prefix {
            self.replay.service_prefix = format!("stride/{run_tag}");
        }
        let shard_prefixes: Vec<String> = self.shard_replays().into_iter().map(|r| r.service_prefix).collect();
        for actor in &mut self.actors {
            let shard = self.sharding.route_of(actor.actor_id).0.min(shard_prefixes.len() - 1);
            actor.service_prefix = shard_prefixes[shard].clone();
            // The behaviour policy's returns, for the final comparison.
            actor.metrics_path = Some(self.run_dir.join(format!("behaviour-{}.jsonl", actor.actor_id)));
            resolve_python_dt(actor)?;
        }
        if let Some(learner) = &mut self.learner {
            learner.listen = "127.0.0.1:0".into();
            learner.metrics_path = Some(self.run_dir.join("learner-metrics.jsonl"));
            learner.checkpoint_dir = Some(self.run_dir.join("checkpoints"));
        }
        Ok(())
    }
}

impl RunConfig {
    /// The replay config of every shard: the `replay` section itself with one
    /// shard; with several, each with its own service prefix and record dir.
    pub fn shard_replays(&self) -> Vec<ReplayConfig> {
        if self.sharding.shards <= 1 {
            return vec![self.replay.clone()];
        }
        (0..self.sharding.shards)
            .map(|i| {
                let mut shard = self.replay.clone();
                shard.service_prefix = format!("{}/shard-{i}", self.replay.service_prefix);
                if let Some(record) = &mut shard.record {
                    record.dir = record.dir.join(format!("shard-{i}"));
                }
                shard
            })
            .collect()
    }

    /// `actor` as it is started: publishing over `Insert` to its shard's
    /// address when its route says so (`shard_addrs`: `host:port` per shard).
    pub fn placed(&self, actor: &ActorConfig, shard_addrs: &[String]) -> ActorConfig {
        let mut placed = actor.clone();
        let (shard, transport) = self.sharding.route_of(actor.actor_id);
        // `validate` keeps routes below `shards`; an address list short of it leaves the actor as it is.
        if transport == Transport::Insert
            && let Some(addr) = shard_addrs.get(shard)
        {
            placed.replay = Some(format!("http://{addr}"));
        }
        placed
    }
}

/// A Python actor's `env.dt` from its simulator (Rust actors are left as they are).
pub fn resolve_python_dt(actor: &mut ActorConfig) -> anyhow::Result<()> {
    if let Some(python) = &actor.python {
        let info = stride_actor::python::describe(actor)
            .with_context(|| format!("actor {}: describing {}", actor.actor_id, python.gym_id))?;
        tracing::info!(actor_id = actor.actor_id, env = %info.env_id, dt = info.dt, frame_skip = python.frame_skip, "python actor");
        actor.env.dt = info.dt;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_is_the_paper_pendulum_setup() {
        let config = RunConfig::load(None).expect("default parses and validates");
        let dts: Vec<f64> = config.actors.iter().map(|a| a.env.dt).collect();
        assert_eq!(dts, vec![0.02, 0.01, 0.005]);
        assert!(config.replay.record.is_some());
    }

    #[test]
    fn set_overrides_reach_the_run_config_and_are_validated() {
        let sets = ["learner.policy_lr=3e-5".to_owned(), "learner.sampler.discount_scaling=constant".to_owned()];
        let config = RunConfig::load_with(None, &sets).expect("valid overrides");
        let learner = config.learner.expect("the default trains");
        assert_eq!(
            (learner.policy_lr, learner.sampler.discount_scaling),
            (3e-5, stride_learner::config::DiscountScaling::Constant)
        );
        let err = RunConfig::load_with(None, &["learner.reward_scale=0".to_owned()]).unwrap_err();
        assert!(format!("{err:#}").contains("learner.reward_scale"), "{err:#}");
    }

    #[test]
    fn a_collection_actor_id_among_the_companions_ids_is_refused() {
        let mut config = RunConfig::load(None).expect("default");
        config.actors[1].actor_id = crate::companion_ids::FIRST_COMPANION_ID + 1;
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("actors[1].actor_id: 1001 is in the evaluators'"), "{err}");
    }

    #[test]
    fn resolve_shares_one_prefix_and_roots_paths() {
        let mut config = RunConfig::load(None).expect("default");
        config.resolve("test-1").expect("no Python actors to describe");
        assert!(config.actors.iter().all(|a| a.service_prefix == "stride/test-1"));
        let dir = &config.replay.record.as_ref().expect("recording").dir;
        assert!(dir.starts_with(&config.run_dir));
    }

    #[test]
    fn shards_get_their_own_prefix_and_recording_and_routes_place_actors() {
        let mut config = RunConfig::load(None).expect("default");
        let ids: Vec<u32> = config.actors.iter().map(|a| a.actor_id).collect();
        config.sharding = ShardingConfig {
            shards: 2,
            route: vec![ActorRoute { actor_id: ids[0], shard: 1, transport: Transport::Insert }],
        };
        config.validate().expect("valid sharding");
        config.resolve("test-2").expect("resolves");
        let shards = config.shard_replays();
        assert_eq!(shards.len(), 2);
        assert_eq!(shards[1].service_prefix, "stride/test-2/shard-1");
        assert!(shards[1].record.as_ref().expect("recording").dir.ends_with("shard-1"));
        let addrs = vec!["127.0.0.1:1".to_owned(), "127.0.0.1:2".to_owned()];
        let routed = config.placed(&config.actors[0], &addrs);
        assert_eq!(routed.replay.as_deref(), Some("http://127.0.0.1:2"));
        let hashed = config.placed(&config.actors[1], &addrs);
        assert_eq!(hashed.replay, None);
        assert_eq!(hashed.service_prefix, shards[ids[1] as usize % 2].service_prefix);
        config.sharding.route[0].shard = 2;
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("sharding.route[0].shard"), "{err}");
    }
}
