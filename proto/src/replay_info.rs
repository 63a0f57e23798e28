//! Several replay shards' `Info` as one replay's.
//!
//! A sharded replay is one dataset held by several processes; whoever reports
//! on it or plans over it (`stride run`'s progress and summary, `stride info`,
//! the learner's sampling plan) sees the tables of one `(env, δt)` on several
//! shards as one table, its counts added up, through this one merge.
//!
//! # Layout
//! - [`merge_shards`] — every shard's `Info` as one.
//! - [`merge_limits`] — the bounds every shard applies, as one (the tightest of each).

use crate::pb;
use crate::sample_plan::SampleLimits;
use crate::table_key::TableKey;

/// Every shard's `Info` as one replay's: tables of one `(env, δt)` added up
/// (in first-seen order), actors listed, rejections summed by reason, counters
/// summed, and the tightest bounds of all.
pub fn merge_shards<'a>(infos: impl IntoIterator<Item = &'a pb::ReplayInfo>) -> pb::ReplayInfo {
    let infos: Vec<&pb::ReplayInfo> = infos.into_iter().collect();
    let mut merged = pb::ReplayInfo::default();
    for info in &infos {
        for t in &info.tables {
            let key = TableKey::new(&t.env_id, t.dt);
            match merged.tables.iter_mut().find(|m| TableKey::new(&m.env_id, m.dt) == key) {
                Some(m) => {
                    m.transitions += t.transitions;
                    m.episodes += t.episodes;
                    m.complete_episodes += t.complete_episodes;
                    m.evicted_episodes += t.evicted_episodes;
                    m.capacity_transitions += t.capacity_transitions;
                }
                None => merged.tables.push(t.clone()),
            }
        }
        merged.actors.extend(info.actors.iter().cloned());
        for r in &info.rejected {
            match merged.rejected.iter_mut().find(|m| m.reason == r.reason) {
                Some(m) => m.count += r.count,
                None => merged.rejected.push(r.clone()),
            }
        }
        for p in &info.pending_tables {
            if !merged.pending_tables.iter().any(|m| TableKey::new(&m.env_id, m.dt) == TableKey::new(&p.env_id, p.dt)) {
                merged.pending_tables.push(p.clone());
            }
        }
        merged.accepted_chunks += info.accepted_chunks;
        merged.duplicate_chunks += info.duplicate_chunks;
        merged.samples_served += info.samples_served;
        merged.inserted_transitions += info.inserted_transitions;
        merged.replay_restarts += info.replay_restarts;
        merged.resumed_chunks += info.resumed_chunks;
        merged.evicted_pending_tables += info.evicted_pending_tables;
    }
    merged.limits = Some(merge_limits(infos.iter().copied()).into());
    merged
}

/// The bounds of all shards as one: the smallest batch and n limits, the
/// largest minimum size. A replay too old to report its bounds counts as
/// unbounded (it still refuses what it cannot serve).
pub fn merge_limits<'a>(infos: impl IntoIterator<Item = &'a pb::ReplayInfo>) -> SampleLimits {
    let mut limits = SampleLimits { max_batch_size: u32::MAX, max_n: u32::MAX, min_size: 1 };
    for own in infos.into_iter().filter_map(|i| SampleLimits::from_wire(i.limits.as_ref())) {
        limits.max_batch_size = limits.max_batch_size.min(own.max_batch_size);
        limits.max_n = limits.max_n.min(own.max_n);
        limits.min_size = limits.min_size.max(own.min_size);
    }
    limits
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(dt: f64, transitions: u64) -> pb::TableInfo {
        pb::TableInfo { env_id: "pendulum".into(), dt, transitions, episodes: 1, ..Default::default() }
    }

    #[test]
    fn one_table_on_two_shards_is_one_table_and_the_tightest_bounds_hold() {
        let bounds = |max_n, min_size| Some(pb::SampleLimits { max_batch_size: 512, max_n, min_size });
        let a = pb::ReplayInfo {
            tables: vec![table(0.02, 100), table(0.01, 50)],
            accepted_chunks: 3,
            limits: bounds(64, 10),
            ..Default::default()
        };
        // δt float noise is the same table.
        let b = pb::ReplayInfo {
            tables: vec![table(0.02 + 1e-12, 30)],
            accepted_chunks: 4,
            limits: bounds(16, 100),
            ..Default::default()
        };
        let old = pb::ReplayInfo { tables: vec![table(0.005, 7)], ..Default::default() };
        let merged = merge_shards([&a, &b, &old]);
        let tables: Vec<(f64, u64, u64)> = merged.tables.iter().map(|t| (t.dt, t.transitions, t.episodes)).collect();
        assert_eq!(tables, vec![(0.02, 130, 2), (0.01, 50, 1), (0.005, 7, 1)]);
        assert_eq!(merged.accepted_chunks, 7);
        assert_eq!(merged.limits, Some(pb::SampleLimits { max_batch_size: 512, max_n: 16, min_size: 100 }));
    }
}
