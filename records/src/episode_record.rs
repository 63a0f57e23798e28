//! The episode record: what made an episode, and how to make it again.
//!
//! The first chunk of every episode (chunk schema 3) carries one as UTF-8 JSON
//! (`Chunk.episode_record`), so a recording carries its own provenance: it
//! reaches MCAP with the chunk under the same exactly-once rules as the data,
//! `stride inspect` prints it, and `stride resimulate` rebuilds the episode from
//! it and the recorded actions. Rust actors and Python actors (through the
//! extension) write it; the replay refuses a chunk whose record does not parse
//! as this type, naming the field.
//!
//! # Layout
//! - [`EpisodeRecord`] — the record: [`Source`] (the same for every episode of
//!   one actor process) and [`EpisodeStart`] (this episode's reset).
//! - [`EnvProvenance`], [`Behaviour`] — the parts of a source.
//! - [`EpisodeRecord::parse`], [`EpisodeRecord::to_json`] — the wire form;
//!   [`RecordError`] names the field at fault.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The largest episode record a chunk may carry: far above what a record
/// holds (an actor's config and a few versions: ~2–4 KiB), small beside an
/// episode's data. The chunk layout (`stride_proto::chunk_layout`) re-exports it.
pub const MAX_EPISODE_RECORD_BYTES: usize = 64 << 10;

/// The value of [`EpisodeRecord::schema`] this version writes and reads.
pub const EPISODE_RECORD_SCHEMA: &str = "stride.episode/1";

/// What made one episode and how to make it again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRecord {
    /// [`EPISODE_RECORD_SCHEMA`].
    pub schema: String,
    /// The actor process that recorded it.
    pub source: Source,
    /// This episode's start.
    pub episode: EpisodeStart,
}

/// The actor process behind a recording: the same in each of its episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Source {
    /// stride's version (the workspace's Cargo version).
    pub stride_version: String,
    /// The git commit stride was built from (`unknown` outside a checkout).
    pub stride_commit: String,
    /// The actor's id (the chunks' `actor_id`).
    pub actor_id: u32,
    /// The environment and what defines its dynamics.
    pub env: EnvProvenance,
    /// The behaviour policy and its noise.
    pub behaviour: Behaviour,
    /// The actor's config as it ran: TOML with every default filled in and
    /// the sections that do not apply to it left out.
    pub actor_config: String,
}

/// An environment, precisely enough to build it again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvProvenance {
    /// The env id the chunks carry (the table key).
    pub env_id: String,
    /// Who simulates it: `stride` (the Rust envs of `stride-actor`, whose
    /// dynamics stride's version defines) or `gymnasium` (a Python actor).
    pub simulator: String,
    /// The env as its simulator names it, with its version: `pendulum`
    /// (stride's port of Gym's `Pendulum-v1`), `door-open-v3`, `Pendulum-v1`.
    pub name: String,
    /// Versions of the packages that define the dynamics (`gymnasium`,
    /// `mujoco`, `metaworld`, …); empty for stride's own envs.
    #[serde(default)]
    pub packages: BTreeMap<String, String>,
    /// Keyword arguments the env was made with (JSON object), if any.
    #[serde(default)]
    pub kwargs: Option<serde_json::Value>,
    /// Control period, seconds.
    pub dt: f64,
    /// Simulator steps per control step (`None`: the env steps at δt itself).
    #[serde(default)]
    pub frame_skip: Option<u32>,
    /// The simulator's own timestep (MuJoCo's `opt.timestep`), seconds.
    #[serde(default)]
    pub sim_timestep: Option<f64>,
    /// The time limit: an episode is truncated after this many steps.
    pub max_episode_steps: u64,
    /// Lower bound of each action dimension (the action space).
    pub action_low: Vec<f32>,
    /// Upper bound of each action dimension.
    pub action_high: Vec<f32>,
}

