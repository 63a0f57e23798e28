//! Bounds on what one chunk may carry and on the state chunks may create, so
//! that no input, however hostile, can grow the replay without limit, name a
//! table after a path, or make `Info` outgrow a gRPC message.
//!
//! Every bound is a field of the replay config's `[limits]` table with a
//! documented default; a chunk outside one is rejected with a counted
//! `field:kind` reason before anything is created for it.
//!
//! # Layout
//! - [`IngestLimits`] — the bounds and their defaults.
//! - [`check_env_id`] — the environment-name rule.

use serde::{Deserialize, Serialize};

use crate::validation::Rejection;

/// Bounds on chunks and on what they may create.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct IngestLimits {
    /// Longest environment name, in bytes (names become MCAP topics and
    /// appear in every `Info`).
    pub max_env_id_bytes: usize,
    /// Smallest control period accepted, seconds (default 10 µs: 100 kHz).
    pub min_dt: f64,
    /// Largest control period accepted, seconds.
    pub max_dt: f64,
    /// Largest observation, in floats.
    pub max_obs_dim: u32,
    /// Largest action, in floats.
    pub max_act_dim: u32,
    /// Most steps in one chunk.
    pub max_chunk_steps: u32,
    /// Most (env, δt) tables; a chunk that would create one more is rejected.
    /// Only tables holding a transition count (keys without one are pending).
    pub max_tables: usize,
    /// Most (env, δt) keys with chunks but no transition yet; one more
    /// evicts the least recently written (its chunks are dropped, counted).
    pub max_pending_tables: usize,
    /// Most tables (pending or not) one live actor id may open.
    pub max_tables_per_actor: usize,
    /// Most distinct (origin, actor) sequence states kept; a chunk from one
    /// more actor is rejected.
    pub max_actors: usize,
    /// An open episode longer than this (or than half the table's capacity,
    /// whichever is smaller) is cut there: its last stored state ends it
    /// (truncated) and the next chunk starts a new episode, so whole-episode
    /// eviction keeps a table within its capacity even with an endless episode.
    pub max_episode_steps: u64,
}

impl Default for IngestLimits {
    fn default() -> Self {
        Self {
            max_env_id_bytes: 128,
            min_dt: 1e-5,
            max_dt: 60.0,
            max_obs_dim: 16_384,
            max_act_dim: 1_024,
            max_chunk_steps: 8_192,
            max_tables: 64,
            max_pending_tables: 16,
            max_tables_per_actor: 16,
            max_actors: 4_096,
            max_episode_steps: 1_000_000,
        }
    }
}

impl IngestLimits {
    /// Every problem with these limits, each naming its field under `limits.`.
    pub fn problems(&self) -> Vec<String> {
        let mut problems = Vec::new();
        if self.max_env_id_bytes == 0 {
            problems.push("limits.max_env_id_bytes: must be > 0".into());
        }
        if !(self.min_dt.is_finite() && self.min_dt > 0.0) {
            problems.push(format!("limits.min_dt: must be finite and > 0, got {}", self.min_dt));
        }
        if !(self.max_dt.is_finite() && self.max_dt >= self.min_dt) {
            problems.push(format!("limits.max_dt: must be finite and >= min_dt, got {}", self.max_dt));
        }
        for (field, value) in [
            ("max_obs_dim", u64::from(self.max_obs_dim)),
            ("max_act_dim", u64::from(self.max_act_dim)),
            ("max_chunk_steps", u64::from(self.max_chunk_steps)),
            ("max_tables", self.max_tables as u64),
            ("max_pending_tables", self.max_pending_tables as u64),
            ("max_tables_per_actor", self.max_tables_per_actor as u64),
            ("max_actors", self.max_actors as u64),
            ("max_episode_steps", self.max_episode_steps),
        ] {
            if value == 0 {
                problems.push(format!("limits.{field}: must be > 0"));
            }
        }
        problems
    }

