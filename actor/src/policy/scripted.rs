//! A scripted expert for the sparse-reward pendulum: energy swing-up, then balance.
//!
//! The torque limit (2 N·m, at most 6 rad/s² of control acceleration against up
//! to 15 rad/s² of gravity) makes a direct lift impossible, so energy is pumped
//! over several swings. With the model `θ̈ = a sin θ + b u` (a = 3g/2l = 15,
//! b = 3/ml² = 3) the energy `E = ½θ̇² + a(cos θ − 1)` is 0 upright at rest and
//! `dE/dt = b u θ̇`, so `u = clip(k (0 − E) sign(θ̇))` drives E to 0. Near the
//! top (`|θ| < 0.5`, `|θ̇| < 3`) a linear controller `u = −(Kp θ + Kd θ̇)` takes
//! over; it needs `b·Kp > a`. Simulated (PAPER_FACTS): 100 % success at δt
//! 0.05–0.005, first entry into the sparse window after ~1.8 s.
//!
//! The policy reads θ from the observation `[cos θ, sin θ, θ̇]` (θ in (−π, π]),
//! so it works on data from any pendulum frequency without knowing δt.
//!
//! # Layout
//! - [`BalanceGains`] — LQR (10.92, 2.88) or PD (10, 2).
//! - [`ScriptedConfig`] — serde settings with the derived defaults.
//! - [`ScriptedSwingUp`] — the [`BehaviourPolicy`].

use rand::RngCore;
use serde::{Deserialize, Serialize};

use crate::env::EnvSpec;
use crate::error::{ActorError, Result};
use crate::policy::BehaviourPolicy;

/// Gravity term `a = 3g / 2l` of the pendulum model.
pub const MODEL_A: f64 = 15.0;
/// Control term `b = 3 / m l²` of the pendulum model.
pub const MODEL_B: f64 = 3.0;

/// Gains of the balance controller `u = −(Kp θ + Kd θ̇)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum BalanceGains {
    /// LQR gains (10.92, 2.88) of the linearised model.
    #[default]
    Lqr,
    /// Hand-tuned PD gains (10, 2).
    Pd,
}

impl BalanceGains {
    /// `(Kp, Kd)`.
    pub fn gains(self) -> (f64, f64) {
        match self {
            BalanceGains::Lqr => (10.92, 2.88),
            BalanceGains::Pd => (10.0, 2.0),
        }
    }
}

/// Settings of the scripted controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ScriptedConfig {
    /// Energy-pumping gain k of the swing-up law.
    #[serde(default = "default_energy_gain")]
    pub energy_gain: f64,
    /// Balance controller gains: `lqr` or `pd`.
    #[serde(default)]
    pub balance: BalanceGains,
    /// Balance when |θ| is below this (rad).
    #[serde(default = "default_balance_theta")]
    pub balance_theta: f64,
    /// Balance when |θ̇| is below this (rad/s).
    #[serde(default = "default_balance_theta_dot")]
    pub balance_theta_dot: f64,
}

fn default_energy_gain() -> f64 {
    1.0
}
fn default_balance_theta() -> f64 {
    0.5
}
fn default_balance_theta_dot() -> f64 {
    3.0
}

impl Default for ScriptedConfig {
    fn default() -> Self {
        Self {
            energy_gain: default_energy_gain(),
            balance: BalanceGains::default(),
            balance_theta: default_balance_theta(),
            balance_theta_dot: default_balance_theta_dot(),
        }
    }
}

impl ScriptedConfig {
    /// Every problem with the settings, fields prefixed with `field`.
    pub fn problems(&self, field: &str) -> Vec<String> {
        let mut problems = Vec::new();
        for (name, value) in [
            ("energy_gain", self.energy_gain),
            ("balance_theta", self.balance_theta),
            ("balance_theta_dot", self.balance_theta_dot),
        ] {
            if !(value.is_finite() && value > 0.0) {
                problems.push(format!("{field}.{name}: must be finite and > 0, got {value}"));
            }
        }
        problems
    }
}

