//! The replay's state: tables by (env, δt), per-actor sequence tracking and the
//! ingest counters.
//!
//! [`ReplayStore::ingest`] is the single entry point for every transport
//! (iceoryx2, gRPC `Insert`, MCAP load): validate, de-duplicate, store. Nothing
//! is created before every check has passed: not a table, not an actor's
//! sequence state, not an episode ([`IngestLimits`] bounds how many of each).
//!
//! An open episode that reaches [`IngestLimits::episode_cut`] steps is ended
//! there (truncated at its last stored state) and the next chunk starts a new
//! one, so whole-episode eviction keeps every table within its capacity.
//!
//! Sequence rules per actor (and origin). A sequence already handled (stored,
//! or rejected for its content) is a duplicate: dropped, counted — an actor
//! re-sends what was not confirmed, so after a replay restart it may send
//! chunks the replay already holds. `seq > highest + 1` opens a gap (stored,
//! counted); a later chunk inside a remembered gap fills it: it is stored as
//! an episode piece of its own (it cannot join the episode that moved on).
//! A sequence below the first one seen is out of order (rejected). Sequence 0
//! with an episode start from a known actor is a restarted actor process
//! (stored, counted in `restarts`). [`ReplayStore::progress`] gives, per
//! actor, the highest sequence below which nothing is missing: receipts
//! confirm no further, so an actor keeps (and re-sends) every chunk of a gap.
//!
//! # Layout
//! - [`Origin`] — where chunks come from (live, or a recording's run id).
//! - [`IngestOutcome`] — stored, duplicate or rejected.
//! - [`ReplayStore`] — tables, actors, counters.

use std::collections::{BTreeMap, HashMap};

use stride_proto::ChunkView;
use stride_proto::pb;

use crate::ingest_limits::IngestLimits;
use crate::table::{Table, TableKey};
use crate::validation::{Rejection, validate_chunk};

/// Where a chunk came from; sequence numbers are tracked per (origin, actor).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Origin {
    /// Published now, over iceoryx2 or gRPC.
    Live,
    /// Loaded from a recording with this run id.
    Recording(String),
}

impl Origin {
    fn label(&self) -> String {
        match self {
            Origin::Live => "live".into(),
            Origin::Recording(run) => run.clone(),
        }
    }
}

/// The result of offering one chunk to the store.
#[derive(Debug, Clone, PartialEq)]
pub enum IngestOutcome {
    /// Stored in the table at this index; `transitions` new sampleable transitions.
    Stored {
        /// Table index.
        table: usize,
        /// Change in sampleable transitions of that table (before eviction).
        transitions: u64,
        /// The sequences this chunk skipped (a gap it opened), if any.
        gap: Option<(u64, u64)>,
    },
    /// An (origin, actor, sequence) already stored: dropped.
    Duplicate,
    /// Refused; nothing was stored.
    Rejected(Rejection),
}

/// Gaps remembered per actor; older ones are forgotten (a late chunk from a
/// forgotten gap then counts as a duplicate: dropped either way).
const MAX_GAPS_REMEMBERED: usize = 64;

#[derive(Debug, Default, Clone)]
struct ActorState {
    highest_sequence: u64,
    /// First sequence stored in this incarnation of the actor.
    first_sequence: u64,
    /// Sequences never stored below `highest_sequence`: inclusive ranges.
    missing: std::collections::VecDeque<(u64, u64)>,
    chunks: u64,
    gaps: u64,
    restarts: u64,
    /// The episode this actor is writing: (table, uid, episode id, next step).
    open: Option<OpenEpisode>,
    /// Steps of the actor's last finished episode, to size the next one.
    last_len: usize,
}

#[derive(Debug, Clone, Copy)]
struct OpenEpisode {
    table: usize,
    uid: u64,
    episode_id: u64,
    next_step: u64,
}

/// Remembers a gap, forgetting the oldest beyond [`MAX_GAPS_REMEMBERED`].
fn push_missing(missing: &mut std::collections::VecDeque<(u64, u64)>, range: (u64, u64)) {
    missing.push_back(range);
    if missing.len() > MAX_GAPS_REMEMBERED {
        missing.pop_front();
    }
}

