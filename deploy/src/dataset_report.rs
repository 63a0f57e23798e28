//! What `stride inspect` and `stride experiment` say about a dataset: MCAP
//! files loaded through the replay's own ingest (so the numbers are what a
//! replay would serve), summarised per table, and the provenance its episode
//! records carry, summarised per actor process.
//!
//! # Layout
//! - [`load`], [`load_into`] — files into a fresh store.
//! - [`Provenance`] — the episode records of the stored episodes, per source.
//! - [`report`], [`provenance_report`] — the text `stride inspect` prints.

use std::fmt::Write as _;

use stride_proto::ChunkView;
use stride_proto::episode_record::{EpisodeRecord, Source};
use stride_replay::dataset::{self, LoadStats};
use stride_replay::{IngestOutcome, ReplayStore};

/// Loads the datasets into a fresh store.
/// Files that are not stride recordings are errors, or skipped if `skip_bad`.
pub fn load(patterns: &[String], skip_bad: bool) -> anyhow::Result<(ReplayStore, LoadStats, u64, Provenance)> {
    load_into(patterns, skip_bad, u64::MAX)
}

/// [`load`] into tables of `capacity_per_table` transitions, as a replay with
/// that capacity would hold them (older whole episodes evicted).
pub fn load_into(
    patterns: &[String],
    skip_bad: bool,
    capacity_per_table: u64,
) -> anyhow::Result<(ReplayStore, LoadStats, u64, Provenance)> {
    let mut store = ReplayStore::new(capacity_per_table, stride_replay::ingest_limits::IngestLimits::default());
    let mut stats = LoadStats::default();
    let mut rejected = 0u64;
    let mut provenance = Provenance::default();
    dataset::load_files(patterns, skip_bad, &mut stats, |origin, chunk| {
        let accepted = match ChunkView::from_proto(chunk) {
            Ok(view) => !matches!(store.ingest(origin, &view), IngestOutcome::Rejected(_)),
            Err(_) => false,
        };
        rejected += u64::from(!accepted);
        // Only records of stored chunks: a refused chunk's record is not the dataset's.
        if accepted && chunk.episode_start {
            provenance.add(chunk.actor_id, chunk.incarnation, &chunk.episode_record);
        }
    })?;
    Ok((store, stats, rejected, provenance))
}

/// The episode records of a dataset, per actor process.
#[derive(Debug, Default)]
pub struct Provenance {
    /// One entry per actor process (actor id, incarnation): its source and its episodes' records.
    pub sources: Vec<SourceEpisodes>,
    /// Episodes stored without a record (recorded by a schema 1 or 2 actor).
    pub without_record: u64,
}

/// One actor process's episodes.
#[derive(Debug)]
pub struct SourceEpisodes {
    /// The chunks' actor id.
    pub actor_id: u32,
    /// The chunks' incarnation.
    pub incarnation: u64,
    /// The source of its first record.
    pub source: Source,
    /// Every record, in file order.
    pub records: Vec<EpisodeRecord>,
    /// Records whose source differs from `source` (none in a healthy recording).
    pub changed_source: u64,
}

impl Provenance {
    fn add(&mut self, actor_id: u32, incarnation: u64, record: &[u8]) {
        // The replay's ingest refused a chunk whose record does not parse, so
        // a stored one parses; an empty one is an older actor's.
        let Some(record) = (!record.is_empty()).then(|| EpisodeRecord::parse(record).ok()).flatten() else {
            self.without_record += 1;
            return;
        };
        match self.sources.iter_mut().find(|s| s.actor_id == actor_id && s.incarnation == incarnation) {
            Some(entry) => {
                entry.changed_source += u64::from(record.source != entry.source);
                entry.records.push(record);
            }
            None => self.sources.push(SourceEpisodes {
                actor_id,
                incarnation,
                source: record.source.clone(),
                records: vec![record],
                changed_source: 0,
            }),
        }
    }
}

