//! The line formats of a run's metrics files, as the learner and the evaluators write them.
//!
//! Fields the analysis does not use are not declared, so new fields never break it. Values
//! a writer may emit as `null` (serde_json writes NaN as `null`) are `Option`.

use std::collections::BTreeMap;

use serde::Deserialize;

/// A `{"kind":"train"}` line of `learner-metrics.jsonl`.
#[derive(Debug, Clone, Deserialize)]
pub(crate) struct TrainLine {
    /// Update step.
    pub step: u64,
    /// Mean Q over the batch, per δt key (`"0.02"`).
    #[serde(default)]
    pub mean_q_per_dt: BTreeMap<String, Option<f64>>,
}

/// A `{"kind":"episode"}` line of an `eval-*.jsonl` file.
#[derive(Debug, Clone, Deserialize)]
pub(crate) struct EpisodeLine {
    /// Control interval of the episode.
    pub dt: f64,
    /// Undiscounted return.
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// Steps the episode lasted; with `dt` it gives the episode length.
    #[serde(default)]
    pub steps: Option<u64>,
    /// Version of the policy that played it; episodes of one version are one evaluation.
    #[serde(default)]
    pub policy_version: Option<u64>,
    /// Update step of that policy, when the evaluator knew it.
    #[serde(default)]
    pub policy_step: Option<u64>,
}

/// A `{"kind":"q_grid"}` line of `q-grid.jsonl`: Q(s, π(s)) over the pendulum's (θ, θ̇) grid.
#[derive(Debug, Clone, Deserialize)]
pub(crate) struct QGridLine {
    /// Control interval the Q-function was conditioned on.
    pub dt: f64,
    /// Update step the grid was taken at.
    #[serde(default)]
    pub step: Option<u64>,
    /// Angle of each column.
    pub theta: Vec<f64>,
    /// Angular velocity of each row.
    pub theta_dot: Vec<f64>,
    /// `q[row][column]`, one row per θ̇.
    pub q: Vec<Vec<Option<f64>>>,
}

impl QGridLine {
    /// The grid must be rectangular and match its axes, or it cannot be drawn.
    pub fn check(&self) -> Result<(), String> {
        if self.theta.is_empty() || self.theta_dot.is_empty() {
            return Err("empty grid axes".into());
        }
        if self.q.len() != self.theta_dot.len() {
            return Err(format!("{} rows for {} theta_dot values", self.q.len(), self.theta_dot.len()));
        }
        if let Some(row) = self.q.iter().find(|row| row.len() != self.theta.len()) {
            return Err(format!("a row of {} values for {} theta values", row.len(), self.theta.len()));
        }
        Ok(())
    }
}
