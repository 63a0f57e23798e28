//! The shared-memory layout of one trajectory chunk.
//!
//! An iceoryx2 sample is a [`ChunkHeader`] (the service's user header) over a
//! `[f32]` payload. The payload is column blocks so that the replay stores a
//! chunk with a few `memcpy`s:
//!
//! ```text
//! obs       step_count × obs_dim
//! act       step_count × act_dim
//! reward    step_count
//! final_obs obs_dim            only when flags has TERMINAL or TRUNCATED
//! record    ⌈record_bytes / 4⌉ the episode record's bytes, zero padded
//!                              (schema 3, only on an episode's first chunk)
//! ```
//!
//! # Layout
//! - [`ChunkHeader`] — plain data, `#[repr(C)]`, [`ZeroCopySend`], no heap.
//! - [`ChunkFlags`] — the bits of `ChunkHeader::flags`.
//! - [`payload_len`] — the payload length a header implies.

use iceoryx2::prelude::ZeroCopySend;

/// Version of the chunk layout (header and payload order). Bump on any change.
/// 3 added [`ChunkHeader::record_bytes`] (the episode record, see
/// [`crate::episode_record`]); 2 added [`ChunkHeader::incarnation`]. Version 1
/// and 2 chunks (recordings, `Insert`) are still read.
pub const CHUNK_SCHEMA_VERSION: u32 = 3;

/// The last layout without an episode record (chunks of an older actor or recording).
pub const CHUNK_SCHEMA_VERSION_V2: u32 = 2;

pub use stride_records::episode_record::MAX_EPISODE_RECORD_BYTES;

/// The oldest chunk layout the replay still reads (no incarnation).
pub const CHUNK_SCHEMA_VERSION_V1: u32 = 1;

/// Bytes reserved for the environment name in the header (UTF-8, zero padded).
pub const ENV_ID_BYTES: usize = 32;

/// The fixed part of a chunk, carried as iceoryx2's user header.
#[repr(C)]
// `Default` because iceoryx2 writes a default user header before the publisher fills it.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("stride.v3.ChunkHeader")]
pub struct ChunkHeader {
    /// [`CHUNK_SCHEMA_VERSION`] of the writer.
    pub schema_version: u32,
    /// Stable id of the publishing actor.
    pub actor_id: u32,
    /// Per-actor chunk counter, +1 per chunk.
    pub sequence: u64,
    /// Per-actor episode counter.
    pub episode_id: u64,
    /// Step index of the first step of the chunk within its episode.
    pub first_step: u64,
    /// Control time step, seconds.
    pub dt: f64,
    /// Environment name, UTF-8, zero padded.
    pub env_id: [u8; ENV_ID_BYTES],
    /// Floats per observation.
    pub obs_dim: u32,
    /// Floats per action.
    pub act_dim: u32,
    /// Steps (obs, act, reward triples) in the payload.
    pub step_count: u32,
    /// [`ChunkFlags`] bits.
    pub flags: u32,
    /// The publishing process: random, non-zero, drawn once at actor start
    /// (see `Chunk.incarnation` in `chunk.proto`).
    pub incarnation: u64,
    /// Bytes of the episode record at the payload's end (0: none).
    pub record_bytes: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// The replay's receipt for one actor: every chunk up to `highest_sequence` is
/// handled (stored durably — in a flushed MCAP segment when recording — or
/// counted as refused or duplicate), with no gap below it. Actors keep every
/// chunk until a receipt covers it, and wait for the receipt of their last
/// chunk before they exit, because iceoryx2 drops samples a subscriber never
/// opened once their publisher is gone.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("stride.v2.ChunkAck")]
pub struct ChunkAck {
    /// The actor acknowledged.
    pub actor_id: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Highest sequence number consumed from this actor.
    pub highest_sequence: u64,
    /// Chunks of this actor made durable since the replay started.
    pub chunks: u64,
    /// The incarnation this receipt confirms (an actor ignores receipts for
    /// another process that used its id); 0 for schema 1 actors.
    pub incarnation: u64,
}

/// Bits of [`ChunkHeader::flags`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ChunkFlags(pub u32);

impl ChunkFlags {
    /// The chunk's first step starts an episode.
    pub const EPISODE_START: u32 = 1;
    /// The episode ends in a terminal state after the last step.
    pub const TERMINAL: u32 = 2;
    /// The episode is cut by a time limit after the last step.
    pub const TRUNCATED: u32 = 4;
    /// Every bit this version defines.
    pub const KNOWN: u32 = Self::EPISODE_START | Self::TERMINAL | Self::TRUNCATED;

