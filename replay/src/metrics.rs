//! The replay's Prometheus endpoint: `GET /metrics` in the OpenMetrics text
//! format (`prometheus-client`), rendered at each scrape from the same
//! counters `Info` reports, so the two never disagree and nothing is counted
//! twice. The HTTP endpoint is `stride_service::ops_ports`.
//!
//! | metric | type | labels |
//! |---|---|---|
//! | `stride_replay_accepted_chunks_total` | counter | |
//! | `stride_replay_duplicate_chunks_total` | counter | |
//! | `stride_replay_inserted_transitions_total` | counter | |
//! | `stride_replay_rejected_chunks_total` | counter | `reason` (`field:kind`) |
//! | `stride_replay_samples_served_total` | counter | |
//! | `stride_replay_restarts_total` | counter | |
//! | `stride_replay_table_transitions` | gauge | `env`, `dt` |
//! | `stride_replay_table_episodes` | gauge | `env`, `dt` |
//! | `stride_replay_actor_highest_sequence` | gauge | `actor` |
//!
//! # Layout
//! - [`render`] — the exposition of one `Info` snapshot.

use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use stride_proto::pb::ReplayInfo;

type Labels = Vec<(&'static str, String)>;

fn counter(registry: &mut Registry, name: &str, help: &str, value: u64) {
    let c: Counter = Counter::default();
    c.inc_by(value);
    registry.register(name, help, c);
}

/// The OpenMetrics text of `info`.
pub fn render(info: &ReplayInfo) -> String {
    let mut registry = Registry::with_prefix("stride_replay");
    counter(&mut registry, "accepted_chunks", "Chunks stored (live and resumed)", info.accepted_chunks);
    counter(&mut registry, "duplicate_chunks", "Chunks dropped as already stored (re-sent)", info.duplicate_chunks);
    counter(&mut registry, "inserted_transitions", "Transitions stored", info.inserted_transitions);
    counter(&mut registry, "samples_served", "Batch rows served", info.samples_served);
    counter(&mut registry, "restarts", "Earlier runs of this replay resumed from its recording", info.replay_restarts);
    let rejected = Family::<Labels, Counter>::default();
    for r in &info.rejected {
        rejected.get_or_create(&vec![("reason", r.reason.clone())]).inc_by(r.count);
    }
    registry.register("rejected_chunks", "Chunks refused, by reason (field:kind)", rejected);
    let transitions = Family::<Labels, Gauge>::default();
    let episodes = Family::<Labels, Gauge>::default();
    for t in &info.tables {
        let labels = vec![("env", t.env_id.clone()), ("dt", t.dt.to_string())];
        transitions.get_or_create(&labels).set(i64::try_from(t.transitions).unwrap_or(i64::MAX));
        episodes.get_or_create(&labels).set(i64::try_from(t.episodes).unwrap_or(i64::MAX));
    }
    registry.register("table_transitions", "Transitions held per (env, δt) table", transitions);
    registry.register("table_episodes", "Episodes held per (env, δt) table", episodes);
    let sequence = Family::<Labels, Gauge>::default();
    for a in &info.actors {
        sequence
            .get_or_create(&vec![("actor", a.actor_id.to_string())])
            .set(i64::try_from(a.highest_sequence).unwrap_or(i64::MAX));
    }
    registry.register("actor_highest_sequence", "Highest chunk sequence stored per actor", sequence);
    let mut out = String::new();
    // Writing into a String cannot fail.
    let _ = encode(&mut out, &registry);
    out
}
