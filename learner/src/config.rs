//! Learner configuration: one serde struct, every option one field of the run
//! config, defaults from the paper (pendulum), unknown fields refused.
//!
//! # Layout
//! - [`LearnerConfig`] — the service.
//! - [`SamplerConfig`] — which n-step batches to request.
//! - [`RegulariserAt`] — where the CQL regulariser is evaluated.
//! - [`DiscountScaling`], [`Rounding`] — how γ and a fractional n apply per δt.
//! - [`Objective`] — CQL, or behaviour cloning as a floor.
//! - [`one_or_many`] — `replay = "…"` or `replay = ["…", "…"]` (shards).

use serde::{Deserialize, Serialize};

use crate::cql::RegulariserState;

/// Which batches the learner asks the replay for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SamplerConfig {
    /// `one_step` (naive mixing), `adaptive` (n = N/δt), `max_n`, or `fixed`.
    pub mode: stride_proto::SampleMode,
    /// n for `fixed`.
    pub fixed_n: u32,
    /// Horizon N in seconds (0: the largest δt).
    pub horizon_seconds: f64,
    /// γ per step of the coarsest δt (`per_dt`) or of every δt (`constant`).
    pub gamma: f64,
    /// `per_dt`: γ_δt = γ^(δt / coarsest δt), the same discount per second
    /// (the paper's pendulum); `constant`: γ per step at every δt (the paper's
    /// Meta-World runs, "a constant discount factor of .99").
    pub discount_scaling: DiscountScaling,
    /// With `per_dt`: the δt that `gamma` is per step of (0: the coarsest δt
    /// of the environment in the replay). An online agent trained alone at a
    /// fine δt sets the coarse δt here so its γ per second is the offline
    /// learner's (pendulum: γ 0.99 per 0.02 s is 0.99^¼ per step at 0.005 s).
    pub discount_dt: f64,
    /// How a fractional n = N/δt becomes whole: `bernoulli` (the paper's text)
    /// or `floor` (its public code).
    pub rounding: Rounding,
    /// Only these δts (individual training); empty: all.
    pub dt_filter: Vec<f64>,
    /// Batches in flight on the stream.
    pub prefetch: u32,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            mode: stride_proto::SampleMode::Adaptive,
            fixed_n: 0,
            horizon_seconds: 0.0,
            gamma: 0.99,
            discount_scaling: DiscountScaling::PerDt,
            discount_dt: 0.0,
            rounding: Rounding::Bernoulli,
            dt_filter: Vec::new(),
            prefetch: 8,
        }
    }
}

/// How γ applies to tables of different δt (the replay computes it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum DiscountScaling {
    /// γ_δt = γ^(δt / coarsest δt).
    PerDt,
    /// γ_δt = γ.
    Constant,
}

impl From<DiscountScaling> for stride_proto::pb::DiscountScaling {
    fn from(value: DiscountScaling) -> Self {
        match value {
            DiscountScaling::PerDt => Self::PerDt,
            DiscountScaling::Constant => Self::Constant,
        }
    }
}

/// How a fractional n becomes an integer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Rounding {
    /// ceil(n) with probability frac(n), else floor(n).
    Bernoulli,
    /// floor(n).
    Floor,
}

impl From<Rounding> for stride_proto::pb::Rounding {
    fn from(value: Rounding) -> Self {
        match value {
            Rounding::Bernoulli => Self::Bernoulli,
            Rounding::Floor => Self::Floor,
        }
    }
}

/// The operands of the networks' matrix products during training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PrecisionSetting {
    /// f32 everywhere.
    F32,
    /// bf16 operands with f32 sums (weights, gradients, Adam and losses stay
    /// f32); refused on a CPU without AVX512-BF16.
    Bf16,
    /// bf16 where the CPU has AVX512-BF16 and every hidden layer is at least
    /// 128 wide (narrower networks measured as fast or faster in f32), f32
    /// elsewhere.
    Auto,
}

impl std::str::FromStr for PrecisionSetting {
    type Err = String;

    /// The config's names (`f32`, `bf16`, `auto`), for command lines.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        serde_json::from_value(serde_json::Value::String(s.to_owned()))
            .map_err(|_| format!("unknown precision `{s}`: f32, bf16 or auto"))
    }
}