/// Energy swing-up plus linear balance for the Pendulum observation layout.
#[derive(Debug, Clone)]
pub struct ScriptedSwingUp {
    config: ScriptedConfig,
    kp: f64,
    kd: f64,
    low: f64,
    high: f64,
}

impl ScriptedSwingUp {
    /// The controller for a pendulum `spec` (obs `[cos θ, sin θ, θ̇]`, one torque).
    pub fn new(spec: &EnvSpec, config: &ScriptedConfig) -> Result<Self> {
        spec.validate()?;
        let mut problems = config.problems("scripted");
        if spec.obs_dim != 3 || spec.act_dim != 1 {
            problems.push(format!(
                "the scripted policy is for the pendulum (obs_dim 3, act_dim 1); `{}` has {} and {}",
                spec.env_id, spec.obs_dim, spec.act_dim
            ));
        }
        if !problems.is_empty() {
            return Err(ActorError::InvalidConfig { problems });
        }
        let (kp, kd) = config.balance.gains();
        debug_assert!(MODEL_B * kp > MODEL_A, "balance gains cannot hold the pendulum up");
        Ok(Self {
            config: config.clone(),
            kp,
            kd,
            low: f64::from(spec.action_low[0]),
            high: f64::from(spec.action_high[0]),
        })
    }

    /// The torque for angle `theta` in (−π, π] and speed `theta_dot`.
    pub fn torque(&self, theta: f64, theta_dot: f64) -> f64 {
        let u = if theta.abs() < self.config.balance_theta && theta_dot.abs() < self.config.balance_theta_dot {
            -(self.kp * theta + self.kd * theta_dot)
        } else {
            let energy = 0.5 * theta_dot * theta_dot + MODEL_A * (theta.cos() - 1.0);
            // At θ̇ = 0 any direction pumps energy; push positive.
            let direction = if theta_dot < 0.0 { -1.0 } else { 1.0 };
            self.config.energy_gain * (0.0 - energy) * direction
        };
        u.clamp(self.low, self.high)
    }
}

impl BehaviourPolicy for ScriptedSwingUp {
    fn act(&mut self, obs: &[f32], _rng: &mut dyn RngCore, action_out: &mut [f32]) -> Result<()> {
        ActorError::check_len("observation", 3, obs.len())?;
        ActorError::check_len("action", 1, action_out.len())?;
        if obs.iter().any(|x| !x.is_finite()) {
            return Err(ActorError::NonFinite { what: "observation" });
        }
        let theta = f64::from(obs[1]).atan2(f64::from(obs[0]));
        action_out[0] = self.torque(theta, f64::from(obs[2])) as f32;
        Ok(())
    }

