//! The spec of an experiment: a dataset per δt, the methods and seeds to
//! compare, one update budget and one evaluation schedule for all.
//!
//! `stride experiment pendulum` uses [`PENDULUM`] (compiled in from
//! `deploy/configs/experiments/pendulum.toml`: online-agent data);
//! `pendulum-scripted` is the scripted data source and `pendulum-paper` the
//! paper's scale for bigger machines; `door-open` (online-agent data, the paper's
//! settings), `door-open-scripted` and `door-open-paper` are the robot task's;
//! `kitchen` (FrankaKitchen's four sub-tasks, scripted data at frame skips 40 and
//! 30) and `kitchen-paper` the paper's third task.
//!
//! # Layout
//! - [`ExperimentSpec`] — everything one experiment needs.
//! - [`DatasetSpec`], [`OnlineAgentSpec`] — recorded behaviour, or one online agent per δt.
//! - [`Method`] — naive mixing, adaptive N-step, max-N, individual training, behaviour cloning.
//! - [`ExperimentSpec::load`] — a built-in name or a file, then validation.

use std::path::{Path, PathBuf};
use stride_proto::dt::Dt;
use stride_proto::experiment_records::TaskScore;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use stride_actor::ActorConfig;
use stride_learner::LearnerConfig;
use stride_replay::ReplayConfig;

/// The embedded default experiment: online-agent data (fits 90 minutes on two cores).
pub const PENDULUM: &str = include_str!("../../configs/experiments/pendulum.toml");
/// Pendulum on noisy scripted data (the second data source).
pub const PENDULUM_SCRIPTED: &str = include_str!("../../configs/experiments/pendulum-scripted.toml");
/// The paper's scale (256-256, 500 k updates, 5 seeds): for bigger machines.
pub const PENDULUM_PAPER: &str = include_str!("../../configs/experiments/pendulum-paper.toml");
/// Meta-World door-open at frame skips 1 / 2 / 5 / 10 through Python actors,
/// the paper's settings and kind of data (an online agent per frame skip),
/// sized for two cores.
pub const DOOR_OPEN: &str = include_str!("../../configs/experiments/door-open.toml");
/// Door-open on noisy scripted data (the second data source).
pub const DOOR_OPEN_SCRIPTED: &str = include_str!("../../configs/experiments/door-open-scripted.toml");
/// Door-open at the paper's scale.
pub const DOOR_OPEN_PAPER: &str = include_str!("../../configs/experiments/door-open-paper.toml");
/// `kitchen`: FrankaKitchen's four sub-tasks at frame skips 40 and 30.
pub const KITCHEN: &str = include_str!("../../configs/experiments/kitchen.toml");
/// `kitchen-paper`: `kitchen` at the paper's scale.
pub const KITCHEN_PAPER: &str = include_str!("../../configs/experiments/kitchen-paper.toml");

/// How one learner trains; every method is δt-conditioned (where the spec's
/// learner is) except individual training, whose learners each see one δt.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// One-step targets on the mixed data.
    Naive,
    /// n = N/δt (the paper's method).
    Adaptive,
    /// n = N / min δt for every δt.
    MaxN,
    /// One learner per δt on that δt's data alone (one-step).
    Individual,
    /// Behaviour cloning on the mixed data: the floor every CQL method must clear.
    Bc,
}

impl Method {
    /// The name used in unit directories and `unit.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Naive => "naive",
            Self::Adaptive => "adaptive",
            Self::MaxN => "max_n",
            Self::Individual => "individual",
            Self::Bc => "bc",
        }
    }

    /// The replay's sample mode for this method.
    pub fn sample_mode(self) -> stride_proto::SampleMode {
        match self {
            Self::Naive | Self::Individual | Self::Bc => stride_proto::SampleMode::OneStep,
            Self::Adaptive => stride_proto::SampleMode::Adaptive,
            Self::MaxN => stride_proto::SampleMode::MaxN,
        }
    }
}

/// The behaviour data: one collection actor (or more) per δt, recorded once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    /// The collection actors (their `episodes` budgets set the dataset size).
    /// With `online`, each plays its `episodes` as the agent's warm-up and
    /// then follows its own agent; they also define each δt's environment
    /// for the evaluators and reference policies.
    pub actors: Vec<ActorConfig>,
    /// The paper's kind of data: per actor (δt), an online agent trained alone
    /// from scratch whose whole replay is the dataset, from random to good
    /// behaviour (the paper's SAC / DAU replay buffers).
    #[serde(default)]
    pub online: Option<OnlineAgentSpec>,
}