    /// Builds flags from the three episode markers.
    pub fn new(episode_start: bool, terminal: bool, truncated: bool) -> Self {
        let mut bits = 0;
        if episode_start {
            bits |= Self::EPISODE_START;
        }
        if terminal {
            bits |= Self::TERMINAL;
        }
        if truncated {
            bits |= Self::TRUNCATED;
        }
        Self(bits)
    }
    /// See [`Self::EPISODE_START`].
    pub fn episode_start(self) -> bool {
        self.0 & Self::EPISODE_START != 0
    }
    /// See [`Self::TERMINAL`].
    pub fn terminal(self) -> bool {
        self.0 & Self::TERMINAL != 0
    }
    /// See [`Self::TRUNCATED`].
    pub fn truncated(self) -> bool {
        self.0 & Self::TRUNCATED != 0
    }
    /// The chunk ends its episode, so it carries `final_obs`.
    pub fn ends_episode(self) -> bool {
        self.terminal() || self.truncated()
    }
}

/// Payload floats implied by the dims, step count and flags (without the
/// episode record), or `None` on overflow.
pub fn payload_len(obs_dim: u32, act_dim: u32, step_count: u32, flags: ChunkFlags) -> Option<usize> {
    let per_step = (obs_dim as usize).checked_add(act_dim as usize)?.checked_add(1)?;
    let steps = per_step.checked_mul(step_count as usize)?;
    let tail = if flags.ends_episode() { obs_dim as usize } else { 0 };
    steps.checked_add(tail)
}

/// Payload floats that hold a `record_bytes`-byte episode record.
pub fn record_words(record_bytes: usize) -> usize {
    record_bytes.div_ceil(4)
}

/// Encodes an environment name into the header's fixed bytes; `None` if it does not fit.
pub fn encode_env_id(name: &str) -> Option<[u8; ENV_ID_BYTES]> {
    let bytes = name.as_bytes();
    if bytes.len() > ENV_ID_BYTES || bytes.contains(&0) {
        return None;
    }
    let mut out = [0u8; ENV_ID_BYTES];
    out[..bytes.len()].copy_from_slice(bytes);
    Some(out)
}

/// Decodes the header's environment name; `None` if it is not UTF-8.
pub fn decode_env_id(raw: &[u8; ENV_ID_BYTES]) -> Option<&str> {
    let end = raw.iter().position(|&b| b == 0).unwrap_or(ENV_ID_BYTES);
    std::str::from_utf8(&raw[..end]).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_len_counts_final_obs_only_at_episode_end() {
        let open = ChunkFlags::new(true, false, false);
        let ended = ChunkFlags::new(false, false, true);
        assert_eq!(payload_len(3, 1, 64, open), Some(64 * 5));
        assert_eq!(payload_len(3, 1, 64, ended), Some(64 * 5 + 3));
        // Header values that would overflow the payload size are refused, not wrapped.
        assert_eq!(payload_len(u32::MAX, u32::MAX, u32::MAX, ended), None);
    }

    #[test]
    fn env_id_round_trips_and_rejects_long_names() {
        let raw = encode_env_id("pendulum").expect("fits");
        assert_eq!(decode_env_id(&raw), Some("pendulum"));
        assert!(encode_env_id(&"x".repeat(ENV_ID_BYTES + 1)).is_none());
    }

    #[test]
    fn header_is_plain_and_stable() {
        // Changing the size is a layout change: bump CHUNK_SCHEMA_VERSION with it.
        assert_eq!((CHUNK_SCHEMA_VERSION, std::mem::size_of::<ChunkHeader>()), (3, 104));
        assert_eq!(std::mem::size_of::<ChunkAck>(), 32);
    }
}