/// The behaviour policy of a recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Behaviour {
    /// The policy kind the config names (`scripted`, `random`, `learned`, …).
    pub kind: String,
    /// Its settings as the config gives them (noise, ε, deterministic, …), a JSON object.
    pub settings: serde_json::Value,
}

/// How one episode started.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeStart {
    /// The actor's episode counter (the chunks' `episode_id`).
    pub index: u64,
    /// The seed of the env's reset (Gymnasium's `reset(seed=…)`), if it takes one.
    #[serde(default)]
    pub seed: Option<u64>,
    /// The exact state after the reset, for envs that expose it (stride's
    /// pendulum: `[θ, θ̇]` in f64, printed so that it reads back bit-exactly).
    #[serde(default)]
    pub reset_state: Option<Vec<f64>>,
    /// Task parameters (Meta-World: the task's index and its object and goal
    /// positions), a JSON object.
    #[serde(default)]
    pub task: Option<serde_json::Value>,
    /// The policy version that acted (learned policies).
    #[serde(default)]
    pub policy_version: Option<u64>,
}

/// Why bytes are not an episode record.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RecordError {
    /// Longer than [`MAX_EPISODE_RECORD_BYTES`].
    #[error("episode_record: {bytes} bytes, at most {MAX_EPISODE_RECORD_BYTES}")]
    TooLong {
        /// Its length.
        bytes: usize,
    },
    /// Not JSON of this type; `detail` names the field (serde's message).
    #[error("episode_record: {detail}")]
    Invalid {
        /// What is wrong, and where.
        detail: String,
    },
    /// Another schema than [`EPISODE_RECORD_SCHEMA`].
    #[error("episode_record.schema: `{found}`, this version reads `{EPISODE_RECORD_SCHEMA}`")]
    Schema {
        /// The schema it names.
        found: String,
    },
    /// A value that cannot describe an episode.
    #[error("episode_record.{field}: {detail}")]
    Value {
        /// The field, dotted.
        field: &'static str,
        /// Why.
        detail: String,
    },
}

impl RecordError {
    /// A short kind for counters (`episode_record:<kind>`).
    pub fn kind(&self) -> &'static str {
        match self {
            RecordError::TooLong { .. } => "too_long",
            RecordError::Invalid { .. } => "invalid",
            RecordError::Schema { .. } => "schema",
            RecordError::Value { .. } => "value",
        }
    }
}

impl EpisodeRecord {
    /// A record of [`EPISODE_RECORD_SCHEMA`].
    pub fn new(source: Source, episode: EpisodeStart) -> Self {
        Self { schema: EPISODE_RECORD_SCHEMA.to_owned(), source, episode }
    }

    /// Reads and checks a record's wire form.
    pub fn parse(bytes: &[u8]) -> Result<Self, RecordError> {
        if bytes.len() > MAX_EPISODE_RECORD_BYTES {
            return Err(RecordError::TooLong { bytes: bytes.len() });
        }
        let record: Self = serde_json::from_slice(bytes).map_err(|e| RecordError::Invalid { detail: e.to_string() })?;
        record.check()?;
        Ok(record)
    }

    /// The wire form (compact JSON), checked as [`Self::parse`] checks it.
    pub fn to_json(&self) -> Result<Vec<u8>, RecordError> {
        self.check()?;
        let bytes = serde_json::to_vec(self).map_err(|e| RecordError::Invalid { detail: e.to_string() })?;
        if bytes.len() > MAX_EPISODE_RECORD_BYTES {
            return Err(RecordError::TooLong { bytes: bytes.len() });
        }
        Ok(bytes)
    }

