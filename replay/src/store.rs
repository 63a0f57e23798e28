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
//! Sequence rules per actor (and origin), within one incarnation (the actor
//! process, `Chunk.incarnation`, schema 2). A sequence already handled
//! (stored, or rejected for its content) is a duplicate: dropped, counted —
//! an actor re-sends what was not confirmed, so after a lost reply or a
//! replay restart it may send chunks the replay already holds.
//! `seq > highest + 1` opens a gap (stored, counted); a later chunk inside a
//! remembered gap fills it: it is stored as an episode piece of its own (it
//! cannot join the episode that moved on). A sequence below the first one
//! seen is out of order (rejected). A new incarnation of a known actor is a
//! restarted actor process (stored, counted in `restarts`), and chunks of the
//! incarnations it replaced are refused (`incarnation:fenced`), as Kafka's
//! idempotent producer fences an older producer epoch. Schema 1 chunks carry
//! no incarnation: for them sequence 0 with an episode start is the restart.
//! [`ReplayStore::progress`] gives, per actor, the highest sequence below
//! which nothing is missing: receipts confirm no further, so an actor keeps
//! (and re-sends) every chunk of a gap.
//!
//! Shapes and tables. The first accepted chunk of an env id fixes its
//! `obs_dim` / `act_dim`; a chunk with other dims is refused naming the field.
//! δt is snapped to 1 µs by the caller ([`stride_proto::dt`]). A chunk for a
//! new (env, δt) opens a *pending* table, invisible to sampling and `Info`'s
//! table list and not counted against `limits.max_tables`; it becomes a table
//! once it holds a transition (a step whose next observation is known). At most
//! `limits.max_pending_tables` are pending (the least recently written one is
//! evicted, counted) and one live actor may open at most
//! `limits.max_tables_per_actor` tables, so a writer that floods new δts can
//! neither exhaust the table limit nor grow memory.
//!
//! # Layout
//! - [`Origin`] — where chunks come from (live, or a recording's run id).
//! - [`IngestOutcome`] — stored, duplicate or rejected.
//! - [`Progress`] — what a receipt for one actor may confirm.
//! - [`ReplayStore`] — tables, pending tables, env shapes, actors, counters.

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
    /// Stored (in a table, or in a pending one).
    Stored {
        /// Change in sampleable transitions of its table (before eviction).
        transitions: u64,
        /// The sequences this chunk skipped (a gap it opened), if any.
        gap: Option<(u64, u64)>,
    },
    /// An (origin, actor, incarnation, sequence) already handled: dropped.
    Duplicate,
    /// Refused; nothing was stored.
    Rejected(Rejection),
}

/// What a receipt for one actor may confirm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    /// Incarnations of this actor that replaced an earlier one.
    pub restarts: u64,
    /// The current incarnation's id (0 for schema 1 actors).
    pub incarnation: u64,
    /// The highest sequence below which nothing is missing.
    pub contiguous: u64,
}

/// Gaps remembered per actor; older ones are forgotten (a late chunk from a
/// forgotten gap then counts as a duplicate: dropped either way).
const MAX_GAPS_REMEMBERED: usize = 64;

/// Replaced incarnations remembered per actor, to fence them off.
const MAX_RETIRED_INCARNATIONS: usize = 16;

#[derive(Debug, Default, Clone)]
struct ActorState {
    /// The process now sending for this id (0: schema 1).
    incarnation: u64,
    /// Processes that sent for this id before it, newest last.
    retired: std::collections::VecDeque<u64>,
    highest_sequence: u64,
    /// First sequence stored in this incarnation of the actor.
    first_sequence: u64,
    /// Sequences never stored below `highest_sequence`: inclusive ranges.
    missing: std::collections::VecDeque<(u64, u64)>,
    chunks: u64,
    gaps: u64,
    restarts: u64,
    /// The episode this actor is writing.
    open: Option<OpenEpisode>,
    /// Steps of the actor's last finished episode, to size the next one.
    last_len: usize,
    /// Tables (pending or not) this actor opened, against its quota.
    tables_opened: usize,
}