/// Takes `sequence` out of the remembered gaps (splitting a range if needed).
fn remove_missing(missing: &mut std::collections::VecDeque<(u64, u64)>, sequence: u64) {
    let Some(i) = missing.iter().position(|&(lo, hi)| (lo..=hi).contains(&sequence)) else { return };
    let (lo, hi) = missing[i];
    match (sequence == lo, sequence == hi) {
        (true, true) => {
            missing.remove(i);
        }
        (true, false) => missing[i].0 = sequence + 1,
        (false, true) => missing[i].1 = sequence - 1,
        (false, false) => {
            missing[i].1 = sequence - 1;
            missing.insert(i + 1, (sequence + 1, hi));
        }
    }
}

/// Tables, actors and counters.
#[derive(Debug)]
pub struct ReplayStore {
    capacity_per_table: u64,
    limits: IngestLimits,
    tables: Vec<Table>,
    actors: HashMap<(Origin, u32), ActorState>,
    rejected: BTreeMap<String, u64>,
    accepted_chunks: u64,
    duplicate_chunks: u64,
    inserted_transitions: u64,
    next_uid: u64,
}

impl ReplayStore {
    /// An empty store whose tables each hold `capacity_per_table` transitions,
    /// taking chunks within `limits`.
    pub fn new(capacity_per_table: u64, limits: IngestLimits) -> Self {
        Self {
            capacity_per_table,
            limits,
            tables: Vec::new(),
            actors: HashMap::new(),
            rejected: BTreeMap::new(),
            accepted_chunks: 0,
            duplicate_chunks: 0,
            inserted_transitions: 0,
            next_uid: 0,
        }
    }

    /// The tables, in creation order.
    pub fn tables(&self) -> &[Table] {
        &self.tables
    }

    /// Transitions inserted since start (evicted ones included).
    pub fn inserted_transitions(&self) -> u64 {
        self.inserted_transitions
    }

    /// Rejections by reason.
    pub fn rejected(&self) -> &BTreeMap<String, u64> {
        &self.rejected
    }

    /// Validates and stores one chunk.
    pub fn ingest(&mut self, origin: &Origin, chunk: &ChunkView<'_>) -> IngestOutcome {
        match self.try_ingest(origin, chunk) {
            Ok(outcome) => outcome,
            Err(rejection) => {
                *self.rejected.entry(rejection.reason()).or_insert(0) += 1;
                if rejection.field != "sequence" {
                    self.rejected_in_sequence(origin, chunk.meta.actor_id, chunk.meta.sequence);
                }
                IngestOutcome::Rejected(rejection)
            }
        }
    }

    /// A known actor's chunk refused for its content is handled: not a gap
    /// to wait for, and a re-send of it is a duplicate.
    fn rejected_in_sequence(&mut self, origin: &Origin, actor_id: u32, sequence: u64) {
        let Some(actor) = self.actors.get_mut(&(origin.clone(), actor_id)) else { return };
        if actor.chunks == 0 || sequence < actor.first_sequence {
            return;
        }
        if sequence > actor.highest_sequence {
            if sequence > actor.highest_sequence + 1 {
                actor.gaps += 1;
                push_missing(&mut actor.missing, (actor.highest_sequence + 1, sequence - 1));
            }
            actor.highest_sequence = sequence;
        } else {
            remove_missing(&mut actor.missing, sequence);
        }
    }

    /// Per actor of `origin`: its restarts so far and the highest sequence
    /// below which nothing is missing (what a receipt may confirm).
    pub fn progress(&self, origin: &Origin, actor_id: u32) -> Option<(u64, u64)> {
        let actor = self.actors.get(&(origin.clone(), actor_id))?;
        let contiguous = actor.missing.front().map_or(actor.highest_sequence, |&(lo, _)| lo.saturating_sub(1));
        Some((actor.restarts, contiguous))
    }

    /// Counts a refusal that concerns no chunk (e.g. an unauthenticated call).
    pub fn count_reason(&mut self, reason: &str) {
        *self.rejected.entry(reason.to_owned()).or_insert(0) += 1;
    }

    /// Counts a chunk refused before it could be viewed (layout errors); its
    /// sequence (from the header) is handled like any refused chunk's.
    pub fn count_rejection(&mut self, origin: &Origin, actor_id: u32, sequence: u64, rejection: &Rejection) {
        *self.rejected.entry(rejection.reason()).or_insert(0) += 1;
        self.rejected_in_sequence(origin, actor_id, sequence);
    }

