//! What `stride inspect` and `stride experiment` say about a dataset: MCAP
//! files loaded through the replay's own ingest (so the numbers are what a
//! replay would serve), summarised per table.

use std::fmt::Write as _;

use stride_proto::ChunkView;
use stride_replay::dataset::{self, LoadStats};
use stride_replay::{IngestOutcome, ReplayStore};

/// Loads the datasets into a fresh store.
/// Files that are not stride recordings are errors, or skipped if `skip_bad`.
pub fn load(patterns: &[String], skip_bad: bool) -> anyhow::Result<(ReplayStore, LoadStats, u64)> {
    load_into(patterns, skip_bad, u64::MAX)
}

/// [`load`] into tables of `capacity_per_table` transitions, as a replay with
/// that capacity would hold them (older whole episodes evicted).
pub fn load_into(
    patterns: &[String],
    skip_bad: bool,
    capacity_per_table: u64,
) -> anyhow::Result<(ReplayStore, LoadStats, u64)> {
    let mut store = ReplayStore::new(capacity_per_table, stride_replay::ingest_limits::IngestLimits::default());
    let mut stats = LoadStats::default();
    let mut rejected = 0u64;
    dataset::load_files(patterns, skip_bad, &mut stats, |origin, chunk| {
        let accepted = match ChunkView::from_proto(chunk) {
            Ok(view) => !matches!(store.ingest(origin, &view), IngestOutcome::Rejected(_)),
            Err(_) => false,
        };
        rejected += u64::from(!accepted);
    })?;
    Ok((store, stats, rejected))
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