#[derive(Debug, Clone)]
struct OpenEpisode {
    /// Its table, by key: a pending table moves when it becomes a table.
    key: TableKey,
    uid: u64,
    episode_id: u64,
    next_step: u64,
}

/// A key with chunks but no transition yet (single open steps only).
#[derive(Debug)]
struct PendingTable {
    table: Table,
    /// The store's write counter when it last took a chunk (for eviction).
    touched: u64,
}

/// Where a chunk's (env, δt) lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    Table(usize),
    Pending(usize),
}

/// How a chunk relates to its actor's sequence state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sequencing {
    /// Handled before: drop.
    Duplicate,
    /// Inside a remembered gap: a piece of its own.
    FillsGap,
    /// The next chunk of the stream; `restart` when it starts a new incarnation.
    Next { restart: bool },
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

/// Tables, actors' sequence state and ingest counters.
#[derive(Debug)]
pub struct ReplayStore {
    capacity_per_table: u64,
    limits: IngestLimits,
    tables: Vec<Table>,
    pending: Vec<PendingTable>,
    /// (obs_dim, act_dim) per env id, fixed by its first accepted chunk.
    shapes: HashMap<String, (u32, u32)>,
    actors: HashMap<(Origin, u32), ActorState>,
    rejected: BTreeMap<String, u64>,
    accepted_chunks: u64,
    duplicate_chunks: u64,
    inserted_transitions: u64,
    evicted_pending_tables: u64,
    next_uid: u64,
    writes: u64,
}

impl ReplayStore {
    /// An empty store whose tables each hold `capacity_per_table` transitions,
    /// taking chunks within `limits`.
    pub fn new(capacity_per_table: u64, limits: IngestLimits) -> Self {
        Self {
            capacity_per_table,
            limits,
            tables: Vec::new(),
            pending: Vec::new(),
            shapes: HashMap::new(),
            actors: HashMap::new(),
            rejected: BTreeMap::new(),
            accepted_chunks: 0,
            duplicate_chunks: 0,
            inserted_transitions: 0,
            evicted_pending_tables: 0,
            next_uid: 0,
            writes: 0,
        }
    }

    /// The tables, in the order they became tables (pending ones are not listed).
    pub fn tables(&self) -> &[Table] {
        &self.tables
    }

