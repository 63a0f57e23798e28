//! Cuts an actor's stream of steps into trajectory chunks.
//!
//! The replay stores raw steps and computes n-step returns at sample time, so a
//! chunk is just a run of consecutive steps of one episode in the column layout
//! of [`stride_proto::chunk_layout`]. A chunk is emitted every `chunk_steps`
//! steps and at the end of each episode, so a chunk never spans two episodes
//! and never has zero steps: the step that ends an episode carries its end
//! (terminal or truncated) and the final observation with it.
//!
//! Per actor, chunk sequence numbers go up by one per chunk and episode ids by
//! one per episode; the replay uses both to detect loss and reordering. The
//! first chunk of an episode has `EPISODE_START` and `first_step = 0`, and
//! carries the episode's record when one was set for it
//! ([`ChunkBuilder::set_episode_record`], schema 3).
//!
//! Buffers are allocated once for a full chunk and reused; an emitted chunk is
//! a [`ChunkView`] borrowing them, valid until the next push.
//!
//! # Layout
//! - [`ChunkBuilder`] — `set_episode_record` (the next episode's provenance),
//!   `push_step` (emits on full chunk or episode end), `flush` (emits a partial
//!   chunk without an end, e.g. on shutdown).

use stride_proto::episode_record::EpisodeRecord;
use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkFlags, ChunkMeta, ChunkView};

use crate::env::EnvSpec;
use crate::episode::EpisodeEnd;
use crate::error::{ActorError, Result};

/// Default steps per chunk.
pub const DEFAULT_CHUNK_STEPS: usize = 64;
/// Largest chunk payload in floats (256 MiB), far above any sensible chunk.
pub const MAX_CHUNK_FLOATS: usize = 1 << 26;

/// This process's incarnation (schema 2): drawn once from the OS generator,
/// non-zero. A restarted actor (same actor id) is a new process and so a new
/// incarnation: the replay never mistakes its sequence 0 for a re-send of the
/// old process's. Every chunk this process builds or sends carries it.
pub fn process_incarnation() -> u64 {
    static INCARNATION: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    *INCARNATION.get_or_init(|| rand::random::<u64>().max(1))
}

/// Accumulates steps and emits chunks; one per actor.
#[derive(Debug)]
pub struct ChunkBuilder {
    actor_id: u32,
    env_id: String,
    dt: f64,
    obs_dim: usize,
    act_dim: usize,
    chunk_steps: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    reward: Vec<f32>,
    final_obs: Vec<f32>,
    next_sequence: u64,
    /// The id of the first episode ([`ChunkBuilder::starting_at_episode`]).
    first_episode_id: u64,
    next_episode_id: u64,
    /// `(episode id, steps taken so far)` of the open episode.
    episode: Option<(u64, u64)>,
    chunk_episode_id: u64,
    chunk_first_step: u64,
    chunk_sequence: u64,
    chunk_end: Option<EpisodeEnd>,
    /// The buffers hold an emitted chunk; they are cleared by the next push.
    emitted: bool,
    /// This process's id in every chunk (schema 2): random, non-zero.
    incarnation: u64,
    /// The record set for the next episode (JSON), taken when it starts.
    next_record: Vec<u8>,
    /// The open episode's record, carried by its first chunk.
    record: Vec<u8>,
}

impl ChunkBuilder {
    /// A builder for `actor_id` stepping an env described by `spec`.
    pub fn new(actor_id: u32, spec: &EnvSpec, chunk_steps: usize) -> Result<Self> {
        spec.validate()?;
        let fits = |n: usize| u32::try_from(n).is_ok();
        let payload = (spec.obs_dim.checked_add(spec.act_dim))
            .and_then(|n| n.checked_add(1))
            .and_then(|n| n.checked_mul(chunk_steps))
            .and_then(|n| n.checked_add(spec.obs_dim));
        let sane = payload.is_some_and(|n| n <= MAX_CHUNK_FLOATS);
        if chunk_steps == 0 || !sane || !fits(spec.obs_dim) || !fits(spec.act_dim) {
            return Err(ActorError::InvalidConfig {
                problems: vec![format!(
                    "chunk_steps = {chunk_steps} with obs_dim {} and act_dim {}: a chunk must have \
                     at least one step and at most {MAX_CHUNK_FLOATS} floats",
                    spec.obs_dim, spec.act_dim
                )],
            });
        }
        Ok(Self {
            actor_id,
            env_id: spec.env_id.clone(),
            dt: spec.dt,
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            chunk_steps,
            obs: Vec::with_capacity(chunk_steps * spec.obs_dim),
            act: Vec::with_capacity(chunk_steps * spec.act_dim),
            reward: Vec::with_capacity(chunk_steps),
            final_obs: Vec::with_capacity(spec.obs_dim),
            next_sequence: 0,
            first_episode_id: 0,
            next_episode_id: 0,
            episode: None,
            chunk_episode_id: 0,
            chunk_first_step: 0,
            chunk_sequence: 0,
            chunk_end: None,
            emitted: false,
            incarnation: process_incarnation(),
            next_record: Vec::new(),
            record: Vec::new(),
        })
    }

