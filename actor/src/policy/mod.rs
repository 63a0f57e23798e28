//! Behaviour policies: what an actor does in its environment.
//!
//! A behaviour policy maps an observation to an action within the env's bounds.
//! Offline RL needs data with both competence and diversity, so policies are
//! composed: a base policy (scripted expert, uniform random, or the learner's
//! latest version) optionally wrapped in [`Noisy`], which adds Ornstein–Uhlenbeck
//! torque noise, ε-random steps and random segments.
//!
//! # Layout
//! - [`BehaviourPolicy`] — the trait the actor loop calls.
//! - [`PolicyKind`], [`PolicyConfig`] — the serde config and [`build_policy`].
//! - [`scripted`] — energy swing-up plus LQR/PD balance for the pendulum.
//! - [`random`] — uniform actions in the bounds.
//! - [`noise`] — OU noise, ε-random and random segments, and the [`Noisy`] wrapper.
//! - [`learned`] — the learner's policy: [`PolicyWatch`] follows its
//!   `WatchPolicy` stream and is the [`PolicySource`] of [`LearnedPolicy`]s;
//!   [`PolicyFile`] is one fixed policy read from a safetensors file.

pub mod learned;
pub mod noise;
pub mod random;
pub mod scripted;

use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::env::EnvSpec;
use crate::error::{ActorError, Result};

pub use learned::{LearnedPolicy, PolicyFile, PolicySource, PolicyWatch};
pub use noise::{ActionNoise, ActionOrigin, NoiseConfig, Noisy, OrnsteinUhlenbeck};
pub use random::UniformRandom;
pub use scripted::{BalanceGains, ScriptedConfig, ScriptedSwingUp};

/// Chooses actions; called once per control step.
pub trait BehaviourPolicy: Send {
    /// Writes the action for `obs` into `action_out` (within the env's bounds).
    fn act(&mut self, obs: &[f32], rng: &mut dyn RngCore, action_out: &mut [f32]) -> Result<()>;

    /// Called at the start of every episode (clears noise state and the like).
    fn reset(&mut self);

    /// The learner's policy version acting, for learned policies.
    fn version(&self) -> Option<u64> {
        None
    }

    /// The learner's update step at which the acting version was published.
    fn policy_step(&self) -> Option<u64> {
        None
    }
}

/// Which base policy an actor runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// The scripted swing-up and balance controller (pendulum only).
    #[default]
    Scripted,
    /// Uniform random actions.
    Random,
    /// The learner's current policy; needs a [`PolicySource`].
    Learned,
}

/// Behaviour policy settings.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    /// Base policy: `scripted`, `random` or `learned` (the learner's latest version).
    #[serde(default)]
    pub kind: PolicyKind,
    /// PolicyService address for `learned`, e.g. `http://127.0.0.1:50052`.
    #[serde(default)]
    pub learner: Option<String>,
    /// `learned` from a file instead of a learner: a policy in stride's
    /// safetensors format (what `GetPolicy` returns and checkpoints hold, or a
    /// peer's policy converted to it), fixed for the whole run.
    #[serde(default)]
    pub weights: Option<std::path::PathBuf>,
    /// `learned` only: act with `tanh(mean)` (evaluation) instead of sampling.
    #[serde(default)]
    pub deterministic: bool,
    /// `learned` only: play this many episodes per policy version, then wait
    /// for the next version (evaluators); absent: play continuously.
    #[serde(default)]
    pub episodes_per_version: Option<u64>,
    /// Gains of the scripted controller (used when `kind = "scripted"`).
    #[serde(default)]
    pub scripted: ScriptedConfig,
    /// Noise mixed into the base policy's actions (off by default).
    #[serde(default)]
    pub noise: NoiseConfig,
}

