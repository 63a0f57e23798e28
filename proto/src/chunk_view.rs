//! A borrowed, layout-checked view of one trajectory chunk.
//!
//! Both transports produce the same [`ChunkView`]: iceoryx2 samples (header over
//! an f32 slice) and protobuf [`Chunk`]s (gRPC `Insert`, MCAP). Only the layout is
//! checked here — that the arrays have the lengths the header implies. Semantic
//! validation (finite values, δt, sequence order) is the replay's job.
//!
//! # Layout
//! - [`ChunkMeta`] — the header fields, transport independent.
//! - [`ChunkView`] — meta plus the four payload blocks and the episode record.
//! - [`LayoutError`] — which field disagrees with which length.

use crate::chunk_layout::{self, ChunkFlags, ChunkHeader};
use crate::pb::Chunk;

/// The header of a chunk, transport independent.
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkMeta {
    /// Layout version of the writer.
    pub schema_version: u32,
    /// Publishing actor.
    pub actor_id: u32,
    /// The publishing process (schema 2; 0 in schema 1).
    pub incarnation: u64,
    /// Per-actor chunk counter.
    pub sequence: u64,
    /// Per-actor episode counter.
    pub episode_id: u64,
    /// Step index of the first step within the episode.
    pub first_step: u64,
    /// Environment name.
    pub env_id: String,
    /// Control time step, seconds.
    pub dt: f64,
    /// Floats per observation.
    pub obs_dim: u32,
    /// Floats per action.
    pub act_dim: u32,
    /// Steps in the chunk.
    pub step_count: u32,
    /// Episode markers.
    pub flags: ChunkFlags,
}

/// One chunk: meta plus payload blocks (see [`crate::chunk_layout`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ChunkView<'a> {
    /// Header fields.
    pub meta: ChunkMeta,
    /// `[step_count, obs_dim]`
    pub obs: &'a [f32],
    /// `[step_count, act_dim]`
    pub act: &'a [f32],
    /// `[step_count]`
    pub reward: &'a [f32],
    /// `[obs_dim]` when the chunk ends its episode.
    pub final_obs: Option<&'a [f32]>,
    /// The episode's record (JSON, [`crate::episode_record`]), schema 3, on
    /// the chunk that starts the episode; `None` when it carries none.
    pub episode_record: Option<&'a [u8]>,
}

/// A chunk whose arrays do not match its header.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    /// An array (or the whole payload) has the wrong length.
    #[error("field `{field}`: expected {expected} floats, got {actual}")]
    Length {
        /// The field whose length is wrong.
        field: &'static str,
        /// Length implied by the header.
        expected: usize,
        /// Length received.
        actual: usize,
    },
    /// Dims times step count does not fit in memory.
    #[error("field `step_count`: payload size overflows")]
    Overflow,
    /// The environment name is not UTF-8.
    #[error("field `env_id`: not valid UTF-8")]
    EnvId,
    /// The episode record is longer than the layout allows.
    #[error("field `episode_record`: {bytes} bytes, at most {max}", max = chunk_layout::MAX_EPISODE_RECORD_BYTES)]
    RecordTooLong {
        /// Its length.
        bytes: usize,
    },
}

impl LayoutError {
    /// The offending field, for counters and error messages.
    pub fn field(&self) -> &'static str {
        match self {
            LayoutError::Length { field, .. } => field,
            LayoutError::Overflow => "step_count",
            LayoutError::EnvId => "env_id",
            LayoutError::RecordTooLong { .. } => "episode_record",
        }
    }
}

impl ChunkMeta {
    /// Reads the transport-independent fields from a shared-memory header.
    pub fn from_header(header: &ChunkHeader) -> Result<Self, LayoutError> {
        let env_id = chunk_layout::decode_env_id(&header.env_id).ok_or(LayoutError::EnvId)?;
        Ok(Self {
            schema_version: header.schema_version,
            actor_id: header.actor_id,
            incarnation: header.incarnation,
            sequence: header.sequence,
            episode_id: header.episode_id,
            first_step: header.first_step,
            env_id: env_id.to_owned(),
            dt: header.dt,
            obs_dim: header.obs_dim,
            act_dim: header.act_dim,
            step_count: header.step_count,
            flags: ChunkFlags(header.flags),
        })
    }

    fn block_lens(&self) -> Result<(usize, usize, usize, usize), LayoutError> {
        chunk_layout::payload_len(self.obs_dim, self.act_dim, self.step_count, self.flags)
            .ok_or(LayoutError::Overflow)?;
        let steps = self.step_count as usize;
        let final_len = if self.flags.ends_episode() { self.obs_dim as usize } else { 0 };
        Ok((steps * self.obs_dim as usize, steps * self.act_dim as usize, steps, final_len))
    }
}