    fn try_ingest(&mut self, origin: &Origin, chunk: &ChunkView<'_>) -> Result<IngestOutcome, Rejection> {
        validate_chunk(chunk)?;
        let m = &chunk.meta;
        self.limits.check(&m.env_id, m.dt, m.obs_dim, m.act_dim, m.step_count)?;
        let existing_table = self.find_table(chunk)?;
        let actor_key = (origin.clone(), m.actor_id);
        let known_actor = self.actors.get(&actor_key);
        let mut fills_gap = false;
        if known_actor.is_none() && self.actors.len() >= self.limits.max_actors {
            return Err(Rejection::new(
                "actor_id",
                "too_many_actors",
                format!("the replay tracks {} actors already (limits.max_actors)", self.actors.len()),
            ));
        }
        if let Some(actor) = known_actor
            && actor.chunks > 0
        {
            if m.sequence == actor.highest_sequence {
                self.duplicate_chunks += 1;
                return Ok(IngestOutcome::Duplicate);
            }
            // An actor process that restarts counts from 0 again with a new
            // episode: a new incarnation, not a chunk from the past.
            let restarted = m.sequence == 0 && m.flags.episode_start();
            if m.sequence < actor.highest_sequence && !restarted {
                if m.sequence < actor.first_sequence {
                    return Err(Rejection::new(
                        "sequence",
                        "out_of_order",
                        format!(
                            "actor {} sent {} before its first stored sequence {}",
                            m.actor_id, m.sequence, actor.first_sequence
                        ),
                    ));
                }
                if !actor.missing.iter().any(|&(lo, hi)| (lo..=hi).contains(&m.sequence)) {
                    self.duplicate_chunks += 1;
                    return Ok(IngestOutcome::Duplicate);
                }
                fills_gap = true;
            }
        }
        if existing_table.is_none() && self.tables.len() >= self.limits.max_tables {
            return Err(Rejection::new(
                "env_id",
                "too_many_tables",
                format!(
                    "a new table {} would be one more than limits.max_tables = {}",
                    TableKey { env_id: m.env_id.clone(), dt: m.dt }.topic(),
                    self.limits.max_tables
                ),
            ));
        }
        // Every check passed: from here on the chunk is stored.
        let table_idx = existing_table.unwrap_or_else(|| {
            let key = TableKey { env_id: m.env_id.clone(), dt: m.dt };
            self.tables.push(Table::new(key, m.obs_dim as usize, m.act_dim as usize, self.capacity_per_table));
            self.tables.len() - 1
        });
        let cut = self.limits.episode_cut(self.capacity_per_table);
        let actor = self.actors.entry(actor_key).or_default();
        if fills_gap {
            remove_missing(&mut actor.missing, m.sequence);
            actor.chunks += 1;
            self.accepted_chunks += 1;
            // A piece of its own: the actor's open episode has moved on.
            let table = &mut self.tables[table_idx];
            let before = table.transitions();
            let uid = self.next_uid;
            self.next_uid += 1;
            table.open_episode(uid, chunk, 0);
            if !m.flags.ends_episode()
                && let Some(pos) = table.position(uid)
            {
                table.abandon(pos);
            }
            let added = table.transitions().saturating_sub(before);
            self.inserted_transitions += added;
            table.evict_to_capacity();
            return Ok(IngestOutcome::Stored { table: table_idx, transitions: added, gap: None });
        }
        if actor.chunks == 0 || m.sequence < actor.highest_sequence {
            if actor.chunks > 0 {
                actor.restarts += 1;
            }
            actor.first_sequence = m.sequence;
            actor.missing.clear();
        }
        let mut gap = None;
        if actor.chunks > 0 && m.sequence > actor.highest_sequence + 1 {
            actor.gaps += 1;
            gap = Some((actor.highest_sequence + 1, m.sequence - 1));
            push_missing(&mut actor.missing, (actor.highest_sequence + 1, m.sequence - 1));
        }
        actor.highest_sequence = m.sequence;
        actor.chunks += 1;
        self.accepted_chunks += 1;

        let continues = actor.open.filter(|open| {
            !m.flags.episode_start()
                && open.table == table_idx
                && open.episode_id == m.episode_id
                && open.next_step == m.first_step
        });
        let table = &mut self.tables[table_idx];
        let before = table.transitions();
        // An episode at the cut length is ended below like a stale one.
        let position = continues
            .and_then(|open| table.position(open.uid))
            .filter(|&pos| (table.episodes()[pos].steps() as u64) < cut);
        match position {
            Some(pos) => table.append(pos, chunk),
            None => {
                // A new episode, or one whose start (or middle) never arrived.
                if let Some(stale) = actor.open.take()
                    && let Some(pos) = self.tables[stale.table].position(stale.uid)
                {
                    self.tables[stale.table].abandon(pos);
                }
                let uid = self.next_uid;
                self.next_uid += 1;
                self.tables[table_idx].open_episode(uid, chunk, actor.last_len);
                actor.open =
                    Some(OpenEpisode { table: table_idx, uid, episode_id: m.episode_id, next_step: m.first_step });
            }
        }
        let table = &mut self.tables[table_idx];
        let open = actor.open.as_mut().expect("set above");
        open.next_step = m.first_step + u64::from(m.step_count);
        if m.flags.ends_episode() {
            actor.last_len = table.position(open.uid).map(|p| table.episodes()[p].steps()).unwrap_or(0);
            actor.open = None;
        }
        let added = table.transitions().saturating_sub(before);
        self.inserted_transitions += added;
        table.evict_to_capacity();
        Ok(IngestOutcome::Stored { table: table_idx, transitions: added, gap })
    }