    fn check(&self) -> Result<(), RecordError> {
        if self.schema != EPISODE_RECORD_SCHEMA {
            return Err(RecordError::Schema { found: self.schema.clone() });
        }
        let env = &self.source.env;
        if !(env.dt.is_finite() && env.dt > 0.0) {
            return Err(RecordError::Value { field: "source.env.dt", detail: format!("{} is not > 0", env.dt) });
        }
        let bounds_ok = env.action_low.len() == env.action_high.len()
            && !env.action_low.is_empty()
            && env.action_low.iter().zip(&env.action_high).all(|(lo, hi)| lo.is_finite() && hi.is_finite() && lo < hi);
        if !bounds_ok {
            return Err(RecordError::Value {
                field: "source.env.action_low",
                detail: "action bounds: one finite low < high per action dimension".into(),
            });
        }
        if env.sim_timestep.is_some_and(|t| !(t.is_finite() && t > 0.0)) {
            return Err(RecordError::Value { field: "source.env.sim_timestep", detail: "must be > 0".into() });
        }
        if self.episode.reset_state.as_ref().is_some_and(|s| s.iter().any(|v| !v.is_finite())) {
            return Err(RecordError::Value { field: "episode.reset_state", detail: "must be finite".into() });
        }
        for (field, value) in [
            ("source.behaviour.settings", Some(&self.source.behaviour.settings)),
            ("source.env.kwargs", env.kwargs.as_ref()),
            ("episode.task", self.episode.task.as_ref()),
        ] {
            if value.is_some_and(|v| !v.is_object()) {
                return Err(RecordError::Value { field, detail: "must be a JSON object".into() });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> EpisodeRecord {
        EpisodeRecord::new(
            Source {
                stride_version: "0.1.0".into(),
                stride_commit: "abc".into(),
                actor_id: 3,
                env: EnvProvenance {
                    env_id: "pendulum".into(),
                    simulator: "stride".into(),
                    name: "pendulum".into(),
                    packages: BTreeMap::new(),
                    kwargs: None,
                    dt: 0.01,
                    frame_skip: None,
                    sim_timestep: None,
                    max_episode_steps: 1000,
                    action_low: vec![-2.0],
                    action_high: vec![2.0],
                },
                behaviour: Behaviour { kind: "scripted".into(), settings: serde_json::json!({"noise_std": 0.3}) },
                actor_config: "actor_id = 3\n".into(),
            },
            EpisodeStart {
                index: 7,
                seed: None,
                reset_state: Some(vec![0.1 + 0.2, -std::f64::consts::PI]),
                task: None,
                policy_version: Some(4),
            },
        )
    }

    #[test]
    fn round_trips_bit_exactly() {
        let r = record();
        let back = EpisodeRecord::parse(&r.to_json().expect("valid")).expect("parses");
        assert_eq!(back, r);
        let state = back.episode.reset_state.expect("state");
        assert_eq!(state[0].to_bits(), (0.1_f64 + 0.2).to_bits());
    }

    #[test]
    fn bad_records_name_the_field() {
        assert_eq!(EpisodeRecord::parse(b"{").unwrap_err().kind(), "invalid");
        assert_eq!(EpisodeRecord::parse(&vec![b' '; MAX_EPISODE_RECORD_BYTES + 1]).unwrap_err().kind(), "too_long");
        let mut r = record();
        r.schema = "stride.episode/9".into();
        let bytes = serde_json::to_vec(&r).expect("json");
        assert!(EpisodeRecord::parse(&bytes).unwrap_err().to_string().contains("episode_record.schema"));
        let mut r = record();
        r.source.env.dt = -1.0;
        assert!(
            EpisodeRecord::parse(&serde_json::to_vec(&r).expect("json"))
                .unwrap_err()
                .to_string()
                .contains("source.env.dt")
        );
        let mut r = record();
        r.episode.task = Some(serde_json::json!([1, 2]));
        assert!(r.to_json().unwrap_err().to_string().contains("episode.task"));
        // An unknown field is a typo or a newer schema, never silently dropped.
        let mut value = serde_json::to_value(record()).expect("json");
        value["episode"]["sede"] = serde_json::json!(1);
        let err = EpisodeRecord::parse(&serde_json::to_vec(&value).expect("json")).unwrap_err();
        assert!(err.to_string().contains("sede"), "{err}");
    }
}