impl<'a> ChunkView<'a> {
    /// Splits a shared-memory payload into its blocks.
    pub fn from_shm(header: &ChunkHeader, payload: &'a [f32]) -> Result<Self, LayoutError> {
        let meta = ChunkMeta::from_header(header)?;
        let (obs_len, act_len, rew_len, final_len) = meta.block_lens()?;
        let record_bytes = header.record_bytes as usize;
        if record_bytes > chunk_layout::MAX_EPISODE_RECORD_BYTES {
            return Err(LayoutError::RecordTooLong { bytes: record_bytes });
        }
        let expected = obs_len + act_len + rew_len + final_len + chunk_layout::record_words(record_bytes);
        if payload.len() != expected {
            return Err(LayoutError::Length { field: "payload", expected, actual: payload.len() });
        }
        let (obs, rest) = payload.split_at(obs_len);
        let (act, rest) = rest.split_at(act_len);
        let (reward, rest) = rest.split_at(rew_len);
        let (final_block, record_block) = rest.split_at(final_len);
        let final_obs = meta.flags.ends_episode().then_some(final_block);
        // The record's bytes ride in f32 words (iceoryx2 payloads are `[f32]`);
        // viewed back as bytes without copying, padding dropped.
        let episode_record = (record_bytes > 0).then(|| &bytemuck::cast_slice::<f32, u8>(record_block)[..record_bytes]);
        Ok(Self { meta, obs, act, reward, final_obs, episode_record })
    }

    /// Views a protobuf chunk, checking each array against the header.
    pub fn from_proto(chunk: &'a Chunk) -> Result<Self, LayoutError> {
        let meta = ChunkMeta {
            schema_version: chunk.schema_version,
            actor_id: chunk.actor_id,
            incarnation: chunk.incarnation,
            sequence: chunk.sequence,
            episode_id: chunk.episode_id,
            first_step: chunk.first_step,
            env_id: chunk.env_id.clone(),
            dt: chunk.dt,
            obs_dim: chunk.obs_dim,
            act_dim: chunk.act_dim,
            step_count: chunk.step_count,
            flags: ChunkFlags::new(chunk.episode_start, chunk.terminal, chunk.truncated),
        };
        let (obs_len, act_len, rew_len, final_len) = meta.block_lens()?;
        check_len("obs", obs_len, chunk.obs.len())?;
        check_len("act", act_len, chunk.act.len())?;
        check_len("reward", rew_len, chunk.reward.len())?;
        check_len("final_obs", final_len, chunk.final_obs.len())?;
        if chunk.episode_record.len() > chunk_layout::MAX_EPISODE_RECORD_BYTES {
            return Err(LayoutError::RecordTooLong { bytes: chunk.episode_record.len() });
        }
        let final_obs = meta.flags.ends_episode().then_some(chunk.final_obs.as_slice());
        let episode_record = (!chunk.episode_record.is_empty()).then_some(&chunk.episode_record[..]);
        Ok(Self { meta, obs: &chunk.obs, act: &chunk.act, reward: &chunk.reward, final_obs, episode_record })
    }

    /// The protobuf form of this chunk (what MCAP records and `Insert` carries).
    pub fn to_proto(&self) -> Chunk {
        let m = &self.meta;
        Chunk {
            schema_version: m.schema_version,
            actor_id: m.actor_id,
            sequence: m.sequence,
            episode_id: m.episode_id,
            first_step: m.first_step,
            env_id: m.env_id.clone(),
            dt: m.dt,
            obs_dim: m.obs_dim,
            act_dim: m.act_dim,
            step_count: m.step_count,
            episode_start: m.flags.episode_start(),
            terminal: m.flags.terminal(),
            truncated: m.flags.truncated(),
            obs: self.obs.to_vec(),
            act: self.act.to_vec(),
            reward: self.reward.to_vec(),
            final_obs: self.final_obs.map(<[f32]>::to_vec).unwrap_or_default(),
            incarnation: m.incarnation,
            episode_record: self.episode_record.map(<[u8]>::to_vec).unwrap_or_default(),
        }
    }

    /// The shared-memory header of this chunk; `None` if the env name does not fit.
    pub fn header(&self) -> Option<ChunkHeader> {
        let m = &self.meta;
        Some(ChunkHeader {
            schema_version: m.schema_version,
            actor_id: m.actor_id,
            sequence: m.sequence,
            episode_id: m.episode_id,
            first_step: m.first_step,
            dt: m.dt,
            env_id: chunk_layout::encode_env_id(&m.env_id)?,
            obs_dim: m.obs_dim,
            act_dim: m.act_dim,
            step_count: m.step_count,
            flags: m.flags.0,
            incarnation: m.incarnation,
            // A record longer than u32 cannot come from a view that passed the
            // layout check; saturating keeps an unchecked one refused downstream.
            record_bytes: self.episode_record.map_or(0, |r| u32::try_from(r.len()).unwrap_or(u32::MAX)),
            reserved: 0,
        })
    }

