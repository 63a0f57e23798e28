//! Gym's `Pendulum-v1`, at any control period, with the paper's sparse reward.
//!
//! The dynamics are Gym's exactly (g = 10, m = l = 1, max speed 8, max torque 2,
//! semi-implicit Euler, θ unwrapped, θ = 0 upright), simulated in f64 so that
//! results match Gym's NumPy run to the last bits; only observations and rewards
//! are narrowed to f32. The paper changes the frequency by setting `dt` on the
//! unwrapped env, so `dt` is a parameter here.
//!
//! Rewards are evaluated on the *pre-step* state (θ, θ̇ before the update) for
//! both kinds. That is what Gym does for its dense reward; using the same state
//! for the sparse reward keeps the two comparable and makes the reward of a
//! step depend only on the state it was taken from and its action.
//!
//! # Layout
//! - [`PendulumReward`] — sparse (default, `scale · δt` inside the upright
//!   window) or dense (Gym's cost, optionally scaled by δt); serde config.
//! - [`Pendulum`] — the [`Env`] implementation.
//! - [`normalize_angle`] — Gym's `angle_normalize` with floor modulo.
//! - Tests compare against values from gymnasium (see
//!   `actor/tests/reference/pendulum_reference.py`).

use std::f64::consts::PI;

use rand::{Rng, RngCore};
use serde::{Deserialize, Serialize};

use crate::env::{Env, EnvSpec, StepResult};
use crate::error::{ActorError, Result};

/// Name written into chunk headers.
pub const PENDULUM_ENV_ID: &str = "pendulum";
/// Gravity, m/s².
pub const GRAVITY: f64 = 10.0;
/// Pole mass, kg.
pub const MASS: f64 = 1.0;
/// Pole length, m.
pub const LENGTH: f64 = 1.0;
/// Angular speed limit, rad/s.
pub const MAX_SPEED: f64 = 8.0;
/// Torque limit, N·m.
pub const MAX_TORQUE: f64 = 2.0;

/// Reward of a pendulum step, evaluated on the pre-step state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PendulumReward {
    /// `scale · δt` while upright and slow, else 0 (the paper's data, reconstructed).
    Sparse {
        /// Reward per second inside the window.
        #[serde(default = "default_sparse_scale")]
        scale: f64,
        /// Half-width of the angle window around upright, rad.
        #[serde(default = "default_theta_window")]
        theta_window: f64,
        /// Half-width of the angular-speed window, rad/s.
        #[serde(default = "default_theta_dot_window")]
        theta_dot_window: f64,
    },
    /// Gym's `−(norm(θ)² + 0.1 θ̇² + 0.001 u²)`.
    Dense {
        /// Multiply by δt so that returns per second do not depend on δt (as DAU does).
        #[serde(default)]
        scale_by_dt: bool,
    },
}

fn default_sparse_scale() -> f64 {
    100.0
}
fn default_theta_window() -> f64 {
    0.1
}
fn default_theta_dot_window() -> f64 {
    0.5
}

impl Default for PendulumReward {
    fn default() -> Self {
        PendulumReward::Sparse {
            scale: default_sparse_scale(),
            theta_window: default_theta_window(),
            theta_dot_window: default_theta_dot_window(),
        }
    }
}

impl PendulumReward {
    /// Problems with the parameters, one line each, prefixed with `field`.
    pub fn problems(&self, field: &str) -> Vec<String> {
        let mut problems = Vec::new();
        if let PendulumReward::Sparse { scale, theta_window, theta_dot_window } = self {
            for (name, value) in
                [("scale", scale), ("theta_window", theta_window), ("theta_dot_window", theta_dot_window)]
            {
                if !(value.is_finite() && *value > 0.0) {
                    problems.push(format!("{field}.{name}: must be finite and > 0, got {value}"));
                }
            }
        }
        problems
    }

