//! CQL updates per second on a fixed batch (obs 4, act 1, batch 256, 10
//! actions per CQL set) at 256-256 and 64-64, and the GEMM rate on the shape
//! that dominates a 256-256 update. The same update is a divan benchmark
//! (`cargo bench -p stride-learner --bench cql_update`); this one is what a
//! user of the binary runs on their machine.

use std::fmt::Write as _;
use std::time::Instant;

use stride_learner::batch_decode::OwnedBatch;
use stride_learner::cql::{Cql, CqlConfig};

use super::machine::{CpuTicks, steal_since};

/// Updates per second after 10 warm-up updates; the critics on two threads
/// or (as in an experiment, one learner per core) on one.
fn learner_updates(hidden: usize, seconds: f64, parallel_critics: bool) -> f64 {
    let batch = OwnedBatch::uniform(256, 4, 1, 0);
    let mut cql = Cql::new(CqlConfig { parallel_critics, ..CqlConfig::paper(4, 1, vec![hidden, hidden]) });
    for _ in 0..10 {
        cql.update(&batch.view());
    }
    let start = Instant::now();
    let mut updates = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        cql.update(&batch.view());
        updates += 1;
    }
    updates as f64 / start.elapsed().as_secs_f64()
}

/// GFLOP/s of the learner's GEMM on the shape that dominates a 256-256 update
/// (7936 × 256 · 256 × 256: the critics' second layer over B·31 rows).
fn gemm_gflops(seconds: f64) -> f64 {
    use stride_policy::gemm::{Mat, gemm};
    let (m, k, n) = (7936usize, 256usize, 256usize);
    let a: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.01).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i % 7) as f32 * 0.01).collect();
    let mut c = vec![0.0f32; m * n];
    let start = Instant::now();
    let mut calls = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        gemm(1.0, Mat::new(&a, m, k), Mat::new(&b, k, n), 0.0, &mut c);
        calls += 1;
    }
    std::hint::black_box(&c);
    2.0 * (m * k * n) as f64 * calls as f64 / start.elapsed().as_secs_f64() / 1e9
}

/// The learner block of the report. `STRIDE_BENCH_HIDDEN=64` (or 256) runs
/// one size only, for profiling.
pub fn report(seconds: f64, out: &mut String) {
    let t = CpuTicks::now();
    let only: Option<usize> = std::env::var("STRIDE_BENCH_HIDDEN").ok().and_then(|v| v.parse().ok());
    let big = if only.is_none_or(|h| h == 256) { learner_updates(256, seconds, true) } else { f64::NAN };
    let small = if only.is_none_or(|h| h == 64) { learner_updates(64, seconds, true) } else { f64::NAN };
    let small_one = if only.is_none_or(|h| h == 64) { learner_updates(64, seconds, false) } else { f64::NAN };
    let gflops = gemm_gflops(seconds.min(3.0));
    let _ = writeln!(out, "\n| CQL update, obs 4, act 1, batch 256, 10 CQL actions | updates/s |\n|---|---|");
    let _ = writeln!(out, "| 256-256 (bar ≥ 24) | {big:.1} |");
    let _ = writeln!(out, "| 64-64 (bar ≥ 200) | {small:.1} |");
    let _ = writeln!(out, "| 64-64, critics on one thread (an experiment's learner) | {small_one:.1} |");
    let _ = writeln!(out, "GEMM 7936×256·256×256, one thread: {gflops:.1} GFLOP/s");
    let _ = writeln!(out, "steal during learner benchmarks: {}", steal_since(t));
}