    /// The chunk's table if it exists, checked against the chunk's dims.
    fn find_table(&self, chunk: &ChunkView<'_>) -> Result<Option<usize>, Rejection> {
        let m = &chunk.meta;
        if let Some(idx) = self.tables.iter().position(|t| t.key().matches(&m.env_id, m.dt)) {
            let table = &self.tables[idx];
            if table.obs_dim() != m.obs_dim as usize {
                return Err(Rejection::new(
                    "obs_dim",
                    "mismatch",
                    format!("table {} has obs_dim {}, chunk has {}", table.key().topic(), table.obs_dim(), m.obs_dim),
                ));
            }
            if table.act_dim() != m.act_dim as usize {
                return Err(Rejection::new(
                    "act_dim",
                    "mismatch",
                    format!("table {} has act_dim {}, chunk has {}", table.key().topic(), table.act_dim(), m.act_dim),
                ));
            }
            return Ok(Some(idx));
        }
        Ok(None)
    }

    /// A snapshot for `Info`.
    pub fn info(&self) -> pb::ReplayInfo {
        let tables = self
            .tables
            .iter()
            .map(|t| pb::TableInfo {
                env_id: t.key().env_id.clone(),
                dt: t.key().dt,
                transitions: t.transitions(),
                episodes: t.episode_count() as u64,
                complete_episodes: t.complete_episodes(),
                obs_dim: t.obs_dim() as u32,
                act_dim: t.act_dim() as u32,
                evicted_episodes: t.evicted_episodes(),
                capacity_transitions: t.capacity(),
            })
            .collect();
        let mut actors: Vec<_> = self
            .actors
            .iter()
            .map(|((origin, id), a)| pb::ActorInfo {
                actor_id: *id,
                highest_sequence: a.highest_sequence,
                chunks: a.chunks,
                sequence_gaps: a.gaps,
                restarts: a.restarts,
                origin: origin.label(),
            })
            .collect();
        actors.sort_by(|a, b| (&a.origin, a.actor_id).cmp(&(&b.origin, b.actor_id)));
        pb::ReplayInfo {
            tables,
            actors,
            rejected: self
                .rejected
                .iter()
                .map(|(reason, &count)| pb::RejectionCount { reason: reason.clone(), count })
                .collect(),
            accepted_chunks: self.accepted_chunks,
            duplicate_chunks: self.duplicate_chunks,
            inserted_transitions: self.inserted_transitions,
            // Service-level counters, filled in by the gRPC front end.
            ..pb::ReplayInfo::default()
        }
    }