/// One online agent per δt (`stride run --online` with one actor, the
/// learner's policy followed as fast as the replay's rate limit allows).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OnlineAgentSpec {
    /// The agent's learner: SAC with `cql_weight = 0`; `updates` sets the
    /// agent's training (and with `samples_per_insert`, its environment steps).
    pub learner: LearnerConfig,
    /// Sampled rows per inserted transition: `batch_size` for one update per
    /// environment step.
    pub samples_per_insert: f64,
    /// Deterministic evaluation episodes per policy version during the run
    /// (they say what success the agent reached; not in the dataset).
    #[serde(default = "default_agent_eval_episodes")]
    pub eval_episodes: u64,
}

fn default_agent_eval_episodes() -> u64 {
    2
}

/// Everything one experiment needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ExperimentSpec {
    /// Experiment directory: dataset, runs, results, figures.
    pub dir: PathBuf,
    /// Methods to compare.
    pub methods: Vec<Method>,
    /// Seeds per method (0, 1, …).
    pub seeds: u64,
    /// Methods with another number of seeds, e.g. `{ max_n = 3, individual = 3 }`
    /// (the paper: 5 for naive and adaptive, 3 for max-N and individual).
    #[serde(default)]
    pub seeds_by_method: std::collections::BTreeMap<Method, u64>,
    /// Updates per learner, the same for every method.
    pub updates: u64,
    /// A policy version, and an evaluation, every this many updates.
    pub eval_every: u64,
    /// Deterministic episodes per δt at each evaluation.
    pub eval_episodes: u64,
    /// Learners trained at once (0: one per core).
    #[serde(default)]
    pub slots: usize,
    /// Episodes per δt of each reference policy (noise-free scripted, random).
    pub reference_episodes: u64,
    /// How evaluation episodes are scored, the paper's metric of the task:
    /// `"max_success"` (door-open), `"normalized_return"` (pendulum) or
    /// `{ sub_tasks = 4 }` (FrankaKitchen: 100 × sub-tasks completed / 4). Absent:
    /// normalized return for the pendulum, max success for every other task.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<TaskScore>,
    /// The behaviour data.
    pub dataset: DatasetSpec,
    /// The replay serving the dataset to every learner.
    #[serde(default)]
    pub replay: ReplayConfig,
    /// The learner settings shared by every method (sampler mode, δt filter,
    /// seed, budget and paths are set per run).
    pub learner: LearnerConfig,
}

impl ExperimentSpec {
    /// A built-in spec (`pendulum`, `pendulum-scripted`, `pendulum-paper`, `door-open`,
    /// `door-open-scripted`, `door-open-paper`, `kitchen`, `kitchen-paper`) or a TOML file.
    pub fn load(name_or_path: &str) -> anyhow::Result<Self> {
        Self::load_with(name_or_path, &[])
    }

    /// A built-in name or a file, with `--set key=value` overrides, validated.
    pub fn load_with(name_or_path: &str, sets: &[String]) -> anyhow::Result<Self> {
        let text = match name_or_path {
            "pendulum" => PENDULUM.to_owned(),
            "pendulum-scripted" => PENDULUM_SCRIPTED.to_owned(),
            "pendulum-paper" => PENDULUM_PAPER.to_owned(),
            "door-open" => DOOR_OPEN.to_owned(),
            "door-open-scripted" => DOOR_OPEN_SCRIPTED.to_owned(),
            "door-open-paper" => DOOR_OPEN_PAPER.to_owned(),
            "kitchen" => KITCHEN.to_owned(),
            "kitchen-paper" => KITCHEN_PAPER.to_owned(),
            path => std::fs::read_to_string(Path::new(path)).with_context(|| {
                format!(
                    "reading experiment spec {path} (built in: pendulum, pendulum-scripted, pendulum-paper, door-open, door-open-scripted, door-open-paper, kitchen, kitchen-paper)"
                )
            })?,
        };
        let spec: Self = crate::overrides::parse_with(&text, sets, &format!("experiment spec {name_or_path}"))?;
        spec.validate().with_context(|| format!("validating experiment spec {name_or_path}"))?;
        Ok(spec)
    }

