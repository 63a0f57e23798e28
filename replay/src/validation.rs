//! Chunk validation: every chunk is checked before anything is stored.
//!
//! A bad chunk is never stored; it becomes a [`Rejection`] with a stable reason
//! (`field:kind`) that the store counts and logs. Checks here need only the chunk
//! itself; checks against stored state (dims of an existing table, sequence
//! order) live in [`crate::store`].
//!
//! # Layout
//! - [`Rejection`] — field, kind and a human-readable detail.
//! - [`validate_chunk`] — the self-contained checks.

use std::fmt;

use stride_proto::episode_record::EpisodeRecord;
use stride_proto::{
    CHUNK_SCHEMA_VERSION, CHUNK_SCHEMA_VERSION_V1, CHUNK_SCHEMA_VERSION_V2, ChunkFlags, ChunkView, LayoutError,
};

/// Why a chunk was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rejection {
    /// The chunk field at fault, e.g. `dt` or `obs`.
    pub field: &'static str,
    /// The kind of fault, e.g. `not_positive` or `non_finite`.
    pub kind: &'static str,
    /// Details for the log line.
    pub detail: String,
}

impl Rejection {
    /// Builds a rejection.
    pub fn new(field: &'static str, kind: &'static str, detail: impl Into<String>) -> Self {
        Self { field, kind, detail: detail.into() }
    }

    /// The counter key, `field:kind`.
    pub fn reason(&self) -> String {
        format!("{}:{}", self.field, self.kind)
    }
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "chunk field `{}` ({}): {}", self.field, self.kind, self.detail)
    }
}

impl From<LayoutError> for Rejection {
    fn from(err: LayoutError) -> Self {
        let kind = match err {
            LayoutError::Length { .. } => "length",
            LayoutError::Overflow => "overflow",
            LayoutError::EnvId => "not_utf8",
            LayoutError::RecordTooLong { .. } => "too_long",
        };
        Rejection::new(err.field(), kind, err.to_string())
    }
}

/// Checks that need only the chunk: version, flags, env, δt, dims, values.
pub fn validate_chunk(chunk: &ChunkView<'_>) -> Result<(), Rejection> {
    let m = &chunk.meta;
    if !(CHUNK_SCHEMA_VERSION_V1..=CHUNK_SCHEMA_VERSION).contains(&m.schema_version) {
        return Err(Rejection::new(
            "schema_version",
            "unsupported",
            format!(
                "version {} (this replay reads {CHUNK_SCHEMA_VERSION_V1} to {CHUNK_SCHEMA_VERSION})",
                m.schema_version
            ),
        ));
    }
    // Version 2 names the sending process; version 1 has no such field.
    if m.schema_version >= 2 && m.incarnation == 0 {
        return Err(Rejection::new("incarnation", "zero", "schema 2 chunks carry the actor process's non-zero id"));
    }
    if m.schema_version == CHUNK_SCHEMA_VERSION_V1 && m.incarnation != 0 {
        return Err(Rejection::new("incarnation", "in_schema_1", "schema 1 chunks have no incarnation"));
    }
    if m.flags.0 & !ChunkFlags::KNOWN != 0 {
        return Err(Rejection::new("flags", "unknown_bits", format!("{:#x}", m.flags.0)));
    }
    if m.flags.terminal() && m.flags.truncated() {
        return Err(Rejection::new("flags", "terminal_and_truncated", "an episode ends one way"));
    }
    if m.env_id.is_empty() {
        return Err(Rejection::new("env_id", "empty", "an environment name is required"));
    }
    if !m.dt.is_finite() {
        return Err(Rejection::new("dt", "non_finite", format!("{}", m.dt)));
    }
    if m.dt <= 0.0 {
        return Err(Rejection::new("dt", "not_positive", format!("{}", m.dt)));
    }
    if m.obs_dim == 0 {
        return Err(Rejection::new("obs_dim", "zero", "observations need at least one float"));
    }
    if m.act_dim == 0 {
        return Err(Rejection::new("act_dim", "zero", "actions need at least one float"));
    }
    if m.step_count == 0 && !m.flags.ends_episode() {
        return Err(Rejection::new("step_count", "zero", "an empty chunk must end its episode"));
    }
    if let Some(record) = chunk.episode_record {
        if m.schema_version <= CHUNK_SCHEMA_VERSION_V2 {
            return Err(Rejection::new("episode_record", "before_schema_3", "schemas 1 and 2 carry no episode record"));
        }
        if !m.flags.episode_start() {
            return Err(Rejection::new(
                "episode_record",
                "not_episode_start",
                "only the chunk that starts an episode carries its record",
            ));
        }
        EpisodeRecord::parse(record).map_err(|e| Rejection::new("episode_record", e.kind(), e.to_string()))?;
    }
    check_finite("obs", chunk.obs)?;
    check_finite("act", chunk.act)?;
    check_finite("reward", chunk.reward)?;
    if let Some(final_obs) = chunk.final_obs {
        check_finite("final_obs", final_obs)?;
    }
    Ok(())
}