    /// Sets the record the next episode's first chunk carries: what made it
    /// and how to make it again. Its `episode.index` is set to the episode's
    /// id. Call it between episodes (after an episode end, before the next
    /// step); during an episode it is an error, as the record is the
    /// episode's start.
    pub fn set_episode_record(&mut self, mut record: EpisodeRecord) -> Result<()> {
        if self.episode.is_some() {
            return Err(ActorError::InvalidConfig {
                problems: vec![format!(
                    "episode_record: episode {} is open; a record is set before an episode's first step",
                    self.next_episode_id.saturating_sub(1)
                )],
            });
        }
        record.episode.index = self.next_episode_id;
        self.next_record = record.to_json()?;
        Ok(())
    }

    /// The incarnation this builder stamps on its chunks.
    pub fn incarnation(&self) -> u64 {
        self.incarnation
    }

    /// Longest payload a chunk from this builder can have (sizes the publisher).
    pub fn max_payload_len(&self) -> usize {
        self.chunk_steps * (self.obs_dim + self.act_dim + 1) + self.obs_dim
    }

    /// Chunks emitted so far (= the next sequence number).
    pub fn chunks_emitted(&self) -> u64 {
        self.next_sequence
    }

    /// Numbers episodes from `first` (an evaluator that plays a long-running
    /// one's episodes `first`, `first + 1`, …); before the first step only.
    #[must_use]
    pub fn starting_at_episode(mut self, first: u64) -> Self {
        debug_assert!(self.next_episode_id == self.first_episode_id && self.episode.is_none());
        self.first_episode_id = first;
        self.next_episode_id = first;
        self
    }

    /// Episodes started so far.
    pub fn episodes_started(&self) -> u64 {
        self.next_episode_id - self.first_episode_id
    }

    /// The id the next episode gets.
    pub fn next_episode_id(&self) -> u64 {
        self.next_episode_id
    }

    /// Steps in the chunk being filled (0 right after an emit).
    pub fn pending_steps(&self) -> usize {
        if self.emitted { 0 } else { self.reward.len() }
    }

    /// Records one step: the observation it was taken from, the action, the reward.
    ///
    /// `end` is given on the last step of an episode, with the observation after
    /// it. Returns the emitted chunk when this step fills a chunk or ends the
    /// episode. The first push after an episode end starts a new episode.
    pub fn push_step(
        &mut self,
        obs: &[f32],
        act: &[f32],
        reward: f32,
        end: Option<(EpisodeEnd, &[f32])>,
    ) -> Result<Option<ChunkView<'_>>> {
        ActorError::check_len("obs", self.obs_dim, obs.len())?;
        ActorError::check_len("act", self.act_dim, act.len())?;
        if let Some((_, final_obs)) = end {
            ActorError::check_len("final_obs", self.obs_dim, final_obs.len())?;
        }
        if self.emitted {
            self.clear();
        }
        let (episode_id, steps_taken) = match self.episode {
            Some(open) => open,
            None => {
                let id = self.next_episode_id;
                self.next_episode_id += 1;
                self.record = std::mem::take(&mut self.next_record);
                (id, 0)
            }
        };
        if self.reward.is_empty() {
            self.chunk_episode_id = episode_id;
            self.chunk_first_step = steps_taken;
        }
        self.obs.extend_from_slice(obs);
        self.act.extend_from_slice(act);
        self.reward.push(reward);
        self.episode = Some((episode_id, steps_taken + 1));