    /// Sets each Python dataset actor's `env.dt` to the control period its
    /// simulator steps (needs the Python actors' venv), so that `dts()` and
    /// the evaluators use the δt the chunks carry.
    pub fn resolve_python_dts(&mut self) -> anyhow::Result<()> {
        for actor in &mut self.dataset.actors {
            crate::run_config::resolve_python_dt(actor)?;
        }
        Ok(())
    }

    /// Every problem at once, each naming its field.
    pub fn validate(&self) -> anyhow::Result<()> {
        let mut problems = Vec::new();
        if self.methods.is_empty() {
            problems.push("methods: at least one method is needed".to_owned());
        }
        if self.seeds == 0 {
            problems.push("seeds: must be > 0".to_owned());
        }
        for (method, &seeds) in &self.seeds_by_method {
            if seeds == 0 {
                problems.push(format!("seeds_by_method.{}: must be > 0", method.name()));
            }
            if !self.methods.contains(method) {
                problems.push(format!("seeds_by_method.{}: not one of the spec's methods", method.name()));
            }
        }
        if self.updates == 0 {
            problems.push("updates: must be > 0".to_owned());
        }
        if self.eval_every == 0 || self.eval_every > self.updates {
            problems.push("eval_every: must be in 1..=updates".to_owned());
        }
        if self.eval_episodes == 0 {
            problems.push("eval_episodes: must be > 0".to_owned());
        }
        if self.score == Some(TaskScore::SubTasks(0)) {
            problems.push("score.sub_tasks: must be > 0".to_owned());
        }
        if self.dataset.actors.is_empty() {
            problems.push("dataset.actors: at least one actor is needed".to_owned());
        }
        for (i, actor) in self.dataset.actors.iter().enumerate() {
            if let Err(e) = actor.validate() {
                problems.push(format!("dataset.actors[{i}]: {e}"));
            }
            if actor.episodes.is_none() {
                problems.push(format!("dataset.actors[{i}].episodes: a dataset needs an episode budget"));
            }
        }
        if let Err(p) = self.learner.validate() {
            problems.extend(p.into_iter().map(|p| format!("learner.{p}")));
        }
        if let Some(online) = &self.dataset.online {
            if let Err(p) = online.learner.validate() {
                problems.extend(p.into_iter().map(|p| format!("dataset.online.learner.{p}")));
            }
            if !(online.samples_per_insert.is_finite() && online.samples_per_insert > 0.0) {
                problems.push("dataset.online.samples_per_insert: must be finite and > 0".to_owned());
            }
            if online.eval_episodes == 0 {
                problems.push("dataset.online.eval_episodes: must be > 0".to_owned());
            }
        }
        if !problems.is_empty() {
            bail!("{}", problems.join("; "));
        }
        Ok(())
    }

    /// Seeds of `method`.
    pub fn seeds_of(&self, method: Method) -> u64 {
        self.seeds_by_method.get(&method).copied().unwrap_or(self.seeds)
    }

    /// The distinct δts of the dataset, coarsest first.
    pub fn dts(&self) -> Vec<f64> {
        crate::run_config::distinct_dts(&self.dataset.actors)
    }

    /// The (first) dataset actor at `dt`: evaluators and reference policies
    /// play its environment.
    pub fn actor_at(&self, dt: f64) -> Option<&ActorConfig> {
        self.dataset.actors.iter().find(|a| Dt::new(a.env.dt) == Dt::new(dt))
    }

    /// Episode length in seconds of the dataset (and of every evaluation);
    /// `None` when episodes are counted in steps (`env.episode_steps`: the
    /// same steps at every δt, so seconds differ per δt).
    pub fn episode_seconds(&self) -> Option<f64> {
        let env = &self.dataset.actors[0].env;
        match env.episode_length() {
            stride_actor::EpisodeLength::Seconds(seconds) => Some(seconds),
            stride_actor::EpisodeLength::Steps(_) => None,
        }
    }

    /// How evaluation episodes are scored: `score`, else the task's default.
    pub fn score(&self) -> TaskScore {
        self.score.unwrap_or(if self.is_pendulum() { TaskScore::NormalizedReturn } else { TaskScore::MaxSuccess })
    }

