//! Exploration noise mixed into a base policy's actions.
//!
//! Three mechanisms, each parameterised per *second* of simulated time so that
//! datasets at different control periods δt have the same noise statistics:
//!
//! - **Ornstein–Uhlenbeck** torque noise `dx = −θ x dt + σ dW`, discretised
//!   exactly: `x' = x e^{−θδt} + σ √((1 − e^{−2θδt}) / 2θ) ξ`, ξ ~ N(0, 1). The
//!   stationary std is `σ / √(2θ)` and the autocorrelation after τ seconds is
//!   `e^{−θτ}` whatever δt is (an Euler step `σ √δt ξ` would only approach this
//!   as δt → 0).
//! - **ε-random**: each step, with probability ε, a uniform random action. The
//!   *fraction* of random steps is ε at every δt.
//! - **Random segments**: segments of uniform random actions start as a Poisson
//!   process with `segment_rate_hz` per second (per-step probability
//!   `1 − e^{−rate·δt}`) and last `segment_seconds` (rounded up to whole steps).
//!   A mix of expert stretches and random excursions, like expert-replay data.
//!
//! # Layout
//! - [`NoiseConfig`] — serde settings, all off by default.
//! - [`OrnsteinUhlenbeck`] — the exact discretised process, one state per action dim.
//! - [`ActionNoise`] — the three mechanisms applied to one action; [`ActionOrigin`]
//!   says which one chose it.
//! - [`Noisy`] — wraps any [`BehaviourPolicy`] with an [`ActionNoise`].

use rand::{Rng, RngCore};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::env::EnvSpec;
use crate::episode::{EpisodeLength, TimeLimit};
use crate::error::{ActorError, Result};
use crate::policy::BehaviourPolicy;
use crate::policy::random::sample_uniform;

/// Noise settings; every mechanism is off by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    /// OU mean-reversion rate θ in 1/s (correlation time 1/θ seconds).
    #[serde(default = "default_ou_theta")]
    pub ou_theta: f64,
    /// OU diffusion σ in action units per √s; stationary std is σ/√(2θ). 0 turns OU off.
    #[serde(default)]
    pub ou_sigma: f64,
    /// Probability per step of a uniform random action instead of the policy's (0..=1).
    #[serde(default)]
    pub epsilon: f64,
    /// Random segments started per second of simulated time. 0 turns segments off.
    #[serde(default)]
    pub segment_rate_hz: f64,
    /// Length of one random segment in seconds.
    #[serde(default = "default_segment_seconds")]
    pub segment_seconds: f64,
}

fn default_ou_theta() -> f64 {
    2.0
}
fn default_segment_seconds() -> f64 {
    1.0
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            ou_theta: default_ou_theta(),
            ou_sigma: 0.0,
            epsilon: 0.0,
            segment_rate_hz: 0.0,
            segment_seconds: default_segment_seconds(),
        }
    }
}

impl NoiseConfig {
    /// Whether any mechanism is on.
    pub fn is_active(&self) -> bool {
        self.ou_sigma > 0.0 || self.epsilon > 0.0 || self.segment_rate_hz > 0.0
    }

    /// Every problem with the settings, fields prefixed with `field`.
    pub fn problems(&self, field: &str) -> Vec<String> {
        let mut problems = Vec::new();
        let mut check = |name: &str, value: f64, ok: bool, rule: &str| {
            if !(value.is_finite() && ok) {
                problems.push(format!("{field}.{name}: must be {rule}, got {value}"));
            }
        };
        check("ou_theta", self.ou_theta, self.ou_theta > 0.0, "finite and > 0");
        check("ou_sigma", self.ou_sigma, self.ou_sigma >= 0.0, "finite and >= 0");
        check("epsilon", self.epsilon, (0.0..=1.0).contains(&self.epsilon), "in [0, 1]");
        check("segment_rate_hz", self.segment_rate_hz, self.segment_rate_hz >= 0.0, "finite and >= 0");
        check("segment_seconds", self.segment_seconds, self.segment_seconds > 0.0, "finite and > 0");
        problems
    }
}

/// The OU process, discretised exactly for one control period.
#[derive(Debug, Clone)]
pub struct OrnsteinUhlenbeck {
    decay: f64,
    step_std: f64,
    state: Vec<f64>,
}

impl OrnsteinUhlenbeck {
    /// A process with rate `theta` (1/s) and diffusion `sigma`, stepped every `dt` s.
    pub fn new(theta: f64, sigma: f64, dt: f64, dims: usize) -> Result<Self> {
        if !(theta.is_finite() && theta > 0.0 && sigma.is_finite() && sigma >= 0.0 && dt.is_finite() && dt > 0.0) {
            return Err(ActorError::InvalidConfig {
                problems: vec![format!("OU noise needs theta > 0, sigma >= 0, dt > 0; got {theta}, {sigma}, {dt}")],
            });
        }
        let decay = (-theta * dt).exp();
        // 1 − e^{−2θδt} via exp_m1 keeps precision for small θδt.
        let step_std = sigma * (-(-2.0 * theta * dt).exp_m1() / (2.0 * theta)).sqrt();
        Ok(Self { decay, step_std, state: vec![0.0; dims] })
    }