        if let Some((kind, final_obs)) = end {
            self.final_obs.extend_from_slice(final_obs);
            self.chunk_end = Some(kind);
            self.episode = None;
            return Ok(Some(self.emit()));
        }
        if self.reward.len() == self.chunk_steps {
            return Ok(Some(self.emit()));
        }
        Ok(None)
    }

    /// Emits the steps collected so far as a chunk without an episode end.
    ///
    /// The episode stays open: further pushes continue it in the next chunk.
    /// Used on shutdown, where the partial episode is published as-is and the
    /// replay sees an episode that never ended (which it must tolerate anyway,
    /// e.g. when an actor crashes). Returns `None` when nothing is pending.
    pub fn flush(&mut self) -> Option<ChunkView<'_>> {
        if self.pending_steps() == 0 {
            return None;
        }
        Some(self.emit())
    }

    fn clear(&mut self) {
        self.obs.clear();
        self.act.clear();
        self.reward.clear();
        self.final_obs.clear();
        self.chunk_end = None;
        self.emitted = false;
    }

    fn emit(&mut self) -> ChunkView<'_> {
        debug_assert!(!self.reward.is_empty(), "chunks are never empty");
        debug_assert!(self.reward.len() <= self.chunk_steps);
        self.chunk_sequence = self.next_sequence;
        self.next_sequence += 1;
        self.emitted = true;
        self.view()
    }

    fn view(&self) -> ChunkView<'_> {
        let (terminal, truncated) = self.chunk_end.map_or((false, false), EpisodeEnd::flag_bits);
        // Dims and chunk_steps were checked to fit u32 in `new`.
        let as_u32 = |n: usize| u32::try_from(n).unwrap_or(u32::MAX);
        let starts_episode = self.chunk_first_step == 0;
        ChunkView {
            meta: ChunkMeta {
                schema_version: CHUNK_SCHEMA_VERSION,
                actor_id: self.actor_id,
                incarnation: self.incarnation,
                sequence: self.chunk_sequence,
                episode_id: self.chunk_episode_id,
                first_step: self.chunk_first_step,
                env_id: self.env_id.clone(),
                dt: self.dt,
                obs_dim: as_u32(self.obs_dim),
                act_dim: as_u32(self.act_dim),
                step_count: as_u32(self.reward.len()),
                flags: ChunkFlags::new(starts_episode, terminal, truncated),
            },
            obs: &self.obs,
            act: &self.act,
            reward: &self.reward,
            final_obs: self.chunk_end.is_some().then_some(self.final_obs.as_slice()),
            episode_record: (starts_episode && !self.record.is_empty()).then_some(self.record.as_slice()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> EnvSpec {
        EnvSpec::symmetric("pendulum", 2, 1, 0.01, 2.0)
    }

    /// One recorded episode: per-step obs, act, reward, then end and final obs.
    #[derive(Debug, Clone, PartialEq, Default)]
    struct Episode {
        obs: Vec<f32>,
        act: Vec<f32>,
        reward: Vec<f32>,
        end: Option<EpisodeEnd>,
        final_obs: Vec<f32>,
    }

    fn make_episode(id: usize, len: usize, end: EpisodeEnd) -> Episode {
        let v = |k: usize, j: usize| (id * 10_000 + k * 10 + j) as f32;
        Episode {
            obs: (0..len).flat_map(|k| [v(k, 0), v(k, 1)]).collect(),
            act: (0..len).map(|k| v(k, 2)).collect(),
            reward: (0..len).map(|k| v(k, 3)).collect(),
            end: Some(end),
            final_obs: vec![v(len, 0), v(len, 1)],
        }
    }

    #[test]
    fn chunks_reassemble_into_the_original_episodes() {
        let chunk_steps = 4;
        let episodes = [
            make_episode(0, 10, EpisodeEnd::Truncated),
            make_episode(1, 8, EpisodeEnd::Truncated), // a multiple of chunk_steps
            make_episode(2, 1, EpisodeEnd::Terminal),
            make_episode(3, 4, EpisodeEnd::Terminal),
            make_episode(4, 5, EpisodeEnd::Truncated),
        ];
        let mut builder = ChunkBuilder::new(7, &spec(), chunk_steps).expect("valid");
        let mut chunks = Vec::new();
        for ep in &episodes {
            let len = ep.reward.len();
            for k in 0..len {
                let end = (k + 1 == len).then(|| (ep.end.unwrap_or(EpisodeEnd::Truncated), ep.final_obs.as_slice()));
                let emitted = builder.push_step(&ep.obs[2 * k..2 * k + 2], &ep.act[k..=k], ep.reward[k], end);
                if let Some(view) = emitted.expect("push") {
                    let header = view.header().expect("env fits");
                    let mut payload = Vec::new();
                    view.write_payload(&mut payload);
                    // What goes over the wire is layout-valid.
                    let reparsed = ChunkView::from_shm(&header, &payload).expect("valid layout");
                    assert_eq!(reparsed, view);
                    chunks.push((
                        view.meta.clone(),
                        view.obs.to_vec(),
                        view.act.to_vec(),
                        view.reward.to_vec(),
                        view.final_obs.map(<[f32]>::to_vec),
                    ));
                }
            }
            assert_eq!(builder.pending_steps(), 0);
        }
        assert_eq!(chunks.len(), 3 + 2 + 1 + 1 + 2);
        assert_eq!(builder.chunks_emitted(), chunks.len() as u64);
        assert_eq!(builder.episodes_started(), episodes.len() as u64);

        let mut rebuilt: Vec<Episode> = Vec::new();
        for (i, (meta, obs, act, reward, final_obs)) in chunks.iter().enumerate() {
            assert_eq!(meta.sequence, i as u64, "sequence numbers are contiguous");
            assert_eq!(meta.actor_id, 7);
            assert!(meta.step_count as usize <= chunk_steps && meta.step_count > 0);
            if meta.flags.episode_start() {
                assert_eq!(meta.first_step, 0);
                assert_eq!(meta.episode_id, rebuilt.len() as u64);
                rebuilt.push(Episode::default());
            }
            let ep = rebuilt.last_mut().expect("first chunk starts an episode");
            assert_eq!(meta.first_step, ep.reward.len() as u64, "chunks continue where the last ended");
            ep.obs.extend(obs);
            ep.act.extend(act);
            ep.reward.extend(reward);
            assert_eq!(meta.flags.ends_episode(), final_obs.is_some());
            if let Some(f) = final_obs {
                ep.end = Some(if meta.flags.terminal() { EpisodeEnd::Terminal } else { EpisodeEnd::Truncated });
                assert!(!(meta.flags.terminal() && meta.flags.truncated()));
                ep.final_obs.clone_from(f);
            }
        }
        assert_eq!(rebuilt, episodes);
    }

    #[test]
    fn flush_emits_a_partial_chunk_and_the_episode_continues() {
        let mut builder = ChunkBuilder::new(1, &spec(), 64).expect("valid");
        assert!(builder.flush().is_none());
        for k in 0..3 {
            assert!(builder.push_step(&[0.0, 1.0], &[0.5], k as f32, None).expect("push").is_none());
        }
        let view = builder.flush().expect("pending steps");
        assert_eq!((view.meta.sequence, view.meta.step_count, view.meta.first_step), (0, 3, 0));
        assert!(view.meta.flags.episode_start() && !view.meta.flags.ends_episode());
        assert!(view.final_obs.is_none());
        assert!(builder.flush().is_none(), "nothing new to flush");
        let view = builder.push_step(&[0.0, 1.0], &[0.5], 3.0, Some((EpisodeEnd::Truncated, &[9.0, 9.0])));
        let view = view.expect("push").expect("episode end emits");
        assert_eq!((view.meta.sequence, view.meta.step_count, view.meta.first_step), (1, 1, 3));
        assert!(!view.meta.flags.episode_start() && view.meta.flags.truncated());
        assert_eq!(view.meta.episode_id, 0);
    }

    #[test]
    fn each_episode_carries_its_own_record_on_its_first_chunk_only() {
        let mut builder = ChunkBuilder::new(1, &spec(), 2).expect("valid");
        let record = |seed| {
            let mut r = stride_proto::synthetic::episode_record("pendulum", 1, 99, 0.01);
            r.episode.seed = Some(seed);
            r
        };
        builder.set_episode_record(record(40)).expect("between episodes");
        let mut seen = Vec::new();
        for episode in 0..3u64 {
            if episode == 2 {
                // No record set: the episode carries none (an older caller).
            } else if episode > 0 {
                builder.set_episode_record(record(40 + episode)).expect("between episodes");
            }
            for k in 0..5 {
                let end = (k == 4).then_some((EpisodeEnd::Truncated, [0.0_f32, 0.0].as_slice()));
                if let Some(view) = builder.push_step(&[0.0, 1.0], &[0.5], 0.0, end).expect("push") {
                    let parsed = view.episode_record.map(|r| EpisodeRecord::parse(r).expect("valid record"));
                    seen.push((
                        view.meta.episode_id,
                        view.meta.flags.episode_start(),
                        parsed.map(|r| (r.episode.index, r.episode.seed)),
                    ));
                }
                if k == 1 && episode == 0 {
                    assert!(builder.set_episode_record(record(0)).is_err(), "an open episode's record is fixed");
                }
            }
        }
        let expected = [
            (0, true, Some((0, Some(40)))),
            (0, false, None),
            (0, false, None),
            (1, true, Some((1, Some(41)))),
            (1, false, None),
            (1, false, None),
            (2, true, None),
            (2, false, None),
            (2, false, None),
        ];
        assert_eq!(seen, expected);
    }

    #[test]
    fn bad_inputs_are_errors_and_leave_the_chunk_intact() {
        let mut builder = ChunkBuilder::new(1, &spec(), 64).expect("valid");
        assert!(builder.push_step(&[0.0], &[0.5], 0.0, None).is_err());
        assert!(builder.push_step(&[0.0, 0.0], &[], 0.0, None).is_err());
        assert!(builder.push_step(&[0.0, 0.0], &[0.5], 0.0, Some((EpisodeEnd::Terminal, &[1.0]))).is_err());
        assert_eq!(builder.pending_steps(), 0);
        assert_eq!(builder.episodes_started(), 0);
        assert!(ChunkBuilder::new(1, &spec(), 0).is_err());
        assert!(ChunkBuilder::new(1, &spec(), usize::MAX / 2).is_err());
        assert_eq!(builder.max_payload_len(), 64 * 4 + 2);
    }
}