    /// Bytes held by all tables.
    pub fn memory_bytes(&self) -> usize {
        self.tables.iter().map(Table::memory_bytes).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::EpisodeEnd;
    use stride_proto::chunk_layout::CHUNK_SCHEMA_VERSION;
    use stride_proto::pb::Chunk;

    fn chunk(actor: u32, seq: u64, episode: u64, first_step: u64, steps: u32, start: bool, end: bool) -> Chunk {
        let s = steps as usize;
        Chunk {
            schema_version: CHUNK_SCHEMA_VERSION,
            actor_id: actor,
            sequence: seq,
            episode_id: episode,
            first_step,
            env_id: "pendulum".into(),
            dt: 0.01,
            obs_dim: 3,
            act_dim: 1,
            step_count: steps,
            episode_start: start,
            terminal: false,
            truncated: end,
            obs: vec![0.1; s * 3],
            act: vec![0.2; s],
            reward: vec![1.0; s],
            final_obs: if end { vec![0.3; 3] } else { vec![] },
        }
    }

    fn offer(store: &mut ReplayStore, c: &Chunk) -> IngestOutcome {
        store.ingest(&Origin::Live, &ChunkView::from_proto(c).unwrap())
    }

    #[test]
    fn interleaved_actors_build_separate_episodes() {
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        for (seq, first) in [(0u64, 0u64), (1, 4)] {
            for actor in [1, 2] {
                let c = chunk(actor, seq, 0, first, 4, seq == 0, seq == 1);
                assert!(matches!(offer(&mut store, &c), IngestOutcome::Stored { .. }));
            }
        }
        let table = &store.tables()[0];
        assert_eq!(table.episode_count(), 2);
        assert_eq!(table.transitions(), 16);
        assert!(table.episodes().iter().all(|e| e.end == EpisodeEnd::Truncated && e.steps() == 8));
    }

    #[test]
    fn duplicates_dropped_out_of_order_rejected_gaps_counted() {
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        offer(&mut store, &chunk(1, 5, 0, 0, 4, true, false));
        assert_eq!(offer(&mut store, &chunk(1, 5, 0, 0, 4, true, false)), IngestOutcome::Duplicate);
        let out = offer(&mut store, &chunk(1, 3, 0, 4, 4, false, false));
        assert!(matches!(out, IngestOutcome::Rejected(ref r) if r.reason() == "sequence:out_of_order"));
        let gap = offer(&mut store, &chunk(1, 9, 0, 12, 4, false, true));
        assert!(matches!(gap, IngestOutcome::Stored { gap: Some((6, 8)), .. }), "{gap:?}");
        let info = store.info();
        assert_eq!(info.actors[0].sequence_gaps, 1);
        assert_eq!(info.actors[0].highest_sequence, 9);
        assert_eq!(info.duplicate_chunks, 1);
        assert_eq!(store.rejected().get("sequence:out_of_order"), Some(&1));
        // The gap broke the episode: the first part is kept as a truncated episode.
        let table = &store.tables()[0];
        assert_eq!(table.episode_count(), 2);
        assert_eq!(table.transitions(), 3 + 4);
    }

    #[test]
    fn a_restarted_actor_is_accepted_again() {
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        offer(&mut store, &chunk(1, 0, 0, 0, 4, true, false));
        offer(&mut store, &chunk(1, 1, 0, 4, 4, false, false));
        // The process restarts: sequence and episode counters start over.
        assert!(matches!(offer(&mut store, &chunk(1, 0, 0, 0, 4, true, false)), IngestOutcome::Stored { .. }));
        let info = store.info();
        assert_eq!((info.actors[0].restarts, info.actors[0].highest_sequence), (1, 0));
        // The unfinished episode of the first incarnation is kept, cut at its last state.
        assert_eq!(store.tables()[0].episode_count(), 2);
        // A stale chunk (not a restart) with a sequence this incarnation
        // already stored is dropped, not stored twice.
        offer(&mut store, &chunk(1, 1, 0, 4, 4, false, false));
        let stale = offer(&mut store, &chunk(1, 0, 0, 8, 4, false, false));
        assert_eq!(stale, IngestOutcome::Duplicate);
        assert_eq!(store.tables()[0].transitions(), 7 + 7, "two open 8-step episodes, nothing more");
    }

    #[test]
    fn dims_must_match_the_table() {
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        offer(&mut store, &chunk(1, 0, 0, 0, 4, true, false));
        let mut wrong = chunk(2, 0, 0, 0, 4, true, false);
        wrong.obs_dim = 2;
        wrong.obs.truncate(8);
        let out = offer(&mut store, &wrong);
        assert!(matches!(out, IngestOutcome::Rejected(ref r) if r.reason() == "obs_dim:mismatch"));
        assert_eq!(store.tables()[0].transitions(), 3);
    }

    #[test]
    fn a_rejected_chunk_creates_no_table_and_no_actor() {
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        offer(&mut store, &chunk(1, 5, 0, 0, 4, true, false));
        // Out of order, for a δt with no table yet: rejected before the table exists.
        let mut stale = chunk(1, 3, 1, 0, 4, true, false);
        stale.dt = 0.02;
        let out = offer(&mut store, &stale);
        assert!(matches!(out, IngestOutcome::Rejected(ref r) if r.reason() == "sequence:out_of_order"));
        assert_eq!(store.tables().len(), 1);
        // Bad limits: no table, no actor state.
        let mut far = chunk(2, 0, 0, 0, 4, true, false);
        far.dt = 1e300;
        let mut path = chunk(3, 0, 0, 0, 4, true, false);
        path.env_id = "../../x".into();
        for bad in [far, path] {
            assert!(matches!(offer(&mut store, &bad), IngestOutcome::Rejected(_)));
        }
        assert_eq!((store.tables().len(), store.info().actors.len()), (1, 1));
    }

    #[test]
    fn tables_and_actors_are_bounded() {
        // Actor 3 is refused for its table, so it holds no actor state: 0, 1, 2, 4 fill the four.
        let limits = IngestLimits { max_tables: 3, max_actors: 4, ..IngestLimits::default() };
        let mut store = ReplayStore::new(1000, limits);
        for actor in 0..6u32 {
            let mut c = chunk(actor, 0, 0, 0, 4, true, true);
            c.dt = 0.01 * f64::from(actor % 4 + 1);
            let out = offer(&mut store, &c);
            let want = match actor {
                0..=2 => "stored",
                3 => "env_id:too_many_tables",
                4 => "stored",
                _ => "actor_id:too_many_actors",
            };
            let got = match out {
                IngestOutcome::Stored { .. } => "stored".to_string(),
                IngestOutcome::Rejected(r) => r.reason(),
                IngestOutcome::Duplicate => "duplicate".into(),
            };
            assert_eq!(got, want, "actor {actor}");
        }
        assert_eq!(store.tables().len(), 3);
        assert_eq!(store.rejected().get("env_id:too_many_tables"), Some(&1));
    }

    #[test]
    fn an_endless_episode_stays_within_capacity() {
        let capacity = 1000;
        let mut store = ReplayStore::new(capacity, IngestLimits::default());
        let steps = 64u32;
        for seq in 0..500u64 {
            let c = chunk(1, seq, 0, seq * u64::from(steps), steps, seq == 0, false);
            assert!(matches!(offer(&mut store, &c), IngestOutcome::Stored { .. }), "chunk {seq}");
            let table = &store.tables()[0];
            assert!(table.transitions() <= capacity + u64::from(steps), "{} transitions", table.transitions());
        }
        let table = &store.tables()[0];
        assert!(table.evicted_episodes() > 0);
        // Cut pieces end truncated at their last stored state, at most half the capacity long.
        assert!(table.episodes().iter().all(|e| e.steps() as u64 <= capacity / 2 + u64::from(steps)));
        assert!(table.complete_episodes() >= 1);
    }

    #[test]
    fn a_resent_chunk_is_a_duplicate_and_a_never_stored_one_is_out_of_order() {
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        for seq in [2u64, 3, 4, 7, 8] {
            offer(&mut store, &chunk(1, seq, 0, seq * 4, 4, seq == 2, false));
        }
        // 3 and 4 were stored: an actor re-sending them is told "duplicate".
        for seq in [3u64, 4, 8] {
            assert_eq!(offer(&mut store, &chunk(1, seq, 0, seq * 4, 4, false, false)), IngestOutcome::Duplicate);
        }
        // 1 is before the first: out of order. Receipts stop below the gap 5..=6.
        let out = offer(&mut store, &chunk(1, 1, 0, 4, 4, false, false));
        assert!(matches!(out, IngestOutcome::Rejected(ref r) if r.reason() == "sequence:out_of_order"));
        assert_eq!(store.progress(&Origin::Live, 1), Some((0, 4)));
        // 6 then 5 fill the gap, each as a piece of its own; the open episode goes on.
        for (seq, contiguous) in [(6u64, 4u64), (5, 8)] {
            let out = offer(&mut store, &chunk(1, seq, 0, seq * 4, 4, false, false));
            assert!(matches!(out, IngestOutcome::Stored { transitions: 3, .. }), "{seq}: {out:?}");
            assert_eq!(store.progress(&Origin::Live, 1), Some((0, contiguous)));
        }
        assert!(matches!(offer(&mut store, &chunk(1, 9, 0, 36, 4, false, false)), IngestOutcome::Stored { .. }));
        let joined = store.tables()[0].episodes().iter().find(|e| e.first_step == 28).map(|e| e.steps());
        assert_eq!(joined, Some(12), "7, 8 and 9 form one piece");
        let info = store.info();
        assert_eq!((info.duplicate_chunks, info.accepted_chunks, info.actors[0].sequence_gaps), (3, 8, 1));
    }
}
