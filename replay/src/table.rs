//! One (env, δt) table: whole episodes in contiguous columns.
//!
//! Each episode owns its columns, so a window `t..t+n` is a contiguous slice and
//! chunks from several actors at the same δt can interleave freely. Raw rewards
//! are stored, never n-step sums, so any n and any γ can be served per row at
//! request time (the pattern Acme's structured adders use).
//!
//! An episode with `T` transitions stores `T + 1` observations once it has ended
//! (the last is `s_T`); while it is still open it stores `k` steps of which the
//! first `k − 1` have a known next observation.
//!
//! # Layout
//! - [`TableKey`] — env name and δt (the contract's, `stride_proto::table_key`).
//! - [`EpisodeEnd`] — open, terminal or truncated.
//! - [`Episode`] — columns and provenance of one episode.
//! - [`Table`] — episodes in arrival order, FIFO eviction, memory accounting.

use std::collections::{BTreeMap, VecDeque};

use stride_proto::ChunkView;

pub use stride_proto::table_key::TableKey;

/// How an episode ended, as far as the table knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeEnd {
    /// More chunks may follow.
    Open,
    /// Ended in a terminal state: no bootstrap past the last transition.
    Terminal,
    /// Cut by a time limit (or abandoned): bootstrap from the last state.
    Truncated,
}

/// One stored episode.
#[derive(Debug, Clone)]
pub struct Episode {
    /// Unique within the store, increasing in arrival order.
    pub uid: u64,
    /// Publishing actor.
    pub actor_id: u32,
    /// The actor's episode counter.
    pub episode_id: u64,
    /// Step index of the first stored step (0 unless the start was missed).
    pub first_step: u64,
    /// `[states, obs_dim]`
    pub obs: Vec<f32>,
    /// `[steps, act_dim]`
    pub act: Vec<f32>,
    /// `[steps]`
    pub reward: Vec<f32>,
    /// How it ended.
    pub end: EpisodeEnd,
}

impl Episode {
    /// Steps with an action stored.
    pub fn steps(&self) -> usize {
        self.reward.len()
    }

    /// Transitions whose next observation is known, i.e. sampleable starts.
    pub fn transitions(&self) -> usize {
        match self.end {
            EpisodeEnd::Open => self.steps().saturating_sub(1),
            EpisodeEnd::Terminal | EpisodeEnd::Truncated => self.steps(),
        }
    }

    /// Sum of raw rewards.
    pub fn undiscounted_return(&self) -> f64 {
        self.reward.iter().map(|&r| f64::from(r)).sum()
    }

    fn bytes(&self) -> usize {
        (self.obs.capacity() + self.act.capacity() + self.reward.capacity()) * 4 + std::mem::size_of::<Self>()
    }
}

/// Episodes of one (env, δt), oldest first.
#[derive(Debug)]
pub struct Table {
    key: TableKey,
    obs_dim: usize,
    act_dim: usize,
    capacity: u64,
    episodes: VecDeque<Episode>,
    transitions: u64,
    /// Multiset of episode transition counts, for the rejection sampler's bound.
    lengths: BTreeMap<usize, usize>,
    evicted_episodes: u64,
    complete_episodes: u64,
}

impl Table {
    /// An empty table holding at most `capacity` transitions.
    pub fn new(key: TableKey, obs_dim: usize, act_dim: usize, capacity: u64) -> Self {
        Self {
            key,
            obs_dim,
            act_dim,
            capacity,
            episodes: VecDeque::new(),
            transitions: 0,
            lengths: BTreeMap::new(),
            evicted_episodes: 0,
            complete_episodes: 0,
        }
    }

    /// Env and δt.
    pub fn key(&self) -> &TableKey {
        &self.key
    }
    /// Floats per observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Floats per action.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    /// Sampleable transitions stored.
    pub fn transitions(&self) -> u64 {
        self.transitions
    }
    /// Episodes stored (open ones included).
    pub fn episode_count(&self) -> usize {
        self.episodes.len()
    }
    /// Episodes stored that have ended.
    pub fn complete_episodes(&self) -> u64 {
        self.complete_episodes
    }
    /// The undiscounted return of every stored episode that has ended
    /// (terminal or truncated), oldest first: the behaviour policy's returns
    /// in a dataset.
    pub fn finished_returns(&self) -> Vec<f64> {
        self.episodes.iter().filter(|e| e.end != EpisodeEnd::Open).map(Episode::undiscounted_return).collect()
    }