impl std::fmt::Display for PrecisionSetting {
    /// The config's name (`f32`, `bf16`, `auto`).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
            Self::Auto => "auto",
        })
    }
}

/// The narrowest hidden layer at which `auto` picks bf16. Below it f32 is as
/// fast or faster: 64-64 updates ran at 393 / 289 updates/s in f32 against
/// 265 / 228 in bf16 on two threads (AVX512-BF16 host, one window, 25 Dec 2026,
/// docs/BENCHMARKS.md), while 256-256 gained 1.1–1.25×.
pub const AUTO_BF16_MIN_WIDTH: usize = 128;

impl PrecisionSetting {
    /// The precision this CPU runs for the setting, for networks with these
    /// hidden widths: `auto` is bf16 only where the CPU has AVX512-BF16 and
    /// every hidden layer is at least [`AUTO_BF16_MIN_WIDTH`] wide.
    pub fn resolve(self, hidden: &[usize]) -> stride_policy::gemm::Precision {
        use stride_policy::gemm::Precision;
        let wide = !hidden.is_empty() && hidden.iter().all(|&w| w >= AUTO_BF16_MIN_WIDTH);
        match self {
            Self::F32 => Precision::F32,
            Self::Bf16 => Precision::Bf16,
            Self::Auto if wide && stride_policy::gemm_bf16::available() => Precision::Bf16,
            Self::Auto => Precision::F32,
        }
    }
}

/// What the learner optimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// CQL(H) with SAC's policy and α losses (the paper).
    Cql,
    /// Behaviour cloning: the policy's deterministic action regressed onto the
    /// data action by mean squared error (d3rlpy's `BC`); no critics are
    /// trained. The floor every offline method must clear.
    Bc,
}

/// Where the CQL regulariser is evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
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
    /// `cql` (the paper) or `bc` (behaviour cloning, the floor).
    pub objective: Objective,
    /// Critic learning rate.
    pub q_lr: f32,
    /// Policy learning rate (the paper's text: 3e-5 for every task).
    pub policy_lr: f32,
    /// α (entropy temperature) learning rate; absent: `policy_lr`, as in the
    /// public code.
    pub alpha_lr: Option<f32>,
    /// CQL regulariser weight (0: plain SAC critics, e.g. an online agent).
    pub cql_weight: f32,
    /// Every per-step reward r becomes `reward_scale · r + reward_bias` before
    /// the n-step sum (JaxCQL's `reward_scale` / `reward_bias`); the sum over a
    /// window of w steps gains `reward_bias · Σ_{i<w} γ_δt^i`.
    pub reward_scale: f32,
    /// See `reward_scale`.
    pub reward_bias: f32,
    /// The first this many updates train the policy by behaviour cloning
    /// instead of SAC's loss, as the original CQL code's `bc_steps`: the data
    /// action's likelihood with the entropy term kept,
    /// `mean(α·log π(ã|s) − log π(a|s))`; the critics and α train as usual.
    pub bc_warmup_updates: u64,
    /// Weight of `mean((ã − a)²)`, the squared distance of the policy's
    /// sampled action to the data action, added to the policy loss after the
    /// warm-up: the public code's `mse_loss` (0 there by default, as here).
    pub policy_mse_weight: f32,
    /// Rows per batch.
    pub batch_size: u32,
    /// Updates to run (then the learner keeps serving its last policy until stopped).
    pub updates: u64,
    /// Publish a new policy version every this many updates.
    pub publish_every: u64,
    /// Hold training at each publication until this many evaluators (distinct
    /// actor ids, via `ReportPlayed`) have played the previous version, so that
    /// none skips a version however fast the learner is (behaviour cloning's
    /// updates are ~50× faster than an evaluation). 0: never hold. Experiments
    /// set it to their evaluator count.
    pub hold_for_evaluators: u32,
    /// The longest one hold lasts before training goes on without the missing
    /// reports (an evaluator gone or stuck), with a warning.
    pub hold_timeout_seconds: f64,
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
    /// Operands of the networks' matrix products: `f32`, `bf16` (f32 sums,
    /// weights and optimiser; needs AVX512-BF16) or `auto` (bf16 where the CPU
    /// has it and every hidden layer is at least 128 wide). Products with a dimension under 32 (the input and output
    /// layers) and policy queries stay f32.
    pub precision: PrecisionSetting,
    /// CA certificate (PEM) that an `https://` replay address is verified against.
    pub tls_ca: Option<std::path::PathBuf>,
    /// A file holding the bearer token sent to the replay with every call
    /// (`Info`, `SampleStream`): its read token, or its write token.
    pub replay_token_file: Option<std::path::PathBuf>,
    /// Token (`WatchPolicy`, `GetPolicy`, `Act`), TLS and the metrics and
    /// health ports: the keys every stride service takes.
    #[serde(flatten)]
    pub serving: stride_service::ServingConfig,
}