    /// The chunk-only bounds: δt range, dims, steps, environment name.
    pub fn check(&self, env_id: &str, dt: f64, obs_dim: u32, act_dim: u32, steps: u32) -> Result<(), Rejection> {
        check_env_id(env_id, self.max_env_id_bytes)?;
        if !(self.min_dt..=self.max_dt).contains(&dt) {
            return Err(Rejection::new(
                "dt",
                "out_of_range",
                format!("{dt} s is outside [{}, {}] s (limits.min_dt, limits.max_dt)", self.min_dt, self.max_dt),
            ));
        }
        for (field, value, max) in [("obs_dim", obs_dim, self.max_obs_dim), ("act_dim", act_dim, self.max_act_dim)] {
            if value > max {
                return Err(Rejection::new(field, "too_large", format!("{value} floats, at most {max}")));
            }
        }
        if steps > self.max_chunk_steps {
            return Err(Rejection::new(
                "step_count",
                "too_large",
                format!("{steps} steps, at most {} (limits.max_chunk_steps)", self.max_chunk_steps),
            ));
        }
        Ok(())
    }

    /// The episode length at which a table of `capacity` transitions cuts an open episode.
    pub fn episode_cut(&self, capacity: u64) -> u64 {
        self.max_episode_steps.min((capacity / 2).max(1))
    }
}

/// Environment names: 1 to `max_bytes` bytes of ASCII letters, digits and
/// `_ - . /`, starting with a letter or digit, with no empty, `.` or `..`
/// path segment (so a name is never a path that escapes a directory, and
/// Gymnasium ids such as `ALE/Pong-v5` pass).
pub fn check_env_id(env_id: &str, max_bytes: usize) -> Result<(), Rejection> {
    if env_id.is_empty() {
        return Err(Rejection::new("env_id", "empty", "an environment name is required"));
    }
    if env_id.len() > max_bytes {
        return Err(Rejection::new(
            "env_id",
            "too_long",
            format!("{} bytes, at most {max_bytes} (limits.max_env_id_bytes)", env_id.len()),
        ));
    }
    let allowed = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/');
    if let Some(bad) = env_id.chars().find(|&c| !allowed(c)) {
        return Err(Rejection::new("env_id", "bad_character", format!("{bad:?} is not one of A-Z a-z 0-9 _ - . /")));
    }
    let starts_well = env_id.chars().next().is_some_and(|c| c.is_ascii_alphanumeric());
    if !starts_well || env_id.split('/').any(|segment| matches!(segment, "" | "." | "..")) {
        return Err(Rejection::new(
            "env_id",
            "bad_path",
            "must start with a letter or digit and have no empty, `.` or `..` segment",
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reason(env_id: &str) -> String {
        check_env_id(env_id, 128).map(|()| "ok".into()).unwrap_or_else(|r| r.reason())
    }

    #[test]
    fn environment_names() {
        for good in ["pendulum", "door-open-v3", "ALE/Pong-v5", "FrankaKitchen-v1", "a.b_c"] {
            assert_eq!(reason(good), "ok", "{good}");
        }
        for (bad, why) in [
            ("", "env_id:empty"),
            ("../../x", "env_id:bad_path"),
            ("/etc/passwd", "env_id:bad_path"),
            ("a//b", "env_id:bad_path"),
            ("a/../b", "env_id:bad_path"),
            ("a/", "env_id:bad_path"),
            ("pend ulum", "env_id:bad_character"),
            ("pendulum\n", "env_id:bad_character"),
            ("péndulum", "env_id:bad_character"),
        ] {
            assert_eq!(reason(bad), why, "{bad:?}");
        }
        assert_eq!(reason(&"x".repeat(129)), "env_id:too_long");
        assert_eq!(reason(&"x".repeat(128)), "ok");
    }

    #[test]
    fn chunk_bounds_name_their_field() {
        let limits = IngestLimits::default();
        let reason = |dt: f64, obs: u32, act: u32, steps: u32| {
            limits.check("pendulum", dt, obs, act, steps).map(|()| "ok".into()).unwrap_or_else(|r| r.reason())
        };
        assert_eq!(reason(0.01, 3, 1, 64), "ok");
        assert_eq!(reason(5e-324, 3, 1, 64), "dt:out_of_range");
        assert_eq!(reason(1e300, 3, 1, 64), "dt:out_of_range");
        assert_eq!(reason(1e-9, 3, 1, 64), "dt:out_of_range");
        assert_eq!(reason(0.01, 16_385, 1, 64), "obs_dim:too_large");
        assert_eq!(reason(0.01, 3, 1_025, 64), "act_dim:too_large");
        assert_eq!(reason(0.01, 3, 1, 8_193), "step_count:too_large");
        assert!(limits.problems().is_empty());
        assert_eq!(limits.episode_cut(100_000), 50_000);
        assert_eq!(limits.episode_cut(u64::MAX), 1_000_000);
    }
}