    fn reset(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Env;
    use crate::pendulum::{Pendulum, PendulumReward};
    use crate::policy::{NoiseConfig, PolicyConfig, PolicyKind, build_policy};
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    /// (first entry time into the sparse window in s, fraction of the 10 s spent in it).
    fn rollout(policy: &mut dyn BehaviourPolicy, dt: f64, rng: &mut Pcg64Mcg) -> (Option<f64>, f64) {
        let mut env = Pendulum::new(dt, PendulumReward::default()).expect("valid");
        let mut obs = [0.0_f32; 3];
        let mut next = [0.0_f32; 3];
        let mut act = [0.0_f32];
        env.reset(rng, &mut obs).expect("reset");
        policy.reset();
        let steps = (10.0 / dt).round() as usize;
        let (mut first, mut inside) = (None, 0usize);
        for k in 0..steps {
            policy.act(&obs, rng, &mut act).expect("act");
            let result = env.step(&act, &mut next).expect("step");
            if result.reward > 0.0 {
                inside += 1;
                first.get_or_insert(k as f64 * dt);
            }
            obs = next;
        }
        (first, inside as f64 / steps as f64)
    }

    fn policy(noise: NoiseConfig, dt: f64) -> Box<dyn BehaviourPolicy> {
        let spec = Pendulum::new(dt, PendulumReward::default()).expect("valid").spec().clone();
        let config = PolicyConfig { kind: PolicyKind::Scripted, noise, ..PolicyConfig::default() };
        build_policy(&config, &spec, None).expect("built")
    }

    // Seen over 200 starts per dt: first entry after at most 3.8 s, at least 62 %
    // (mean 82 %) of the 10 s inside the sparse window, as PAPER_FACTS reports.
    #[test]
    fn noiseless_controller_swings_up_and_balances_at_every_dt() {
        for dt in [0.02, 0.01, 0.005] {
            let mut rng = Pcg64Mcg::seed_from_u64(11);
            let mut p = policy(NoiseConfig::default(), dt);
            for start in 0..40 {
                let (first, fraction) = rollout(p.as_mut(), dt, &mut rng);
                let first = first.unwrap_or_else(|| panic!("dt {dt} start {start}: never upright"));
                assert!(first < 5.0, "dt {dt} start {start}: first entry at {first} s");
                assert!(fraction > 0.5, "dt {dt} start {start}: only {fraction} of the time upright");
            }
        }
    }

    #[test]
    fn noisy_controller_still_reaches_the_window_mostly() {
        let noise = NoiseConfig { ou_sigma: 1.0, epsilon: 0.1, ..NoiseConfig::default() };
        for dt in [0.02, 0.005] {
            let mut rng = Pcg64Mcg::seed_from_u64(12);
            let mut p = policy(noise.clone(), dt);
            let runs: Vec<_> = (0..40).map(|_| rollout(p.as_mut(), dt, &mut rng)).collect();
            let reached = runs.iter().filter(|(first, _)| first.is_some()).count();
            let mean_fraction = runs.iter().map(|(_, f)| f).sum::<f64>() / 40.0;
            // Seen over 200 starts: all reach it, ~67 % of the time upright (82 % without noise).
            assert!(reached >= 32, "dt {dt}: only {reached}/40 episodes reached the window");
            assert!(mean_fraction > 0.5, "dt {dt}: upright {mean_fraction} of the time");
        }
    }

    #[test]
    fn torque_law_matches_the_formulas() {
        let spec = Pendulum::new(0.02, PendulumReward::default()).expect("valid").spec().clone();
        let p = ScriptedSwingUp::new(&spec, &ScriptedConfig::default()).expect("valid");
        // Balance region: −(10.92 · 0.1 + 2.88 · −0.2) = −0.516.
        assert!((p.torque(0.1, -0.2) + 0.516).abs() < 1e-12);
        // Hanging at rest: E = −30, push +2 (saturated) at θ̇ = 0.
        assert_eq!(p.torque(std::f64::consts::PI, 0.0), 2.0);
        assert_eq!(p.torque(3.0, -0.5), -2.0);
        // Too much energy near the top but fast: brake against the motion.
        // E = ½·36 + 15(cos 0.6 − 1) ≈ 15.38 → u = −15.38 · sign(6) → −2.
        assert_eq!(p.torque(0.6, 6.0), -2.0);
        // Small energy deficit: unsaturated. θ = 1, θ̇ = 5.4: E = 14.58 + 15(cos 1 − 1) ≈ 7.68 → −2;
        // θ = 1, θ̇ = 4: E = 8 − 6.895 = 1.105 → u ≈ −1.105.
        let e = 8.0 + MODEL_A * (1.0_f64.cos() - 1.0);
        assert!((p.torque(1.0, 4.0) + e).abs() < 1e-12);
    }

    #[test]
    fn non_pendulum_specs_and_bad_obs_are_errors() {
        let spec = EnvSpec::symmetric("box", 2, 1, 0.1, 1.0);
        assert!(ScriptedSwingUp::new(&spec, &ScriptedConfig::default()).is_err());
        let mut p = policy(NoiseConfig::default(), 0.02);
        let mut rng = Pcg64Mcg::seed_from_u64(0);
        assert!(p.act(&[f32::NAN, 0.0, 0.0], &mut rng, &mut [0.0]).is_err());
        assert!(p.act(&[1.0, 0.0], &mut rng, &mut [0.0]).is_err());
    }
}