/// The longest `shard_timeout_seconds` or `hold_timeout_seconds`: a day.
pub const MAX_TIMEOUT_SECONDS: f64 = 86_400.0;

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
            objective: Objective::Cql,
            q_lr: 3e-4,
            policy_lr: 3e-4,
            alpha_lr: None,
            cql_weight: 5.0,
            reward_scale: 1.0,
            reward_bias: 0.0,
            bc_warmup_updates: 0,
            policy_mse_weight: 0.0,
            batch_size: 256,
            updates: 100_000,
            publish_every: 1000,
            hold_for_evaluators: 0,
            hold_timeout_seconds: 600.0,
            action_scale: 2.0,
            checkpoint_dir: None,
            checkpoint_every: 5000,
            resume: false,
            metrics_path: None,
            metrics_every: 500,
            seed: 0,
            parallel_critics: true,
            precision: PrecisionSetting::F32,
            replay_token_file: None,
            tls_ca: None,
            serving: stride_service::ServingConfig::default(),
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
        cql.alpha_lr = self.alpha_lr.unwrap_or(self.policy_lr);
        cql.cql_weight = self.cql_weight;
        cql.bc_only = self.objective == Objective::Bc;
        cql.bc_warmup_updates = self.bc_warmup_updates;
        cql.policy_mse_weight = self.policy_mse_weight;
        cql.regulariser_state = self.regulariser.into();
        cql.seed = self.seed;
        cql.parallel_critics = self.parallel_critics;
        cql.precision = self.precision.resolve(&self.hidden);
        cql
    }

    /// Every problem at once, each naming its field.
    pub fn validate(&self) -> Result<(), Vec<String>> {
        let mut problems = Vec::new();
        if self.precision == PrecisionSetting::Bf16 && !stride_policy::gemm_bf16::available() {
            problems.push("precision: `bf16` needs AVX512-BF16, which this CPU lacks; use `auto` or `f32`".into());
        }
        if self.replay.is_empty() {
            problems.push("replay: at least one replay address".into());
        }
        let mut seen = std::collections::HashSet::new();
        if let Some(twice) = self.replay.iter().find(|a| !seen.insert(a.as_str())) {
            problems.push(format!("replay: `{twice}` is listed twice"));
        }
        if !(self.shard_timeout_seconds > 0.0 && self.shard_timeout_seconds <= MAX_TIMEOUT_SECONDS) {
            problems.push(format!("shard_timeout_seconds: must be > 0 and at most {MAX_TIMEOUT_SECONDS} (a day)"));
        }
        problems.extend(self.serving.problems());
        if self.sampler.mode == stride_proto::SampleMode::Fixed && self.sampler.fixed_n == 0 {
            problems.push("sampler.fixed_n: mode fixed needs fixed_n >= 1".into());
        }
        if self.listen.parse::<std::net::SocketAddr>().is_err() {
            problems.push(format!("listen: `{}` is not an ip:port address", self.listen));
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            problems.push("hidden: at least one hidden layer, none of width 0".into());
        }
        for (name, lr) in
            [("q_lr", self.q_lr), ("policy_lr", self.policy_lr), ("alpha_lr", self.alpha_lr.unwrap_or(self.policy_lr))]
        {
            if !(lr.is_finite() && lr > 0.0) {
                problems.push(format!("{name}: must be finite and > 0"));
            }
        }
        if !(self.cql_weight.is_finite() && self.cql_weight >= 0.0) {
            problems.push("cql_weight: must be finite and >= 0".into());
        }
        if !self.reward_scale.is_finite() || self.reward_scale == 0.0 {
            problems.push("reward_scale: must be finite and not 0 (a scale of 0 erases every reward)".into());
        }
        if !self.reward_bias.is_finite() {
            problems.push("reward_bias: must be finite".into());
        }
        if !(self.sampler.discount_dt.is_finite() && self.sampler.discount_dt >= 0.0) {
            problems
                .push(format!("sampler.discount_dt: {} is not a δt ≥ 0 (0: the coarsest)", self.sampler.discount_dt));
        } else if self.sampler.discount_dt > 0.0 && self.sampler.discount_scaling == DiscountScaling::Constant {
            problems.push("sampler.discount_dt: only applies with discount_scaling = \"per_dt\"".to_owned());
        }
        if !(self.sampler.gamma > 0.0 && self.sampler.gamma <= 1.0) {
            problems.push(format!("sampler.gamma: {} is not in (0, 1]", self.sampler.gamma));
        }
        if !(self.policy_mse_weight.is_finite() && self.policy_mse_weight >= 0.0) {
            problems.push(format!("policy_mse_weight: {} is not a finite weight ≥ 0", self.policy_mse_weight));
        } else if self.objective == Objective::Bc && self.policy_mse_weight > 0.0 {
            problems.push("policy_mse_weight: objective bc has no SAC loss to add it to; leave it 0".into());
        }
        if self.objective == Objective::Bc && self.bc_warmup_updates > 0 {
            problems.push("bc_warmup_updates: objective bc is behaviour cloning throughout; leave it 0".into());
        }
        if self.objective == Objective::Bc && self.sampler.mode != stride_proto::SampleMode::OneStep {
            problems.push(format!(
                "sampler.mode: objective bc uses only (s, a) pairs; `{}` asks for n-step targets it never reads (use one_step)",
                self.sampler.mode
            ));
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
        if !(self.hold_timeout_seconds > 0.0 && self.hold_timeout_seconds <= MAX_TIMEOUT_SECONDS) {
            problems.push(format!("hold_timeout_seconds: must be > 0 and at most {MAX_TIMEOUT_SECONDS} (a day)"));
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
        assert_eq!(parsed.sampler.mode, stride_proto::SampleMode::MaxN);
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

    #[test]
    fn the_papers_settings_parse_and_contradictions_name_their_field() {
        let paper: LearnerConfig = toml::from_str(
            "policy_lr = 3e-5\nreward_scale = 10.0\nreward_bias = -1.0\n[sampler]\ndiscount_scaling = \"constant\"\nrounding = \"floor\"\n",
        )
        .expect("parses");
        paper.validate().expect("valid");
        assert_eq!(paper.sampler.discount_scaling, DiscountScaling::Constant);
        assert_eq!(paper.sampler.rounding, Rounding::Floor);
        assert_eq!(paper.cql_config(3, 1).alpha_lr, 3e-5, "α follows the policy's rate unless set");
        let alpha: LearnerConfig = toml::from_str("alpha_lr = 1e-4").expect("parses");
        assert_eq!(alpha.cql_config(3, 1).alpha_lr, 1e-4);
        assert!(toml::from_str::<LearnerConfig>("[sampler]\ndiscount_scaling = \"per_second\"").is_err());
        let cases: [(LearnerConfig, &str); 9] = [
            (LearnerConfig { hold_timeout_seconds: 0.0, ..LearnerConfig::default() }, "hold_timeout_seconds:"),
            (
                LearnerConfig {
                    sampler: SamplerConfig { discount_dt: -0.01, ..SamplerConfig::default() },
                    ..LearnerConfig::default()
                },
                "sampler.discount_dt:",
            ),
            (
                LearnerConfig {
                    sampler: SamplerConfig {
                        discount_dt: 0.02,
                        discount_scaling: DiscountScaling::Constant,
                        ..SamplerConfig::default()
                    },
                    ..LearnerConfig::default()
                },
                "sampler.discount_dt:",
            ),
            (LearnerConfig { reward_scale: 0.0, ..LearnerConfig::default() }, "reward_scale:"),
            (LearnerConfig { reward_bias: f32::NAN, ..LearnerConfig::default() }, "reward_bias:"),
            (LearnerConfig { alpha_lr: Some(-1.0), ..LearnerConfig::default() }, "alpha_lr:"),
            (LearnerConfig { cql_weight: -1.0, ..LearnerConfig::default() }, "cql_weight:"),
            (LearnerConfig { objective: Objective::Bc, ..LearnerConfig::default() }, "sampler.mode:"),
            (
                LearnerConfig {
                    sampler: SamplerConfig { gamma: 1.5, ..SamplerConfig::default() },
                    ..LearnerConfig::default()
                },
                "sampler.gamma:",
            ),
        ];
        for (config, field) in cases {
            let problems = config.validate().expect_err(field);
            assert!(problems.iter().any(|p| p.starts_with(field)), "{field}: {problems:?}");
        }
        let bc = LearnerConfig {
            objective: Objective::Bc,
            bc_warmup_updates: 10,
            sampler: SamplerConfig { mode: stride_proto::SampleMode::OneStep, ..SamplerConfig::default() },
            ..LearnerConfig::default()
        };
        assert!(bc.validate().unwrap_err().iter().any(|p| p.starts_with("bc_warmup_updates:")));
        let mse: LearnerConfig = toml::from_str("policy_mse_weight = 2.5").expect("parses");
        assert_eq!(mse.cql_config(3, 1).policy_mse_weight, 2.5);
        for weight in [-1.0, f32::NAN] {
            let bad = LearnerConfig { policy_mse_weight: weight, ..LearnerConfig::default() };
            assert!(bad.validate().unwrap_err().iter().any(|p| p.starts_with("policy_mse_weight:")), "{weight}");
        }
        let bc_mse = LearnerConfig { policy_mse_weight: 1.0, bc_warmup_updates: 0, ..bc };
        assert!(bc_mse.validate().unwrap_err().iter().any(|p| p.starts_with("policy_mse_weight:")));
    }

    #[test]
    fn precision_names_are_the_same_in_configs_and_on_the_command_line() {
        use stride_policy::gemm::Precision;
        for (name, setting) in
            [("f32", PrecisionSetting::F32), ("bf16", PrecisionSetting::Bf16), ("auto", PrecisionSetting::Auto)]
        {
            let parsed: LearnerConfig = toml::from_str(&format!("precision = \"{name}\"")).expect("parses");
            assert_eq!((parsed.precision, name.parse::<PrecisionSetting>()), (setting, Ok(setting)));
            assert_eq!(setting.to_string(), name);
        }
        assert!(toml::from_str::<LearnerConfig>("precision = \"fp16\"").is_err());
        assert!("fp16".parse::<PrecisionSetting>().unwrap_err().contains("f32, bf16 or auto"));
        assert_eq!(LearnerConfig::default().cql_config(3, 1).precision, Precision::F32);
        let auto = LearnerConfig { precision: PrecisionSetting::Auto, ..LearnerConfig::default() };
        let bf16_here = stride_policy::gemm_bf16::available();
        assert_eq!(auto.cql_config(3, 1).precision == Precision::Bf16, bf16_here);
        // Narrow networks stay f32 under `auto` (measured faster there); `bf16` is obeyed.
        let narrow = LearnerConfig { hidden: vec![256, 64], ..auto.clone() };
        assert_eq!(narrow.cql_config(3, 1).precision, Precision::F32);
        assert_eq!(PrecisionSetting::Auto.resolve(&[]), Precision::F32);
        assert_eq!(PrecisionSetting::Auto.resolve(&[128, 128]) == Precision::Bf16, bf16_here);
        assert_eq!(PrecisionSetting::Bf16.resolve(&[64, 64]), Precision::Bf16);
        let bf16 = LearnerConfig { precision: PrecisionSetting::Bf16, ..LearnerConfig::default() };
        // Refused, naming the field, exactly where the CPU cannot run it.
        assert_eq!(bf16.validate().is_err_and(|p| p[0].starts_with("precision:")), !bf16_here);
    }
}