    /// Advances every dimension by one period.
    pub fn step(&mut self, rng: &mut dyn RngCore) {
        for x in &mut self.state {
            let xi: f64 = rng.sample(StandardNormal);
            *x = *x * self.decay + self.step_std * xi;
        }
    }

    /// Current value per dimension.
    pub fn state(&self) -> &[f64] {
        &self.state
    }

    /// Back to zero (episode start).
    pub fn reset(&mut self) {
        self.state.fill(0.0);
    }
}

/// Which mechanism chose an action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionOrigin {
    /// The base policy, plus OU noise if on.
    Policy,
    /// An ε-random step.
    Epsilon,
    /// A step inside a random segment.
    Segment,
}

/// The noise mechanisms for one actor at one δt.
#[derive(Debug, Clone)]
pub struct ActionNoise {
    ou: Option<OrnsteinUhlenbeck>,
    epsilon: f64,
    segment_start_probability: f64,
    segment_steps: u64,
    segment_steps_left: u64,
}

impl ActionNoise {
    /// Noise per `config` at the control period of `spec`.
    pub fn new(config: &NoiseConfig, spec: &EnvSpec) -> Result<Self> {
        let problems = config.problems("noise");
        if !problems.is_empty() {
            return Err(ActorError::InvalidConfig { problems });
        }
        let ou = (config.ou_sigma > 0.0)
            .then(|| OrnsteinUhlenbeck::new(config.ou_theta, config.ou_sigma, spec.dt, spec.act_dim))
            .transpose()?;
        let segment_steps = TimeLimit::new(EpisodeLength::Seconds(config.segment_seconds), spec.dt)?.max_steps();
        Ok(Self {
            ou,
            epsilon: config.epsilon,
            segment_start_probability: -(-config.segment_rate_hz * spec.dt).exp_m1(),
            segment_steps,
            segment_steps_left: 0,
        })
    }

    /// Replaces or perturbs `action` (the base policy's output) and clamps it into bounds.
    pub fn apply(&mut self, spec: &EnvSpec, rng: &mut dyn RngCore, action: &mut [f32]) -> ActionOrigin {
        // OU advances every step so that its statistics do not depend on the other mechanisms.
        if let Some(ou) = &mut self.ou {
            ou.step(rng);
        }
        if self.segment_steps_left > 0 {
            self.segment_steps_left -= 1;
            sample_uniform(spec, rng, action);
            return ActionOrigin::Segment;
        }
        if self.segment_start_probability > 0.0 && rng.random::<f64>() < self.segment_start_probability {
            self.segment_steps_left = self.segment_steps - 1;
            sample_uniform(spec, rng, action);
            return ActionOrigin::Segment;
        }
        if self.epsilon > 0.0 && rng.random::<f64>() < self.epsilon {
            sample_uniform(spec, rng, action);
            return ActionOrigin::Epsilon;
        }
        if let Some(ou) = &self.ou {
            for (a, x) in action.iter_mut().zip(ou.state()) {
                *a = (f64::from(*a) + x) as f32;
            }
        }
        spec.clamp_action(action);
        ActionOrigin::Policy
    }

    /// Clears the OU state and any running segment (episode start).
    pub fn reset(&mut self) {
        if let Some(ou) = &mut self.ou {
            ou.reset();
        }
        self.segment_steps_left = 0;
    }
}

/// A base policy with [`ActionNoise`] on top.
pub struct Noisy {
    base: Box<dyn BehaviourPolicy>,
    noise: ActionNoise,
    spec: EnvSpec,
}

impl Noisy {
    /// Wraps `base`; `spec` gives the bounds and δt the noise was built for.
    pub fn new(base: Box<dyn BehaviourPolicy>, noise: ActionNoise, spec: EnvSpec) -> Self {
        Self { base, noise, spec }
    }
}

impl BehaviourPolicy for Noisy {
    fn act(&mut self, obs: &[f32], rng: &mut dyn RngCore, action_out: &mut [f32]) -> Result<()> {
        ActorError::check_len("action", self.spec.act_dim, action_out.len())?;
        self.base.act(obs, rng, action_out)?;
        self.noise.apply(&self.spec, rng, action_out);
        Ok(())
    }

    fn reset(&mut self) {
        self.base.reset();
        self.noise.reset();
    }

    fn version(&self) -> Option<u64> {
        self.base.version()
    }