    /// Episodes evicted so far.
    pub fn evicted_episodes(&self) -> u64 {
        self.evicted_episodes
    }
    /// Capacity in transitions.
    pub fn capacity(&self) -> u64 {
        self.capacity
    }
    /// The stored episodes, oldest first.
    pub fn episodes(&self) -> &VecDeque<Episode> {
        &self.episodes
    }
    /// Longest stored episode in transitions (0 when empty).
    pub fn max_transitions(&self) -> usize {
        self.lengths.keys().next_back().copied().unwrap_or(0)
    }

    /// Bytes held by the stored episodes (columns and bookkeeping).
    pub fn memory_bytes(&self) -> usize {
        self.episodes.iter().map(Episode::bytes).sum::<usize>()
            + self.episodes.capacity() * std::mem::size_of::<Episode>()
    }

    /// Position of the episode with `uid`, if still stored.
    pub fn position(&self, uid: u64) -> Option<usize> {
        // uids increase along the deque, so binary search applies.
        self.episodes.binary_search_by_key(&uid, |e| e.uid).ok()
    }

    /// Starts a new open episode with the chunk's steps; returns its uid.
    pub fn open_episode(&mut self, uid: u64, chunk: &ChunkView<'_>, size_hint: usize) -> u64 {
        debug_assert!(self.episodes.back().is_none_or(|e| e.uid < uid));
        let m = &chunk.meta;
        let episode = Episode {
            uid,
            actor_id: m.actor_id,
            episode_id: m.episode_id,
            first_step: m.first_step,
            obs: Vec::with_capacity((size_hint + 1) * self.obs_dim),
            act: Vec::with_capacity(size_hint * self.act_dim),
            reward: Vec::with_capacity(size_hint),
            end: EpisodeEnd::Open,
        };
        self.lengths_add(0);
        self.episodes.push_back(episode);
        let pos = self.episodes.len() - 1;
        self.append(pos, chunk);
        uid
    }

    /// Appends a chunk's steps (and its end, if any) to the open episode at `pos`.
    pub fn append(&mut self, pos: usize, chunk: &ChunkView<'_>) {
        let before = self.episodes[pos].transitions();
        let episode = &mut self.episodes[pos];
        debug_assert_eq!(episode.end, EpisodeEnd::Open);
        episode.obs.extend_from_slice(chunk.obs);
        episode.act.extend_from_slice(chunk.act);
        episode.reward.extend_from_slice(chunk.reward);
        if let Some(final_obs) = chunk.final_obs {
            episode.obs.extend_from_slice(final_obs);
            episode.end = if chunk.meta.flags.terminal() { EpisodeEnd::Terminal } else { EpisodeEnd::Truncated };
        }
        self.after_change(pos, before);
    }

    /// Ends an open episode whose final chunk will never come (its actor started
    /// a new episode or skipped ahead): its last stored state becomes the final
    /// state of a truncated episode. Episodes with no transition left are removed.
    pub fn abandon(&mut self, pos: usize) {
        let before = self.episodes[pos].transitions();
        let (obs_dim, act_dim) = (self.obs_dim, self.act_dim);
        let episode = &mut self.episodes[pos];
        debug_assert_eq!(episode.end, EpisodeEnd::Open);
        let steps = episode.steps();
        if steps < 2 {
            self.lengths_remove(before);
            self.transitions -= before as u64;
            self.episodes.remove(pos);
            return;
        }
        // Drop the last step's action and reward: its next observation is unknown.
        episode.act.truncate((steps - 1) * act_dim);
        episode.reward.truncate(steps - 1);
        debug_assert_eq!(episode.obs.len(), steps * obs_dim);
        episode.end = EpisodeEnd::Truncated;
        self.after_change(pos, before);
    }

    fn after_change(&mut self, pos: usize, before: usize) {
        let episode = &mut self.episodes[pos];
        let after = episode.transitions();
        if episode.end != EpisodeEnd::Open {
            // Ended episodes never grow again: give back the growth slack.
            episode.obs.shrink_to_fit();
            episode.act.shrink_to_fit();
            episode.reward.shrink_to_fit();
            self.complete_episodes += 1;
        }
        self.lengths_remove(before);
        self.lengths_add(after);
        self.transitions = self.transitions + after as u64 - before as u64;
    }