    /// Writes the shared-memory payload (blocks in layout order) into `out`.
    pub fn write_payload(&self, out: &mut Vec<f32>) {
        out.clear();
        out.extend_from_slice(self.obs);
        out.extend_from_slice(self.act);
        out.extend_from_slice(self.reward);
        if let Some(f) = self.final_obs {
            out.extend_from_slice(f);
        }
        if let Some(record) = self.episode_record {
            out.extend(record.chunks(4).map(|word| {
                let mut bytes = [0u8; 4];
                bytes[..word.len()].copy_from_slice(word);
                f32::from_ne_bytes(bytes)
            }));
        }
    }
}

fn check_len(field: &'static str, expected: usize, actual: usize) -> Result<(), LayoutError> {
    if expected == actual { Ok(()) } else { Err(LayoutError::Length { field, expected, actual }) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chunk_layout::CHUNK_SCHEMA_VERSION;

    fn sample_chunk(ended: bool) -> Chunk {
        Chunk {
            schema_version: CHUNK_SCHEMA_VERSION,
            incarnation: 3,
            actor_id: 7,
            sequence: 3,
            episode_id: 1,
            first_step: 10,
            env_id: "pendulum".into(),
            dt: 0.01,
            obs_dim: 3,
            act_dim: 1,
            step_count: 2,
            episode_start: false,
            terminal: false,
            truncated: ended,
            obs: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            act: vec![0.5, -0.5],
            reward: vec![0.0, 1.0],
            final_obs: if ended { vec![7.0, 8.0, 9.0] } else { vec![] },
            episode_record: Vec::new(),
        }
    }

    #[test]
    fn proto_and_shm_views_agree() {
        for ended in [false, true] {
            let chunk = sample_chunk(ended);
            let view = ChunkView::from_proto(&chunk).expect("valid");
            let header = view.header().expect("env fits");
            let mut payload = Vec::new();
            view.write_payload(&mut payload);
            let shm = ChunkView::from_shm(&header, &payload).expect("valid");
            assert_eq!(shm, view);
            assert_eq!(shm.to_proto(), chunk);
        }
    }

    #[test]
    fn episode_records_survive_both_transports() {
        // Lengths 1..=7 cover every padding of the last f32 word.
        for len in [1usize, 2, 3, 4, 5, 7, 1000] {
            let mut chunk = sample_chunk(false);
            chunk.episode_start = true;
            chunk.episode_record = (0..len).map(|i| b'a' + (i % 26) as u8).collect();
            let view = ChunkView::from_proto(&chunk).expect("valid");
            let header = view.header().expect("env fits");
            assert_eq!(header.record_bytes as usize, len);
            let mut payload = Vec::new();
            view.write_payload(&mut payload);
            let shm = ChunkView::from_shm(&header, &payload).expect("valid");
            assert_eq!(shm.episode_record, Some(&chunk.episode_record[..]));
            assert_eq!(shm.to_proto(), chunk);
        }
        let mut chunk = sample_chunk(false);
        chunk.episode_record = vec![b'x'; chunk_layout::MAX_EPISODE_RECORD_BYTES + 1];
        assert_eq!(ChunkView::from_proto(&chunk).unwrap_err().field(), "episode_record");
        let short = sample_chunk(false);
        let view = ChunkView::from_proto(&short).expect("valid");
        let mut header = view.header().expect("fits");
        header.record_bytes = u32::MAX;
        let mut payload = Vec::new();
        view.write_payload(&mut payload);
        assert_eq!(ChunkView::from_shm(&header, &payload).unwrap_err().field(), "episode_record");
        // A header that claims a record the payload does not hold.
        header.record_bytes = 8;
        assert_eq!(ChunkView::from_shm(&header, &payload).unwrap_err().field(), "payload");
    }

    #[test]
    fn wrong_lengths_name_the_field() {
        let mut chunk = sample_chunk(true);
        chunk.act.pop();
        let err = ChunkView::from_proto(&chunk).unwrap_err();
        assert_eq!(err.field(), "act");
        let mut chunk = sample_chunk(true);
        chunk.final_obs.clear();
        assert_eq!(ChunkView::from_proto(&chunk).unwrap_err().field(), "final_obs");
        let view_chunk = sample_chunk(false);
        let view = ChunkView::from_proto(&view_chunk).expect("valid");
        let header = view.header().expect("fits");
        let mut payload = Vec::new();
        view.write_payload(&mut payload);
        payload.pop();
        assert_eq!(ChunkView::from_shm(&header, &payload).unwrap_err().field(), "payload");
    }
}