fn check_finite(field: &'static str, values: &[f32]) -> Result<(), Rejection> {
    // A branch-free pass (vectorised) first; the position only for the error.
    if values.iter().fold(true, |ok, v| ok & v.is_finite()) {
        return Ok(());
    }
    let i = values.iter().position(|v| !v.is_finite()).unwrap_or(0);
    Err(Rejection::new(field, "non_finite", format!("element {i} is {}", values[i])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_proto::pb::Chunk;

    fn good() -> Chunk {
        Chunk {
            schema_version: CHUNK_SCHEMA_VERSION,
            actor_id: 1,
            sequence: 0,
            episode_id: 0,
            first_step: 0,
            env_id: "pendulum".into(),
            dt: 0.01,
            obs_dim: 3,
            act_dim: 1,
            step_count: 1,
            episode_start: true,
            terminal: false,
            truncated: false,
            obs: vec![1.0, 0.0, 0.0],
            act: vec![0.0],
            reward: vec![0.0],
            final_obs: vec![],
            incarnation: 0x5eed,
            episode_record: record(),
        }
    }

    fn record() -> Vec<u8> {
        stride_proto::synthetic::episode_record("pendulum", 1, 0, 0.01).to_json().expect("valid")
    }

    fn reason(chunk: &Chunk) -> String {
        let view = ChunkView::from_proto(chunk).expect("layout ok");
        validate_chunk(&view).map(|_| "ok".to_string()).unwrap_or_else(|r| r.reason())
    }

    #[test]
    fn each_bad_field_is_named() {
        assert_eq!(reason(&good()), "ok");
        type Mutation = Box<dyn Fn(&mut Chunk)>;
        let cases: Vec<(Mutation, &str)> = vec![
            (Box::new(|c| c.schema_version = 9), "schema_version:unsupported"),
            (Box::new(|c| c.schema_version = 0), "schema_version:unsupported"),
            (Box::new(|c| c.incarnation = 0), "incarnation:zero"),
            (
                Box::new(|c| {
                    c.schema_version = 1;
                    c.episode_record.clear();
                }),
                "incarnation:in_schema_1",
            ),
            (
                Box::new(|c| {
                    c.schema_version = 1;
                    c.incarnation = 0;
                    c.episode_record.clear();
                }),
                "ok",
            ),
            (Box::new(|c| c.schema_version = 2), "episode_record:before_schema_3"),
            (
                Box::new(|c| {
                    c.schema_version = 2;
                    c.episode_record.clear();
                }),
                "ok",
            ),
            (Box::new(|c| c.episode_record.clear()), "ok"),
            (Box::new(|c| c.episode_start = false), "episode_record:not_episode_start"),
            (Box::new(|c| c.episode_record = b"{\"schema\": 1}".to_vec()), "episode_record:invalid"),
            (Box::new(|c| c.episode_record = vec![0xff, 0xfe]), "episode_record:invalid"),
            (
                Box::new(|c| {
                    c.episode_record =
                        String::from_utf8(record()).expect("utf8").replace("episode/1", "episode/2").into_bytes();
                }),
                "episode_record:schema",
            ),
            (Box::new(|c| c.dt = 0.0), "dt:not_positive"),
            (Box::new(|c| c.dt = -0.01), "dt:not_positive"),
            (Box::new(|c| c.dt = f64::NAN), "dt:non_finite"),
            (Box::new(|c| c.obs[1] = f32::NAN), "obs:non_finite"),
            (Box::new(|c| c.act[0] = f32::INFINITY), "act:non_finite"),
            (Box::new(|c| c.reward[0] = f32::NEG_INFINITY), "reward:non_finite"),
            (Box::new(|c| c.env_id.clear()), "env_id:empty"),
            (
                Box::new(|c| {
                    c.terminal = true;
                    c.truncated = true;
                    c.final_obs = vec![0.0; 3];
                }),
                "flags:terminal_and_truncated",
            ),
        ];
        for (mutate, expected) in cases {
            let mut chunk = good();
            mutate(&mut chunk);
            assert_eq!(reason(&chunk), expected);
        }
    }
}
