//! Uniform random actions: the least informed behaviour policy.
//!
//! Random data covers the state space near the initial states but almost never
//! the upright pendulum; it is the "random" end of a dataset mix and the
//! sampler the noise mechanisms use for their random actions.
//!
//! # Layout
//! - [`sample_uniform`] — one uniform action in the bounds of an [`EnvSpec`].
//! - [`UniformRandom`] — the [`BehaviourPolicy`].

use rand::{Rng, RngCore};

use crate::env::EnvSpec;
use crate::error::{ActorError, Result};
use crate::policy::BehaviourPolicy;

/// Writes a uniform random action within `spec`'s bounds into `out`.
///
/// Computed as `low + (high − low) · U[0, 1)` so that it never panics, even on
/// bounds a caller did not validate.
pub fn sample_uniform(spec: &EnvSpec, rng: &mut dyn RngCore, out: &mut [f32]) {
    for ((a, lo), hi) in out.iter_mut().zip(&spec.action_low).zip(&spec.action_high) {
        let u: f64 = rng.random();
        *a = (f64::from(*lo) + (f64::from(*hi) - f64::from(*lo)) * u) as f32;
    }
}

/// Uniform random actions, independent across steps.
#[derive(Debug, Clone)]
pub struct UniformRandom {
    spec: EnvSpec,
}

impl UniformRandom {
    /// A random policy for `spec`'s action bounds.
    pub fn new(spec: &EnvSpec) -> Result<Self> {
        spec.validate()?;
        Ok(Self { spec: spec.clone() })
    }
}

impl BehaviourPolicy for UniformRandom {
    fn act(&mut self, _obs: &[f32], rng: &mut dyn RngCore, action_out: &mut [f32]) -> Result<()> {
        ActorError::check_len("action", self.spec.act_dim, action_out.len())?;
        sample_uniform(&self.spec, rng, action_out);
        Ok(())
    }

    fn reset(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn spec() -> EnvSpec {
        EnvSpec {
            env_id: "box".into(),
            obs_dim: 1,
            act_dim: 2,
            dt: 0.1,
            action_low: vec![-2.0, 0.0],
            action_high: vec![2.0, 1.0],
        }
    }

    #[test]
    fn actions_are_uniform_in_bounds() {
        let mut policy = UniformRandom::new(&spec()).expect("valid");
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        let mut out = [0.0_f32; 2];
        let n = 100_000;
        let mut sums = [0.0_f64; 2];
        for _ in 0..n {
            policy.act(&[0.0], &mut rng, &mut out).expect("act");
            assert!((-2.0..=2.0).contains(&out[0]) && (0.0..=1.0).contains(&out[1]));
            sums[0] += f64::from(out[0]);
            sums[1] += f64::from(out[1]);
        }
        // Means 0 and 0.5; std of the mean is (range/√12)/√n ≈ 0.0037 and 0.0009.
        assert!((sums[0] / f64::from(n)).abs() < 0.02);
        assert!((sums[1] / f64::from(n) - 0.5).abs() < 0.005);
    }

    #[test]
    fn wrong_action_buffer_is_an_error() {
        let mut policy = UniformRandom::new(&spec()).expect("valid");
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        assert!(policy.act(&[0.0], &mut rng, &mut [0.0; 3]).is_err());
    }
}
