//! The key of a replay table: an environment and its control time step.
//!
//! One table per `(env, δt)`, δt snapped to [`Dt`]'s resolution, so every
//! place that names a table (the replay's store, MCAP topics, a learner
//! planning over shards) compares and prints it the same way.
//!
//! # Layout
//! - [`TableKey`] — env name and δt; its MCAP topic.

use crate::dt::Dt;

/// Identifies a table: environment name and control time step.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct TableKey {
    /// Environment name.
    pub env_id: String,
    /// Control time step.
    pub dt: Dt,
}

impl TableKey {
    /// The key of `env_id` at `dt` seconds.
    pub fn new(env_id: &str, dt: f64) -> Self {
        Self { env_id: env_id.to_owned(), dt: Dt::new(dt) }
    }

    /// The MCAP topic of this table; it shows env and δt.
    pub fn topic(&self) -> String {
        format!("/stride/{}/dt_{}", self.env_id, self.dt)
    }

    /// Same table: same env and the same δt (one `Dt`).
    pub fn matches(&self, env_id: &str, dt: f64) -> bool {
        self.env_id == env_id && self.dt == Dt::new(dt)
    }

    /// δt in seconds.
    pub fn dt_seconds(&self) -> f64 {
        self.dt.seconds()
    }
}