    /// (env, δt) keys with chunks but no transition yet.
    pub fn pending_tables(&self) -> impl Iterator<Item = &TableKey> {
        self.pending.iter().map(|p| p.table.key())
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
                if rejection.field != "sequence" && rejection.field != "incarnation" {
                    let m = &chunk.meta;
                    self.rejected_in_sequence(origin, m.actor_id, m.incarnation, m.sequence);
                }
                IngestOutcome::Rejected(rejection)
            }
        }
    }

    /// A known actor's chunk refused for its content is handled: not a gap
    /// to wait for, and a re-send of it is a duplicate.
    fn rejected_in_sequence(&mut self, origin: &Origin, actor_id: u32, incarnation: u64, sequence: u64) {
        let Some(actor) = self.actors.get_mut(&(origin.clone(), actor_id)) else { return };
        if actor.chunks == 0 || actor.incarnation != incarnation || sequence < actor.first_sequence {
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

    /// Per actor of `origin`: what a receipt may confirm.
    pub fn progress(&self, origin: &Origin, actor_id: u32) -> Option<Progress> {
        let actor = self.actors.get(&(origin.clone(), actor_id))?;
        let contiguous = actor.missing.front().map_or(actor.highest_sequence, |&(lo, _)| lo.saturating_sub(1));
        Some(Progress { restarts: actor.restarts, incarnation: actor.incarnation, contiguous })
    }

    /// Counts a refusal that concerns no chunk (e.g. an unauthenticated call).
    pub fn count_reason(&mut self, reason: &str) {
        *self.rejected.entry(reason.to_owned()).or_insert(0) += 1;
    }

    /// Counts a chunk refused before it could be viewed (layout errors); its
    /// sequence (from the header) is handled like any refused chunk's.
    pub fn count_rejection(
        &mut self,
        origin: &Origin,
        actor_id: u32,
        incarnation: u64,
        sequence: u64,
        rejection: &Rejection,
    ) {
        *self.rejected.entry(rejection.reason()).or_insert(0) += 1;
        self.rejected_in_sequence(origin, actor_id, incarnation, sequence);
    }

    /// Where the chunk stands in its actor's stream; refuses stale processes
    /// and chunks from before the first one seen.
    fn sequencing(&self, actor: Option<&ActorState>, chunk: &ChunkView<'_>) -> Result<Sequencing, Rejection> {
        let m = &chunk.meta;
        let Some(actor) = actor.filter(|a| a.chunks > 0) else {
            return Ok(Sequencing::Next { restart: false });
        };
        if m.incarnation != 0 && actor.retired.contains(&m.incarnation) {
            return Err(Rejection::new(
                "incarnation",
                "fenced",
                format!(
                    "actor {} incarnation {:#x} was replaced by {:#x}: a stale process",
                    m.actor_id, m.incarnation, actor.incarnation
                ),
            ));
        }
        // Schema 2 names the process; schema 1 can only guess a restart from
        // a sequence that starts over with a new episode.
        let restart = if m.incarnation != 0 || actor.incarnation != 0 {
            m.incarnation != actor.incarnation
        } else {
            m.sequence == 0 && m.flags.episode_start() && actor.highest_sequence > 0
        };
        if restart {
            return Ok(Sequencing::Next { restart: true });
        }
        if m.sequence == actor.highest_sequence {
            return Ok(Sequencing::Duplicate);
        }
        if m.sequence < actor.highest_sequence {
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
                return Ok(Sequencing::Duplicate);
            }
            return Ok(Sequencing::FillsGap);
        }
        Ok(Sequencing::Next { restart: false })
    }

    /// The env's shape is the first accepted chunk's.
    fn check_shape(&self, chunk: &ChunkView<'_>) -> Result<(), Rejection> {
        let m = &chunk.meta;
        let Some(&(obs_dim, act_dim)) = self.shapes.get(&m.env_id) else { return Ok(()) };
        for (field, have, got) in [("obs_dim", obs_dim, m.obs_dim), ("act_dim", act_dim, m.act_dim)] {
            if have != got {
                return Err(Rejection::new(
                    field,
                    "mismatch",
                    format!("env {} has {field} {have} (fixed by its first chunk), chunk has {got}", m.env_id),
                ));
            }
        }
        Ok(())
    }

    fn find_slot(&self, key: &TableKey) -> Option<Slot> {
        if let Some(i) = self.tables.iter().position(|t| t.key() == key) {
            return Some(Slot::Table(i));
        }
        self.pending.iter().position(|p| p.table.key() == key).map(Slot::Pending)
    }

    fn table_mut(&mut self, slot: Slot) -> &mut Table {
        match slot {
            Slot::Table(i) => &mut self.tables[i],
            Slot::Pending(i) => &mut self.pending[i].table,
        }
    }

    /// Checks that a new (env, δt) may open a pending table.
    fn may_open_table(&self, origin: &Origin, actor: Option<&ActorState>, key: &TableKey) -> Result<(), Rejection> {
        if self.tables.len() >= self.limits.max_tables {
            return Err(Rejection::new(
                "env_id",
                "too_many_tables",
                format!(
                    "a new table {} would be one more than limits.max_tables = {}",
                    key.topic(),
                    self.limits.max_tables
                ),
            ));
        }
        // Recordings were checked when they were written live.
        if *origin == Origin::Live
            && let Some(actor) = actor
            && actor.tables_opened >= self.limits.max_tables_per_actor
        {
            return Err(Rejection::new(
                "dt",
                "actor_table_quota",
                format!(
                    "actor opened {} tables already (limits.max_tables_per_actor); {} refused",
                    actor.tables_opened,
                    key.topic()
                ),
            ));
        }
        Ok(())
    }

    /// Opens a pending table for `key`, evicting the least recently written
    /// pending table beyond `limits.max_pending_tables`.
    fn open_pending(&mut self, key: TableKey, obs_dim: usize, act_dim: usize) -> Slot {
        if self.pending.len() >= self.limits.max_pending_tables
            && let Some(oldest) = (0..self.pending.len()).min_by_key(|&i| self.pending[i].touched)
        {
            let evicted = self.pending.remove(oldest);
            self.evicted_pending_tables += 1;
            tracing::warn!(
                table = %evicted.table.key().topic(),
                transitions = evicted.table.transitions(),
                "pending table evicted: it got no transition while newer δts arrived (limits.max_pending_tables)"
            );
        }
        self.pending.push(PendingTable {
            table: Table::new(key, obs_dim, act_dim, self.capacity_per_table),
            touched: self.writes,
        });
        Slot::Pending(self.pending.len() - 1)
    }

    fn try_ingest(&mut self, origin: &Origin, chunk: &ChunkView<'_>) -> Result<IngestOutcome, Rejection> {
        validate_chunk(chunk)?;
        let m = &chunk.meta;
        self.limits.check(&m.env_id, m.dt, m.obs_dim, m.act_dim, m.step_count)?;
        self.check_shape(chunk)?;
        let key = TableKey::new(&m.env_id, m.dt);
        let existing = self.find_slot(&key);
        let actor_key = (origin.clone(), m.actor_id);
        let known_actor = self.actors.get(&actor_key);
        if known_actor.is_none() && self.actors.len() >= self.limits.max_actors {
            return Err(Rejection::new(
                "actor_id",
                "too_many_actors",
                format!("the replay tracks {} actors already (limits.max_actors)", self.actors.len()),
            ));
        }
        let sequencing = self.sequencing(known_actor, chunk)?;
        if sequencing == Sequencing::Duplicate {
            self.duplicate_chunks += 1;
            return Ok(IngestOutcome::Duplicate);
        }
        if existing.is_none() {
            self.may_open_table(origin, known_actor, &key)?;
        }
        // Every check passed: from here on the chunk is stored.
        self.shapes.entry(m.env_id.clone()).or_insert((m.obs_dim, m.act_dim));
        self.writes += 1;
        let slot = match existing {
            Some(slot) => slot,
            None => {
                self.actors.entry(actor_key.clone()).or_default().tables_opened += 1;
                self.open_pending(key.clone(), m.obs_dim as usize, m.act_dim as usize)
            }
        };
        if let Slot::Pending(i) = slot {
            self.pending[i].touched = self.writes;
        }
        let cut = self.limits.episode_cut(self.capacity_per_table);
        let (added, gap) = if sequencing == Sequencing::FillsGap {
            let actor = self.actors.get_mut(&actor_key).expect("known: it has a gap");
            remove_missing(&mut actor.missing, m.sequence);
            actor.chunks += 1;
            self.accepted_chunks += 1;
            // A piece of its own: the actor's open episode has moved on.
            let uid = self.next_uid;
            self.next_uid += 1;
            let table = self.table_mut(slot);
            let before = table.transitions();
            table.open_episode(uid, chunk, 0);
            if !m.flags.ends_episode()
                && let Some(pos) = table.position(uid)
            {
                table.abandon(pos);
            }
            (table.transitions().saturating_sub(before), None)
        } else {
            let restart = sequencing == (Sequencing::Next { restart: true });
            self.store_next(&actor_key, slot, chunk, restart, cut)
        };
        self.inserted_transitions += added;
        // Storing may have moved another pending table: find this one again.
        let slot = self.find_slot(&key).expect("the chunk's table exists");
        self.table_mut(slot).evict_to_capacity();
        self.promote(slot);
        Ok(IngestOutcome::Stored { transitions: added, gap })
    }

    /// Stores the next chunk of an actor's stream (or the first of a new
    /// incarnation); returns the new transitions and the gap it opened.
    fn store_next(
        &mut self,
        actor_key: &(Origin, u32),
        slot: Slot,
        chunk: &ChunkView<'_>,
        restart: bool,
        cut: u64,
    ) -> (u64, Option<(u64, u64)>) {
        let m = &chunk.meta;
        let mut actor = self.actors.remove(actor_key).unwrap_or_default();
        if actor.chunks == 0 || restart {
            if actor.chunks > 0 {
                actor.restarts += 1;
                if actor.incarnation != 0 {
                    actor.retired.push_back(actor.incarnation);
                    if actor.retired.len() > MAX_RETIRED_INCARNATIONS {
                        actor.retired.pop_front();
                    }
                }
            }
            actor.incarnation = m.incarnation;
            actor.first_sequence = m.sequence;
            actor.highest_sequence = m.sequence;
            actor.missing.clear();
        }
        let mut gap = None;
        if m.sequence > actor.highest_sequence + 1 {
            actor.gaps += 1;
            gap = Some((actor.highest_sequence + 1, m.sequence - 1));
            push_missing(&mut actor.missing, (actor.highest_sequence + 1, m.sequence - 1));
        }
        actor.highest_sequence = m.sequence;
        actor.chunks += 1;
        self.accepted_chunks += 1;

        let key = self.table_mut(slot).key().clone();
        let continues = actor.open.as_ref().is_some_and(|open| {
            !m.flags.episode_start()
                && open.key == key
                && open.episode_id == m.episode_id
                && open.next_step == m.first_step
        });
        let before = self.table_mut(slot).transitions();
        // An episode at the cut length is ended below like a stale one.
        let position = if continues {
            let uid = actor.open.as_ref().map(|o| o.uid).expect("continues");
            let table = self.table_mut(slot);
            table.position(uid).filter(|&pos| (table.episodes()[pos].steps() as u64) < cut)
        } else {
            None
        };
        match position {
            Some(pos) => self.table_mut(slot).append(pos, chunk),
            None => {
                // A new episode, or one whose start (or middle) never arrived.
                if let Some(stale) = actor.open.take()
                    && let Some(stale_slot) = self.find_slot(&stale.key)
                {
                    let table = self.table_mut(stale_slot);
                    if let Some(pos) = table.position(stale.uid) {
                        table.abandon(pos);
                    }
                    if stale_slot != slot {
                        self.promote(stale_slot);
                    }
                }
                let uid = self.next_uid;
                self.next_uid += 1;
                // `promote` above may have moved this chunk's pending table.
                let slot_now = self.find_slot(&key).expect("the chunk's table exists");
                let last_len = actor.last_len;
                self.table_mut(slot_now).open_episode(uid, chunk, last_len);
                actor.open =
                    Some(OpenEpisode { key: key.clone(), uid, episode_id: m.episode_id, next_step: m.first_step });
            }
        }
        let slot = self.find_slot(&key).expect("the chunk's table exists");
        let open = actor.open.as_mut().expect("set above");
        open.next_step = m.first_step + u64::from(m.step_count);
        let uid = open.uid;
        let table = self.table_mut(slot);
        if m.flags.ends_episode() {
            actor.last_len = table.position(uid).map(|p| table.episodes()[p].steps()).unwrap_or(0);
            actor.open = None;
        }
        let added = table.transitions().saturating_sub(before);
        self.actors.insert(actor_key.clone(), actor);
        (added, gap)
    }

    /// A pending table that holds a transition becomes a table, if the limit
    /// has room (otherwise it stays pending).
    fn promote(&mut self, slot: Slot) {
        let Slot::Pending(i) = slot else { return };
        let Some(pending) = self.pending.get(i) else { return };
        if pending.table.transitions() == 0 || self.tables.len() >= self.limits.max_tables {
            return;
        }
        let pending = self.pending.remove(i);
        tracing::info!(table = %pending.table.key().topic(), "new table");
        self.tables.push(pending.table);
    }

    /// A snapshot for `Info`.
    pub fn info(&self) -> pb::ReplayInfo {
        let tables = self
            .tables
            .iter()
            .map(|t| pb::TableInfo {
                env_id: t.key().env_id.clone(),
                dt: t.key().dt_seconds(),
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
                incarnation: a.incarnation,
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
            pending_tables: self
                .pending
                .iter()
                .map(|p| pb::TableRef { env_id: p.table.key().env_id.clone(), dt: p.table.key().dt_seconds() })
                .collect(),
            evicted_pending_tables: self.evicted_pending_tables,
            // Service-level counters, filled in by the gRPC front end.
            ..pb::ReplayInfo::default()
        }
    }

    /// Bytes held by all tables, pending ones included.
    pub fn memory_bytes(&self) -> usize {
        self.tables.iter().chain(self.pending.iter().map(|p| &p.table)).map(Table::memory_bytes).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::EpisodeEnd;
    use rand::{Rng, SeedableRng};
    use stride_proto::chunk_layout::CHUNK_SCHEMA_VERSION;
    use stride_proto::pb::Chunk;

    fn chunk(actor: u32, seq: u64, episode: u64, first_step: u64, steps: u32, start: bool, end: bool) -> Chunk {
        let s = steps as usize;
        Chunk {
            schema_version: CHUNK_SCHEMA_VERSION,
            incarnation: 1,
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
            episode_record: Vec::new(),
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

    /// `chunk` from another process of the same actor id.
    fn from_incarnation(incarnation: u64, c: Chunk) -> Chunk {
        Chunk { incarnation, ..c }
    }

    #[test]
    fn a_restarted_actor_is_a_new_incarnation_and_the_old_one_is_fenced() {
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        offer(&mut store, &chunk(1, 0, 0, 0, 4, true, false));
        offer(&mut store, &chunk(1, 1, 0, 4, 4, false, false));
        // The process restarts: a new incarnation, counters start over.
        let restarted = from_incarnation(2, chunk(1, 0, 0, 0, 4, true, false));
        assert!(matches!(offer(&mut store, &restarted), IngestOutcome::Stored { .. }));
        let info = store.info();
        assert_eq!((info.actors[0].restarts, info.actors[0].highest_sequence, info.actors[0].incarnation), (1, 0, 2));
        // The unfinished episode of the first incarnation is kept, cut at its last state.
        assert_eq!(store.tables()[0].episode_count(), 2);
        // A late chunk of the replaced process is refused, not stored.
        let stale = offer(&mut store, &chunk(1, 2, 0, 8, 4, false, false));
        assert!(matches!(stale, IngestOutcome::Rejected(ref r) if r.reason() == "incarnation:fenced"), "{stale:?}");
        // The new process's re-send is a duplicate.
        assert_eq!(offer(&mut store, &restarted), IngestOutcome::Duplicate);
        assert_eq!(store.tables()[0].transitions(), 7 + 3);
        assert_eq!(store.progress(&Origin::Live, 1).map(|p| p.incarnation), Some(2));
    }

    #[test]
    fn a_resent_first_chunk_after_a_refused_one_is_a_duplicate() {
        // Issue 19's sequence: chunk 0, chunk 1 refused (NaN reward), chunk 0 again.
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        assert!(matches!(offer(&mut store, &chunk(1, 0, 0, 0, 4, true, false)), IngestOutcome::Stored { .. }));
        let mut bad = chunk(1, 1, 0, 4, 4, false, false);
        bad.reward[2] = f32::NAN;
        assert!(matches!(offer(&mut store, &bad), IngestOutcome::Rejected(ref r) if r.reason() == "reward:non_finite"));
        assert_eq!(offer(&mut store, &chunk(1, 0, 0, 0, 4, true, false)), IngestOutcome::Duplicate);
        assert_eq!((store.tables()[0].transitions(), store.info().duplicate_chunks), (3, 1));
        // A lost reply: 2 and 3 arrive, then the client sends 2 and 3 again.
        for seq in [2u64, 3, 2, 3] {
            offer(&mut store, &chunk(1, seq, 0, seq * 4, 4, false, false));
        }
        let info = store.info();
        assert_eq!((info.accepted_chunks, info.duplicate_chunks, info.actors[0].restarts), (3, 3, 0));
    }

    #[test]
    fn a_new_incarnation_whose_first_sequence_equals_the_old_highest_is_stored() {
        // The old process got only chunk 0 out; the new one's chunk 0 is new data.
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        offer(&mut store, &chunk(1, 0, 0, 0, 4, true, false));
        let out = offer(&mut store, &from_incarnation(9, chunk(1, 0, 0, 0, 4, true, true)));
        assert!(matches!(out, IngestOutcome::Stored { .. }), "{out:?}");
        assert_eq!(store.tables()[0].episode_count(), 2);
    }

    #[test]
    fn schema_1_chunks_keep_the_sequence_rule_for_restarts() {
        let v1 = |c: Chunk| Chunk { schema_version: 1, incarnation: 0, ..c };
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        offer(&mut store, &v1(chunk(1, 0, 0, 0, 4, true, false)));
        offer(&mut store, &v1(chunk(1, 1, 0, 4, 4, false, false)));
        // Sequence 0 with an episode start again: a restart.
        assert!(matches!(offer(&mut store, &v1(chunk(1, 0, 0, 0, 4, true, false))), IngestOutcome::Stored { .. }));
        assert_eq!(store.info().actors[0].restarts, 1);
        offer(&mut store, &v1(chunk(1, 1, 0, 4, 4, false, false)));
        let stale = offer(&mut store, &v1(chunk(1, 0, 0, 8, 4, false, false)));
        assert_eq!(stale, IngestOutcome::Duplicate);
        assert_eq!(store.tables()[0].transitions(), 7 + 7, "two open 8-step episodes, nothing more");
    }

    #[test]
    fn an_env_id_has_one_shape() {
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        offer(&mut store, &chunk(1, 0, 0, 0, 4, true, true));
        // Another δt of the same env with other dims: refused, no table opened.
        let mut odd = chunk(2, 0, 0, 0, 4, true, true);
        odd.dt = 0.02;
        odd.obs_dim = 4;
        odd.obs = vec![0.1; 16];
        odd.final_obs = vec![0.3; 4];
        let out = offer(&mut store, &odd);
        assert!(matches!(out, IngestOutcome::Rejected(ref r) if r.reason() == "obs_dim:mismatch"), "{out:?}");
        assert_eq!((store.tables().len(), store.pending_tables().count()), (1, 0));
        let mut wide = chunk(3, 0, 0, 0, 4, true, true);
        wide.act_dim = 2;
        wide.act = vec![0.2; 8];
        let out = offer(&mut store, &wide);
        assert!(matches!(out, IngestOutcome::Rejected(ref r) if r.reason() == "act_dim:mismatch"), "{out:?}");
        assert_eq!(store.rejected().values().sum::<u64>(), 2);
    }

    #[test]
    fn a_flood_of_new_dts_cannot_lock_out_a_real_actor() {
        // 2 000 hostile chunks: random actors at random δts, one step each, never continued.
        let limits = IngestLimits::default();
        let mut store = ReplayStore::new(1000, limits.clone());
        let mut rng = rand::rngs::StdRng::seed_from_u64(19);
        for i in 0..2000u32 {
            let mut c = chunk(rng.random_range(0..500), rng.random_range(0..4), 0, 0, 1, true, false);
            c.dt = rng.random_range(0.001..1.0);
            c.incarnation = u64::from(i) + 1;
            offer(&mut store, &c);
        }
        let info = store.info();
        assert!(store.tables().is_empty(), "no hostile key became a table");
        assert!(info.pending_tables.len() <= limits.max_pending_tables);
        assert!(info.evicted_pending_tables >= 2000 - limits.max_pending_tables as u64 - 500);
        // A real actor at a new δt: its finished episode makes a table.
        let mut real = chunk(4000, 0, 0, 0, 8, true, true);
        real.dt = 0.0125;
        assert!(matches!(offer(&mut store, &real), IngestOutcome::Stored { .. }));
        assert_eq!(store.tables().len(), 1);
        assert_eq!(store.tables()[0].key().dt_seconds(), 0.0125);
        assert_eq!(store.tables()[0].transitions(), 8);
    }

    #[test]
    fn one_actor_cannot_open_more_than_its_quota_of_tables() {
        let limits = IngestLimits { max_tables_per_actor: 3, ..IngestLimits::default() };
        let mut store = ReplayStore::new(1000, limits);
        let reasons: Vec<String> = (0..5u64)
            .map(|seq| {
                let mut c = chunk(1, seq, seq, 0, 4, true, true);
                c.dt = 0.01 * (seq + 1) as f64;
                match offer(&mut store, &c) {
                    IngestOutcome::Stored { .. } => "stored".into(),
                    IngestOutcome::Rejected(r) => r.reason(),
                    IngestOutcome::Duplicate => "duplicate".into(),
                }
            })
            .collect();
        assert_eq!(reasons, ["stored", "stored", "stored", "dt:actor_table_quota", "dt:actor_table_quota"]);
        // Another actor is not held to the first one's quota.
        let mut other = chunk(2, 0, 0, 0, 4, true, true);
        other.dt = 0.07;
        assert!(matches!(offer(&mut store, &other), IngestOutcome::Stored { .. }));
        assert_eq!(store.tables().len(), 4);
    }

    #[test]
    fn a_key_becomes_a_table_with_its_first_transition() {
        let mut store = ReplayStore::new(1000, IngestLimits::default());
        offer(&mut store, &chunk(1, 0, 0, 0, 1, true, false));
        assert!(store.tables().is_empty());
        assert_eq!(store.pending_tables().count(), 1);
        assert_eq!(store.info().pending_tables.len(), 1);
        offer(&mut store, &chunk(1, 1, 0, 1, 4, false, false));
        assert_eq!((store.tables().len(), store.pending_tables().count()), (1, 0));
        assert_eq!(store.tables()[0].transitions(), 4, "the open episode moved with its table");
        offer(&mut store, &chunk(1, 2, 0, 5, 4, false, true));
        assert_eq!(store.tables()[0].transitions(), 9);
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
        assert_eq!(store.progress(&Origin::Live, 1).map(|p| (p.restarts, p.contiguous)), Some((0, 4)));
        // 6 then 5 fill the gap, each as a piece of its own; the open episode goes on.
        for (seq, contiguous) in [(6u64, 4u64), (5, 8)] {
            let out = offer(&mut store, &chunk(1, seq, 0, seq * 4, 4, false, false));
            assert!(matches!(out, IngestOutcome::Stored { transitions: 3, .. }), "{seq}: {out:?}");
            assert_eq!(store.progress(&Origin::Live, 1).map(|p| (p.restarts, p.contiguous)), Some((0, contiguous)));
        }
        assert!(matches!(offer(&mut store, &chunk(1, 9, 0, 36, 4, false, false)), IngestOutcome::Stored { .. }));
        let joined = store.tables()[0].episodes().iter().find(|e| e.first_step == 28).map(|e| e.steps());
        assert_eq!(joined, Some(12), "7, 8 and 9 form one piece");
        let info = store.info();
        assert_eq!((info.duplicate_chunks, info.accepted_chunks, info.actors[0].sequence_gaps), (3, 8, 1));
    }
}