    /// Evicts the oldest whole episodes until the table fits its capacity; the
    /// newest episode is kept even if it alone is larger. Returns the uids evicted.
    pub fn evict_to_capacity(&mut self) -> Vec<u64> {
        let mut evicted = Vec::new();
        while self.transitions > self.capacity && self.episodes.len() > 1 {
            let Some(oldest) = self.episodes.pop_front() else {
                break;
            };
            let n = oldest.transitions();
            self.lengths_remove(n);
            self.transitions -= n as u64;
            self.evicted_episodes += 1;
            if oldest.end != EpisodeEnd::Open {
                self.complete_episodes -= 1;
            }
            evicted.push(oldest.uid);
        }
        evicted
    }

    fn lengths_add(&mut self, len: usize) {
        *self.lengths.entry(len).or_insert(0) += 1;
    }

    fn lengths_remove(&mut self, len: usize) {
        if let Some(count) = self.lengths.get_mut(&len) {
            *count -= 1;
            if *count == 0 {
                self.lengths.remove(&len);
            }
        }
    }
}

/// What the sampling plan reads of a table.
impl stride_proto::sample_plan::PlanTable for Table {
    fn key(&self) -> &TableKey {
        Table::key(self)
    }

    fn transitions(&self) -> u64 {
        Table::transitions(self)
    }

    fn dims(&self) -> (usize, usize) {
        (self.obs_dim(), self.act_dim())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_proto::chunk_layout::CHUNK_SCHEMA_VERSION;
    use stride_proto::pb::Chunk;

    fn chunk(steps: u32, end: Option<bool>) -> Chunk {
        let s = steps as usize;
        Chunk {
            schema_version: CHUNK_SCHEMA_VERSION,
            incarnation: 1,
            actor_id: 1,
            env_id: "e".into(),
            dt: 0.1,
            obs_dim: 2,
            act_dim: 1,
            step_count: steps,
            terminal: end == Some(true),
            truncated: end == Some(false),
            obs: (0..s * 2).map(|i| i as f32).collect(),
            act: vec![0.5; s],
            reward: vec![1.0; s],
            final_obs: if end.is_some() { vec![9.0, 9.0] } else { vec![] },
            ..Chunk::default()
        }
    }

    #[test]
    fn transitions_follow_episode_state() {
        let mut table = Table::new(TableKey::new("e", 0.1), 2, 1, 100);
        let c = chunk(4, None);
        table.open_episode(1, &ChunkView::from_proto(&c).unwrap(), 8);
        assert_eq!(table.transitions(), 3, "open: the last step's next obs is unknown");
        let c = chunk(2, Some(false));
        table.append(0, &ChunkView::from_proto(&c).unwrap());
        assert_eq!(table.transitions(), 6);
        assert_eq!(table.episodes()[0].obs.len(), 7 * 2);
        assert_eq!(table.complete_episodes(), 1);
        assert_eq!(table.max_transitions(), 6);
    }

    #[test]
    fn abandon_turns_last_state_into_final_state() {
        let mut table = Table::new(TableKey::new("e", 0.1), 2, 1, 100);
        let c = chunk(5, None);
        table.open_episode(1, &ChunkView::from_proto(&c).unwrap(), 0);
        table.abandon(0);
        let e = &table.episodes()[0];
        assert_eq!((e.steps(), e.obs.len() / 2, e.end), (4, 5, EpisodeEnd::Truncated));
        assert_eq!(table.transitions(), 4);
        let c = chunk(1, None);
        table.open_episode(2, &ChunkView::from_proto(&c).unwrap(), 0);
        table.abandon(1);
        assert_eq!(table.episode_count(), 1, "a one-step open episode has nothing to keep");
    }

    #[test]
    fn eviction_is_fifo_of_whole_episodes() {
        let mut table = Table::new(TableKey::new("e", 0.1), 2, 1, 10);
        for uid in 0..4 {
            let c = chunk(4, Some(true));
            table.open_episode(uid, &ChunkView::from_proto(&c).unwrap(), 4);
            table.evict_to_capacity();
        }
        assert_eq!(table.transitions(), 8);
        assert_eq!(table.episodes().iter().map(|e| e.uid).collect::<Vec<_>>(), vec![2, 3]);
        assert_eq!(table.evicted_episodes(), 2);
        assert_eq!(table.position(3), Some(1));
        assert_eq!(table.position(0), None);
    }
}