    fn policy_step(&self) -> Option<u64> {
        self.base.policy_step()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn spec(dt: f64) -> EnvSpec {
        EnvSpec::symmetric("pendulum", 3, 1, dt, 2.0)
    }

    /// Sample std and lag-τ autocorrelation of one long OU path (after burn-in).
    fn ou_statistics(theta: f64, sigma: f64, dt: f64, seconds: f64, lag_seconds: f64) -> (f64, f64) {
        let mut ou = OrnsteinUhlenbeck::new(theta, sigma, dt, 1).expect("valid");
        let mut rng = Pcg64Mcg::seed_from_u64(42);
        for _ in 0..(10.0 / (theta * dt)) as usize {
            ou.step(&mut rng);
        }
        let n = (seconds / dt) as usize;
        let lag = (lag_seconds / dt).round() as usize;
        let mut xs = Vec::with_capacity(n);
        for _ in 0..n {
            ou.step(&mut rng);
            xs.push(ou.state()[0]);
        }
        let var = xs.iter().map(|x| x * x).sum::<f64>() / n as f64;
        let cov = xs.iter().zip(&xs[lag..]).map(|(a, b)| a * b).sum::<f64>() / (n - lag) as f64;
        (var.sqrt(), cov / var)
    }

    #[test]
    fn ou_stationary_std_and_correlation_do_not_depend_on_dt() {
        let (theta, sigma) = (2.0_f64, 0.8_f64);
        let expected_std = sigma / (2.0_f64 * theta).sqrt();
        // Relative std of a variance estimate over T seconds is about 1/√(θT) = 1/√4000 ≈ 1.6 %,
        // i.e. ≈ 0.8 % on the std; 4 % is a 5σ bound.
        for dt in [0.02, 0.005] {
            let (std, rho) = ou_statistics(theta, sigma, dt, 2000.0, 0.5);
            assert!((std / expected_std - 1.0).abs() < 0.04, "dt {dt}: std {std} vs {expected_std}");
            let expected_rho = (-theta * 0.5_f64).exp();
            assert!((rho - expected_rho).abs() < 0.04, "dt {dt}: rho {rho} vs {expected_rho}");
        }
    }

    fn origin_fractions(config: &NoiseConfig, dt: f64, seconds: f64) -> (f64, f64) {
        let spec = spec(dt);
        let mut noise = ActionNoise::new(config, &spec).expect("valid");
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let n = (seconds / dt) as usize;
        let (mut eps, mut seg) = (0usize, 0usize);
        for _ in 0..n {
            let mut a = [0.0_f32];
            match noise.apply(&spec, &mut rng, &mut a) {
                ActionOrigin::Epsilon => eps += 1,
                ActionOrigin::Segment => seg += 1,
                ActionOrigin::Policy => assert_eq!(a, [0.0]),
            }
            assert!((-2.0..=2.0).contains(&a[0]));
        }
        (eps as f64 / n as f64, seg as f64 / n as f64)
    }

    #[test]
    fn epsilon_fraction_is_epsilon_at_every_dt() {
        let config = NoiseConfig { epsilon: 0.1, ..NoiseConfig::default() };
        for dt in [0.02, 0.005] {
            let (eps, seg) = origin_fractions(&config, dt, 2000.0);
            assert!((eps - 0.1).abs() < 0.01, "dt {dt}: {eps}");
            assert_eq!(seg, 0.0);
        }
    }

    #[test]
    fn random_segments_cover_the_same_time_fraction_at_every_dt() {
        // Renewal process: a segment of D s after an exponential gap of mean 1/r s,
        // so the time fraction is rD / (1 + rD) = 0.2 / 1.2.
        let config = NoiseConfig { segment_rate_hz: 0.5, segment_seconds: 0.4, ..NoiseConfig::default() };
        for dt in [0.02, 0.005] {
            let (eps, seg) = origin_fractions(&config, dt, 20_000.0);
            assert_eq!(eps, 0.0);
            assert!((seg - 0.2 / 1.2).abs() < 0.01, "dt {dt}: {seg}");
        }
    }

    #[test]
    fn reset_clears_state_and_bad_settings_are_listed() {
        let config = NoiseConfig { ou_sigma: 1.0, segment_rate_hz: 100.0, ..NoiseConfig::default() };
        let spec = spec(0.02);
        let mut noise = ActionNoise::new(&config, &spec).expect("valid");
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let mut a = [0.0_f32];
        noise.apply(&spec, &mut rng, &mut a);
        noise.reset();
        assert_eq!(noise.segment_steps_left, 0);
        assert_eq!(noise.ou.as_ref().map(|ou| ou.state()[0]), Some(0.0));
        let bad = NoiseConfig {
            ou_theta: 0.0,
            ou_sigma: -1.0,
            epsilon: 1.5,
            segment_rate_hz: f64::NAN,
            segment_seconds: 0.0,
        };
        assert_eq!(bad.problems("policy.noise").len(), 5);
        assert!(ActionNoise::new(&bad, &spec).is_err());
    }
}
