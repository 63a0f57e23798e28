//! The environment interface an actor drives.
//!
//! An environment is a controlled system at one control period `dt`: it resets
//! to a random initial state and advances one control step per action. It is
//! deliberately small so that other frequencies of the same task, other
//! simulators, or a bridge to an external process (MuJoCo tasks publishing the
//! same chunks) fit behind it.
//!
//! Episode length is *not* part of an environment: a time limit is a property of
//! the data collection, and a truncated episode must not look terminal to the
//! learner (it bootstraps from the last state). [`crate::episode::TimeLimit`]
//! decides truncation; [`StepResult::terminal`] only reports real terminal states.
//!
//! # Layout
//! - [`EnvSpec`] — dims, control period and action bounds; what the chunk header
//!   and the policies are built from.
//! - [`StepResult`] — reward and terminal flag of one step.
//! - [`Env`] — reset and step, writing observations into caller buffers so the
//!   hot loop does not allocate; what an episode record needs to build the env
//!   and its episode again (`provenance`, `reset_state`, `restore`).

use rand::RngCore;

use crate::error::{ActorError, Result};

/// Static description of an environment at one control frequency.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    /// Name written into every chunk header (at most 32 bytes), e.g. `pendulum`.
    pub env_id: String,
    /// Floats per observation.
    pub obs_dim: usize,
    /// Floats per action.
    pub act_dim: usize,
    /// Control period in seconds; the learner derives n-step horizons from it.
    pub dt: f64,
    /// Lower action bound per action dimension.
    pub action_low: Vec<f32>,
    /// Upper action bound per action dimension.
    pub action_high: Vec<f32>,
}

impl EnvSpec {
    /// A spec whose every action dimension lies in `[−bound, bound]`.
    pub fn symmetric(env_id: &str, obs_dim: usize, act_dim: usize, dt: f64, bound: f32) -> Self {
        Self {
            env_id: env_id.to_owned(),
            obs_dim,
            act_dim,
            dt,
            action_low: vec![-bound; act_dim],
            action_high: vec![bound; act_dim],
        }
    }

    /// Checks the invariants policies and chunk builders rely on.
    pub fn validate(&self) -> Result<()> {
        let mut problems = Vec::new();
        if self.obs_dim == 0 {
            problems.push("obs_dim must be > 0".to_owned());
        }
        if self.act_dim == 0 {
            problems.push("act_dim must be > 0".to_owned());
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            problems.push(format!("dt must be finite and > 0, got {}", self.dt));
        }
        if self.action_low.len() != self.act_dim || self.action_high.len() != self.act_dim {
            problems.push(format!(
                "action bounds must have act_dim = {} entries, got {} and {}",
                self.act_dim,
                self.action_low.len(),
                self.action_high.len()
            ));
        }
        let bad_bounds = self
            .action_low
            .iter()
            .zip(&self.action_high)
            .any(|(lo, hi)| !(lo.is_finite() && hi.is_finite() && lo < hi));
        if bad_bounds {
            problems.push("action bounds must be finite with low < high".to_owned());
        }
        if stride_proto::chunk_layout::encode_env_id(&self.env_id).is_none() {
            problems.push(format!("env_id `{}` does not fit the chunk header", self.env_id));
        }
        if problems.is_empty() { Ok(()) } else { Err(ActorError::InvalidConfig { problems }) }
    }

    /// Clamps `action` into the bounds in place (NaN stays NaN; the env rejects it).
    pub fn clamp_action(&self, action: &mut [f32]) {
        for ((a, lo), hi) in action.iter_mut().zip(&self.action_low).zip(&self.action_high) {
            *a = a.clamp(*lo, *hi);
        }
    }
}

/// Outcome of one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    /// Reward of the transition.
    pub reward: f32,
    /// The new state is terminal (the task ended; no bootstrapping past it).
    /// A time limit is never reported here.
    pub terminal: bool,
}

/// A controlled system at one control period.
pub trait Env: Send {
    /// Dims, control period and action bounds.
    fn spec(&self) -> &EnvSpec;

    /// Starts a new episode from a random initial state and writes its observation.
    fn reset(&mut self, rng: &mut dyn RngCore, obs_out: &mut [f32]) -> Result<()>;

    /// Applies `action` for one control period and writes the next observation.
    fn step(&mut self, action: &[f32], obs_out: &mut [f32]) -> Result<StepResult>;

    /// What an episode record says of this env (the actor fills in the time limit).
    fn provenance(&self, max_episode_steps: u64) -> stride_proto::episode_record::EnvProvenance;

    /// The exact state right after the last [`Env::reset`], for the episode
    /// record; `None` if the env cannot be put back into a given state.
    fn reset_state(&self) -> Option<Vec<f64>> {
        None
    }

    /// Starts an episode from `state` (a [`Env::reset_state`] of an earlier
    /// reset) and writes its observation: re-simulation from a recording.
    fn restore(&mut self, state: &[f64], obs_out: &mut [f32]) -> Result<()> {
        let _ = (state, obs_out);
        Err(ActorError::InvalidConfig {
            problems: vec![format!("episode.reset_state: env `{}` cannot be restored to a state", self.spec().env_id)],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> EnvSpec {
        EnvSpec::symmetric("pendulum", 3, 1, 0.02, 2.0)
    }

    #[test]
    fn valid_spec_passes() {
        assert!(spec().validate().is_ok());
    }

    #[test]
    fn every_problem_is_reported() {
        let bad = EnvSpec { dt: 0.0, action_low: vec![3.0], env_id: "x".repeat(40), ..spec() };
        let Err(ActorError::InvalidConfig { problems }) = bad.validate() else {
            panic!("expected config error");
        };
        assert_eq!(problems.len(), 3, "{problems:?}");
    }

    #[test]
    fn clamp_respects_bounds() {
        let mut a = [5.0_f32];
        spec().clamp_action(&mut a);
        assert_eq!(a, [2.0]);
        let mut b = [-0.5_f32];
        spec().clamp_action(&mut b);
        assert_eq!(b, [-0.5]);
    }
}
