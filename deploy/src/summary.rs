//! Per-δt tables for the terminal: replay tables (`run`), batch rows (`sample`)
//! and dataset returns (`inspect`). Plain fixed-width text so it reads the same
//! in a terminal, a log file and a CI transcript.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use stride_proto::pb;

/// The replay's tables, one row per (env, δt).
pub fn replay_table(info: &pb::ReplayInfo) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<10} {:>8} {:>12} {:>9} {:>9} {:>10}",
        "env", "dt [s]", "transitions", "episodes", "complete", "evicted"
    );
    let mut tables = info.tables.clone();
    tables.sort_by(|a, b| (&a.env_id, -a.dt).partial_cmp(&(&b.env_id, -b.dt)).unwrap_or(std::cmp::Ordering::Equal));
    for t in &tables {
        let _ = writeln!(
            out,
            "{:<10} {:>8} {:>12} {:>9} {:>9} {:>10}",
            t.env_id, t.dt, t.transitions, t.episodes, t.complete_episodes, t.evicted_episodes
        );
    }
    let rejected: u64 = info.rejected.iter().map(|r| r.count).sum();
    let _ = writeln!(
        out,
        "chunks accepted {}  duplicates {}  rejected {}  rows served {}",
        info.accepted_chunks, info.duplicate_chunks, rejected, info.samples_served
    );
    if info.replay_restarts > 0 {
        let _ = writeln!(
            out,
            "replay restarted: resumed {} chunks recorded by {} earlier run(s)",
            info.resumed_chunks, info.replay_restarts
        );
    }
    for a in &info.actors {
        let _ = writeln!(
            out,
            "  actor {:>4} ({}) chunks {} highest seq {} gaps {} restarts {}",
            a.actor_id, a.origin, a.chunks, a.highest_sequence, a.sequence_gaps, a.restarts
        );
    }
    for r in &info.rejected {
        let _ = writeln!(out, "  rejected {:<28} {}", r.reason, r.count);
    }
    out
}

/// Statistics of a batch, per δt.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct BatchRowStats {
    /// Rows.
    pub rows: usize,
    /// Count per drawn n.
    pub n: BTreeMap<u32, usize>,
    /// Mean n-step reward.
    pub mean_reward: f64,
    /// Mean discount.
    pub mean_discount: f64,
    /// Rows whose window ends in a terminal state.
    pub terminal_rows: usize,
    /// Rows cut short by the episode end.
    pub short_windows: usize,
}

/// Per-δt statistics of a batch.
pub fn batch_stats(batch: &pb::Batch) -> anyhow::Result<BTreeMap<u32, (f32, BatchRowStats)>> {
    let tensor = |name: &str, t: &Option<pb::Tensor>| -> anyhow::Result<Vec<f32>> {
        let t = t.as_ref().ok_or_else(|| anyhow::anyhow!("batch has no `{name}` tensor"))?;
        Ok(stride_proto::tensor::to_f32(name, t)?)
    };
    let dt = tensor("dt", &batch.dt)?;
    let reward = tensor("reward", &batch.reward)?;
    let discount = tensor("discount", &batch.discount)?;
    let mut per_dt: BTreeMap<u32, (f32, BatchRowStats)> = BTreeMap::new();
    for row in 0..dt.len() {
        let (_, stats) = per_dt.entry(dt[row].to_bits()).or_insert_with(|| (dt[row], BatchRowStats::default()));
        stats.rows += 1;
        *stats.n.entry(batch.n[row]).or_insert(0) += 1;
        stats.mean_reward += f64::from(reward[row]);
        stats.mean_discount += f64::from(discount[row]);
        if discount[row] == 0.0 {
            stats.terminal_rows += 1;
        }
        if batch.window[row] < batch.n[row] {
            stats.short_windows += 1;
        }
    }
    for (_, stats) in per_dt.values_mut() {
        stats.mean_reward /= stats.rows as f64;
        stats.mean_discount /= stats.rows as f64;
    }
    Ok(per_dt)
}

/// The batch statistics as a table, coarsest δt first.
pub fn batch_table(stats: &BTreeMap<u32, (f32, BatchRowStats)>) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:>8} {:>6} {:>14} {:>11} {:>13} {:>9} {:>6}",
        "dt [s]", "rows", "n (count)", "mean reward", "mean discount", "terminal", "short"
    );
    let mut rows: Vec<_> = stats.values().collect();
    rows.sort_by(|a, b| b.0.partial_cmp(&a.0).unwrap_or(std::cmp::Ordering::Equal));
    for (dt, s) in rows {
        let n: Vec<String> = s.n.iter().map(|(n, c)| format!("{n}({c})")).collect();
        let _ = writeln!(
            out,
            "{:>8} {:>6} {:>14} {:>11.4} {:>13.4} {:>9} {:>6}",
            dt,
            s.rows,
            n.join(" "),
            s.mean_reward,
            s.mean_discount,
            s.terminal_rows,
            s.short_windows
        );
    }
    out
}