impl PolicyConfig {
    /// Every problem with the settings, fields prefixed with `field`.
    ///
    /// `learned` needs the learner's address: acting randomly instead would
    /// silently produce the wrong dataset.
    pub fn problems(&self, field: &str) -> Vec<String> {
        let mut problems = Vec::new();
        let has_learner = self.learner.as_deref().is_some_and(|l| !l.is_empty());
        if self.kind == PolicyKind::Learned && !has_learner && self.weights.is_none() {
            problems.push(format!(
                "{field}.learner: `kind = \"learned\"` needs a learner: set `learner` to its PolicyService \
                 address, e.g. learner = \"http://127.0.0.1:50052\", or `weights` to a policy file"
            ));
        }
        if has_learner && self.weights.is_some() {
            problems.push(format!("{field}.weights: a policy comes from a learner or from a file, not both"));
        }
        if self.weights.is_some() && self.kind != PolicyKind::Learned {
            problems.push(format!("{field}.weights: only `kind = \"learned\"` acts with weights"));
        }
        problems.extend(self.scripted.problems(&format!("{field}.scripted")));
        problems.extend(self.noise.problems(&format!("{field}.noise")));
        problems
    }
}

/// Builds the configured policy for `spec`; `learned` takes it from `source`.
pub fn build_policy(
    config: &PolicyConfig,
    spec: &EnvSpec,
    source: Option<&mut dyn PolicySource>,
) -> Result<Box<dyn BehaviourPolicy>> {
    let base: Box<dyn BehaviourPolicy> = match config.kind {
        PolicyKind::Scripted => Box::new(ScriptedSwingUp::new(spec, &config.scripted)?),
        PolicyKind::Random => Box::new(UniformRandom::new(spec)?),
        PolicyKind::Learned => match source {
            Some(source) => source.policy(spec)?,
            None => return Err(ActorError::NeedsLearner),
        },
    };
    if !config.noise.is_active() {
        return Ok(base);
    }
    Ok(Box::new(Noisy::new(base, ActionNoise::new(&config.noise, spec)?, spec.clone())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Env;
    use crate::pendulum::{Pendulum, PendulumReward};
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn spec() -> EnvSpec {
        Pendulum::new(0.02, PendulumReward::default()).expect("valid").spec().clone()
    }

    #[test]
    fn learned_without_source_is_a_clear_error() {
        let config = PolicyConfig { kind: PolicyKind::Learned, ..PolicyConfig::default() };
        assert!(matches!(build_policy(&config, &spec(), None), Err(ActorError::NeedsLearner)));
        let problems = config.problems("policy");
        assert!(problems.iter().any(|p| p.contains("needs a learner")), "{problems:?}");
    }

    struct ZeroSource;
    struct Zero;
    impl BehaviourPolicy for Zero {
        fn act(&mut self, _obs: &[f32], _rng: &mut dyn RngCore, out: &mut [f32]) -> Result<()> {
            out.fill(0.0);
            Ok(())
        }
        fn reset(&mut self) {}
    }
    impl PolicySource for ZeroSource {
        fn policy(&mut self, _spec: &EnvSpec) -> Result<Box<dyn BehaviourPolicy>> {
            Ok(Box::new(Zero))
        }
    }

    #[test]
    fn learned_with_source_uses_it() {
        let config = PolicyConfig { kind: PolicyKind::Learned, ..PolicyConfig::default() };
        let mut source = ZeroSource;
        let mut policy = build_policy(&config, &spec(), Some(&mut source)).expect("built");
        let mut out = [1.0_f32];
        policy.act(&[1.0, 0.0, 0.0], &mut Pcg64Mcg::seed_from_u64(0), &mut out).expect("act");
        assert_eq!(out, [0.0]);
    }

    #[test]
    fn every_kind_builds_and_stays_in_bounds() {
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        for kind in [PolicyKind::Scripted, PolicyKind::Random] {
            let noise = NoiseConfig { ou_sigma: 3.0, epsilon: 0.2, ..NoiseConfig::default() };
            let config = PolicyConfig { kind, noise, ..PolicyConfig::default() };
            assert!(config.problems("policy").is_empty());
            let mut policy = build_policy(&config, &spec(), None).expect("built");
            policy.reset();
            let mut out = [0.0_f32];
            for i in 0..1000 {
                let th = f64::from(i) * 0.01;
                let obs = [th.cos() as f32, th.sin() as f32, 1.0];
                policy.act(&obs, &mut rng, &mut out).expect("act");
                assert!((-2.0..=2.0).contains(&out[0]), "{kind:?} gave {}", out[0]);
            }
        }
    }
}