/// The provenance part of `stride inspect`: per actor process, what made its
/// episodes; with `all_records`, every episode record as a JSON line.
pub fn provenance_report(provenance: &Provenance, all_records: bool) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "\nprovenance: {} actor process(es), {} episode(s) without a record",
        provenance.sources.len(),
        provenance.without_record
    );
    for entry in &provenance.sources {
        let s = &entry.source;
        let env = &s.env;
        let packages: Vec<String> = env.packages.iter().map(|(k, v)| format!("{k} {v}")).collect();
        let _ = writeln!(
            out,
            "actor {} (incarnation {:#x}): {} episode(s), stride {} ({})",
            entry.actor_id,
            entry.incarnation,
            entry.records.len(),
            s.stride_version,
            s.stride_commit
        );
        let _ = writeln!(
            out,
            "  env {} = {} `{}`, dt {} s, frame skip {}, simulator timestep {}, {} steps per episode{}",
            env.env_id,
            env.simulator,
            env.name,
            env.dt,
            env.frame_skip.map_or("-".to_owned(), |f| f.to_string()),
            env.sim_timestep.map_or("-".to_owned(), |t| format!("{t} s")),
            env.max_episode_steps,
            env.kwargs.as_ref().map_or(String::new(), |k| format!(", kwargs {k}")),
        );
        if !packages.is_empty() {
            let _ = writeln!(out, "  packages: {}", packages.join(", "));
        }
        let _ = writeln!(out, "  behaviour: {} {}", s.behaviour.kind, s.behaviour.settings);
        let first = entry.records.first().map(|r| &r.episode);
        let last = entry.records.last().map(|r| &r.episode);
        if let (Some(first), Some(last)) = (first, last) {
            let _ = writeln!(
                out,
                "  episodes {}..={}, the first: seed {}, task {}, reset state {}",
                first.index,
                last.index,
                first.seed.map_or("-".to_owned(), |s| s.to_string()),
                first.task.as_ref().map_or("-".to_owned(), ToString::to_string),
                first.reset_state.as_ref().map_or("-".to_owned(), |s| format!("{s:?}")),
            );
        }
        if entry.changed_source > 0 {
            let _ = writeln!(out, "  {} record(s) name another source than the first", entry.changed_source);
        }
    }
    if all_records {
        for record in provenance.sources.iter().flat_map(|s| &s.records) {
            let _ = writeln!(out, "{}", serde_json::to_string(record).unwrap_or_default());
        }
    }
    out
}

/// Mean, standard deviation, min and max.
fn moments(values: &[f64]) -> (f64, f64, f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let min = values.iter().copied().fold(f64::INFINITY, f64::min);
    let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (mean, var.sqrt(), min, max)
}

/// The inspect report.
pub fn report(store: &ReplayStore, stats: &LoadStats, rejected: u64) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{} file(s), {} chunk(s), {} rejected, {} damaged file(s)",
        stats.files, stats.chunks, rejected, stats.damaged_files
    );
    let _ = writeln!(
        out,
        "{:<28} {:>8} {:>9} {:>9} {:>12} {:>10} {:>9} {:>9} {:>9}",
        "topic", "dt [s]", "episodes", "complete", "transitions", "return", "std", "min", "max"
    );
    for table in store.tables() {
        let returns = table.finished_returns();
        let (mean, std, min, max) = moments(&returns);
        let _ = writeln!(
            out,
            "{:<28} {:>8} {:>9} {:>9} {:>12} {:>10.3} {:>9.3} {:>9.3} {:>9.3}",
            table.key().topic(),
            table.key().dt,
            table.episode_count(),
            table.complete_episodes(),
            table.transitions(),
            mean,
            std,
            min,
            max
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_by_hand() {
        let (mean, std, min, max) = moments(&[1.0, 2.0, 3.0, 6.0]);
        assert_eq!((mean, min, max), (3.0, 1.0, 6.0));
        assert!((std - 3.5f64.sqrt()).abs() < 1e-12);
    }
}