    /// Reward for taking torque `u` (already clipped) from state (θ, θ̇) with period `dt`.
    pub fn evaluate(&self, theta: f64, theta_dot: f64, u: f64, dt: f64) -> f64 {
        match *self {
            PendulumReward::Sparse { scale, theta_window, theta_dot_window } => {
                let upright = normalize_angle(theta).abs() < theta_window && theta_dot.abs() < theta_dot_window;
                if upright { scale * dt } else { 0.0 }
            }
            PendulumReward::Dense { scale_by_dt } => {
                let th = normalize_angle(theta);
                let reward = -(th * th + 0.1 * theta_dot * theta_dot + 0.001 * u * u);
                if scale_by_dt { reward * dt } else { reward }
            }
        }
    }
}

/// Gym's `angle_normalize`: `((x + π) mod 2π) − π` with floor modulo, in [−π, π).
pub fn normalize_angle(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

/// The Pendulum-v1 environment at control period `dt`.
#[derive(Debug, Clone)]
pub struct Pendulum {
    spec: EnvSpec,
    reward: PendulumReward,
    theta: f64,
    theta_dot: f64,
}

impl Pendulum {
    /// A pendulum hanging down at rest until the first [`Env::reset`].
    pub fn new(dt: f64, reward: PendulumReward) -> Result<Self> {
        let spec = EnvSpec::symmetric(PENDULUM_ENV_ID, 3, 1, dt, MAX_TORQUE as f32);
        let mut problems = reward.problems("reward");
        if let Err(ActorError::InvalidConfig { problems: spec_problems }) = spec.validate() {
            problems.extend(spec_problems);
        }
        if !problems.is_empty() {
            return Err(ActorError::InvalidConfig { problems });
        }
        Ok(Self { spec, reward, theta: PI, theta_dot: 0.0 })
    }

    /// The state (θ unwrapped, θ̇).
    pub fn state(&self) -> (f64, f64) {
        (self.theta, self.theta_dot)
    }

    /// Sets the state, like assigning `env.state` in Gym.
    pub fn set_state(&mut self, theta: f64, theta_dot: f64) {
        self.theta = theta;
        self.theta_dot = theta_dot;
    }

    /// Advances the state by one period with torque `u`; returns the reward (f64).
    pub fn step_f64(&mut self, u: f64) -> f64 {
        let dt = self.spec.dt;
        let u = u.clamp(-MAX_TORQUE, MAX_TORQUE);
        let reward = self.reward.evaluate(self.theta, self.theta_dot, u, dt);
        let accel = 3.0 * GRAVITY / (2.0 * LENGTH) * self.theta.sin() + 3.0 / (MASS * LENGTH * LENGTH) * u;
        self.theta_dot = (self.theta_dot + accel * dt).clamp(-MAX_SPEED, MAX_SPEED);
        self.theta += self.theta_dot * dt;
        reward
    }

    fn write_obs(&self, obs_out: &mut [f32]) -> Result<()> {
        ActorError::check_len("observation", 3, obs_out.len())?;
        obs_out[0] = self.theta.cos() as f32;
        obs_out[1] = self.theta.sin() as f32;
        obs_out[2] = self.theta_dot as f32;
        Ok(())
    }
}

impl Env for Pendulum {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut dyn RngCore, obs_out: &mut [f32]) -> Result<()> {
        ActorError::check_len("observation", 3, obs_out.len())?;
        self.theta = PI * (2.0 * rng.random::<f64>() - 1.0);
        self.theta_dot = 2.0 * rng.random::<f64>() - 1.0;
        self.write_obs(obs_out)
    }

    fn step(&mut self, action: &[f32], obs_out: &mut [f32]) -> Result<StepResult> {
        ActorError::check_len("action", 1, action.len())?;
        ActorError::check_len("observation", 3, obs_out.len())?;
        let u = f64::from(action[0]);
        if !u.is_finite() {
            return Err(ActorError::NonFinite { what: "action" });
        }
        let reward = self.step_f64(u);
        self.write_obs(obs_out)?;
        Ok(StepResult { reward: reward as f32, terminal: false })
    }

    fn provenance(&self, max_episode_steps: u64) -> stride_proto::episode_record::EnvProvenance {
        stride_proto::episode_record::EnvProvenance {
            env_id: self.spec.env_id.clone(),
            simulator: "stride".into(),
            name: PENDULUM_ENV_ID.into(),
            packages: Default::default(),
            // The reward is part of the dynamics a re-simulation needs.
            kwargs: serde_json::to_value(&self.reward).ok().map(|reward| serde_json::json!({ "reward": reward })),
            dt: self.spec.dt,
            frame_skip: None,
            sim_timestep: None,
            max_episode_steps,
            action_low: self.spec.action_low.clone(),
            action_high: self.spec.action_high.clone(),
        }
    }

    fn reset_state(&self) -> Option<Vec<f64>> {
        Some(vec![self.theta, self.theta_dot])
    }

    fn restore(&mut self, state: &[f64], obs_out: &mut [f32]) -> Result<()> {
        let &[theta, theta_dot] = state else {
            return Err(ActorError::InvalidConfig {
                problems: vec![format!(
                    "episode.reset_state: the pendulum's state is [θ, θ̇], got {} values",
                    state.len()
                )],
            });
        };
        if !(theta.is_finite() && theta_dot.is_finite()) {
            return Err(ActorError::NonFinite { what: "reset_state" });
        }
        self.set_state(theta, theta_dot);
        self.write_obs(obs_out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    // Generated by actor/tests/reference/pendulum_reference.py with
    // gymnasium 1.4.0, numpy 2.4.6, CPython 3.11.7 (`gymnasium.make("Pendulum-v1").unwrapped`,
    // `env.dt = dt`, `env.state = [theta, theta_dot]`, `env.step([u])`).
    // Rows: dt, theta, theta_dot, u, next_theta, next_theta_dot, gym (dense) reward.
    // Pasted as printed (Python's repr of math.pi included), hence the allow.
    #[allow(clippy::approx_constant)]
    const STEP_CASES: [[f64; 7]; 10] = [
        [0.05, 0.0, 0.0, 0.0, 0.0, 0.0, -0.0],
        [0.05, 3.141592653589793, 0.0, 1.0, 3.149092653589793, 0.1500000000000001, -9.870604401089357],
        [0.05, 0.3, -0.7, 5.0, 0.2910820077498002, -0.17835984500399527, -0.1429999999999999],
        [0.02, -2.0, 1.5, -3.0, -1.9778557845609541, 1.1072107719522954, -4.228999999999999],
        [0.02, 1.2, 7.9, 2.0, 1.3599999999999999, 8.0, -7.6850000000000005],
        [0.01, -1.2, -7.95, -2.0, -1.28, -8.0, -7.7642500000000005],
        [0.01, 7.0, 0.4, 0.5, 7.005135479898078, 0.5135479898078184, -0.5300733038432242],
        [0.005, -4.0, -0.2, -0.25, -4.00073494906426, -0.1469898128519054, -5.216997646920741],
        [0.005, 0.05, 0.3, 0.0, 0.051518742188476505, 0.30374843769530085, -0.011499999999999982],
        [0.02, 9.42477796076938, 2.0, 1.0, 9.46597796076938, 2.06, -10.270604401089358],
    ];
    // 200 steps at dt = 0.01 from (2.5, -0.3) with u_k = 2.5 sin(0.05 k):
    // final theta, theta_dot, summed dense reward (same script and versions).
    const ROLLOUT: [f64; 3] = [3.2002359501515287, 5.729819037412719, -1388.1732967126748];

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * (1.0 + b.abs())
    }

    #[test]
    fn single_steps_match_gymnasium() {
        for row in STEP_CASES {
            let [dt, th, thdot, u, next_th, next_thdot, gym_reward] = row;
            let mut env = Pendulum::new(dt, PendulumReward::Dense { scale_by_dt: false }).expect("valid");
            env.set_state(th, thdot);
            let reward = env.step_f64(u);
            let (got_th, got_thdot) = env.state();
            assert!(close(got_th, next_th), "theta {got_th} vs {next_th} for {row:?}");
            assert!(close(got_thdot, next_thdot), "theta_dot {got_thdot} vs {next_thdot} for {row:?}");
            assert!(close(reward, gym_reward), "reward {reward} vs {gym_reward} for {row:?}");
        }
    }

    #[test]
    fn rollout_matches_gymnasium() {
        let mut env = Pendulum::new(0.01, PendulumReward::Dense { scale_by_dt: false }).expect("valid");
        env.set_state(2.5, -0.3);
        let mut total = 0.0;
        for k in 0..200 {
            total += env.step_f64(2.5 * (0.05 * f64::from(k)).sin());
        }
        let (th, thdot) = env.state();
        assert!(close(th, ROLLOUT[0]) && close(thdot, ROLLOUT[1]), "{th} {thdot}");
        assert!(close(total, ROLLOUT[2]), "{total}");
    }

    #[test]
    fn sparse_reward_uses_the_pre_step_state() {
        let mut env = Pendulum::new(0.005, PendulumReward::default()).expect("valid");
        // Inside the window before the step (row 9 of STEP_CASES): 100 · 0.005.
        env.set_state(0.05, 0.3);
        assert!(close(env.step_f64(0.0), 0.5));
        // Unwrapped angle 2π + 0.05 is upright too.
        env.set_state(2.0 * PI + 0.05, -0.3);
        assert!(close(env.step_f64(0.0), 0.5));
        // Too fast.
        env.set_state(0.0, 0.6);
        assert_eq!(env.step_f64(0.0), 0.0);
        // Outside the angle window before the step, even if the step moves it inside.
        env.set_state(0.1005, -0.4);
        assert_eq!(env.step_f64(-2.0), 0.0);
    }

    #[test]
    fn dense_reward_can_scale_by_dt() {
        let mut env = Pendulum::new(0.02, PendulumReward::Dense { scale_by_dt: true }).expect("valid");
        env.set_state(-2.0, 1.5);
        assert!(close(env.step_f64(-3.0), -4.228999999999999 * 0.02));
    }

    #[test]
    fn observation_and_reset_follow_gym() {
        let mut env = Pendulum::new(0.02, PendulumReward::default()).expect("valid");
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let mut obs = [0.0_f32; 3];
        for _ in 0..200 {
            env.reset(&mut rng, &mut obs).expect("reset");
            let (th, thdot) = env.state();
            assert!((-PI..PI).contains(&th) && (-1.0..1.0).contains(&thdot));
            assert_eq!(obs, [th.cos() as f32, th.sin() as f32, thdot as f32]);
        }
        let result = env.step(&[1.0], &mut obs).expect("step");
        assert!(!result.terminal, "pendulum never terminates");
    }

    #[test]
    fn bad_inputs_are_errors_not_panics() {
        let mut env = Pendulum::new(0.02, PendulumReward::default()).expect("valid");
        let mut obs = [0.0_f32; 3];
        assert!(matches!(env.step(&[1.0, 2.0], &mut obs), Err(ActorError::Dimension { what: "action", .. })));
        assert!(matches!(env.step(&[f32::NAN], &mut obs), Err(ActorError::NonFinite { .. })));
        assert!(matches!(env.step(&[0.0], &mut [0.0; 2]), Err(ActorError::Dimension { .. })));
        assert!(Pendulum::new(-0.01, PendulumReward::default()).is_err());
        let bad = PendulumReward::Sparse { scale: 100.0, theta_window: -1.0, theta_dot_window: f64::NAN };
        assert_eq!(bad.problems("env.reward").len(), 2);
    }

    #[test]
    fn normalize_uses_floor_modulo() {
        assert!(close(normalize_angle(0.5), 0.5));
        assert!(close(normalize_angle(-0.5), -0.5));
        assert!(close(normalize_angle(2.0 * PI + 0.25), 0.25));
        assert!(close(normalize_angle(-2.0 * PI - 0.25), -0.25));
        assert!(close(normalize_angle(PI), -PI));
    }
}