    /// The dataset is the built-in Rust pendulum (Q-grid figures apply).
    pub fn is_pendulum(&self) -> bool {
        self.dataset.actors.iter().all(|a| a.python.is_none() && a.env.name == stride_actor::EnvName::Pendulum)
    }

    /// Learners at once: `slots`, or one per core.
    pub fn slots(&self) -> usize {
        if self.slots > 0 { self.slots } else { std::thread::available_parallelism().map_or(1, |n| n.get()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_specs_parse_and_validate() {
        for name in ["pendulum", "pendulum-scripted", "pendulum-paper"] {
            let spec = ExperimentSpec::load(name).expect(name);
            assert_eq!(spec.dts(), vec![0.02, 0.01, 0.005], "{name}");
            assert!(spec.methods.len() >= 4, "{name}");
            assert!(spec.seeds >= 3, "{name}");
        }
        for name in ["pendulum", "pendulum-paper"] {
            let spec = ExperimentSpec::load(name).expect(name);
            let online = spec.dataset.online.as_ref().expect("the paper's kind of data: online agents");
            assert_eq!(online.learner.sampler.discount_dt, 0.02, "{name}: one γ per second for every agent");
            assert_eq!((spec.seeds_of(Method::Naive), spec.seeds_of(Method::Individual)), (5, 3), "{name}");
        }
        let paper = ExperimentSpec::load("pendulum-paper").expect("paper");
        assert_eq!(paper.learner.hidden, vec![256, 256]);
        assert_eq!(paper.updates, 500_000);
        for name in ["door-open", "door-open-scripted", "door-open-paper"] {
            let spec = ExperimentSpec::load(name).expect(name);
            assert_eq!(spec.dataset.actors.len(), 4, "{name}: frame skips 10 / 5 / 2 / 1");
            assert!(!spec.learner.dt_conditioning, "{name}: the paper's door runs are not δt-conditioned");
        }
        let door = ExperimentSpec::load("door-open").expect("door-open");
        // The paper's 3e-5 needs its 800 000 updates (door-open-paper); at the 90-minute
        // budget the public code's pendulum rate (docs/RESULTS.md).
        assert_eq!(door.learner.policy_lr, 3e-4);
        assert_eq!(ExperimentSpec::load("door-open-paper").expect("paper").learner.policy_lr, 3e-5);
        assert_eq!(door.learner.sampler.discount_scaling, stride_learner::config::DiscountScaling::Constant);
        assert_eq!((door.seeds_of(Method::Naive), door.seeds_of(Method::MaxN)), (5, 3), "the paper's seeds");
        assert!(door.dataset.online.is_some(), "the paper's kind of data: online agents");
        assert_eq!(door.dataset.actors[0].env.episode_steps, Some(500));
        for name in ["kitchen", "kitchen-paper"] {
            let kitchen = ExperimentSpec::load(name).expect(name);
            assert_eq!(kitchen.score(), TaskScore::SubTasks(4), "{name}: the paper's kitchen metric");
            let skips: Vec<u32> =
                kitchen.dataset.actors.iter().filter_map(|a| a.python.as_ref().map(|p| p.frame_skip)).collect();
            assert_eq!(skips, vec![40, 30], "{name}: the paper's frame skips");
            assert_eq!(kitchen.learner.policy_lr, 3e-5, "{name}: the paper's policy learning rate");
            assert_eq!((kitchen.seeds_of(Method::Adaptive), kitchen.seeds_of(Method::Individual)), (5, 3));
        }
        assert_eq!(door.score(), TaskScore::MaxSuccess);
        assert_eq!(ExperimentSpec::load("pendulum").expect("pendulum").score(), TaskScore::NormalizedReturn);
    }

    #[test]
    fn problems_name_their_fields() {
        let mut spec = ExperimentSpec::load("pendulum").expect("pendulum");
        spec.seeds = 0;
        spec.eval_every = spec.updates + 1;
        let message = spec.validate().expect_err("invalid").to_string();
        assert!(message.contains("seeds:") && message.contains("eval_every:"), "{message}");
        let err = ExperimentSpec::load_with("kitchen", &["score={ sub_tasks = 0 }".to_owned()]).unwrap_err();
        assert!(format!("{err:#}").contains("score.sub_tasks: must be > 0"), "{err:#}");
    }
}
