//! CQL updates per second on a fixed batch (obs 4, act 1, batch 256, 10
//! actions per CQL set) at 256-256 and 64-64, what limits them, and how close
//! they come to the machine's FLOP limit; then the same update at Meta-World
//! door-open's shapes (obs 39, act 4) and FrankaKitchen's (obs 59, act 9)
//! beside the pendulum's.
//!
//! Per network size and critic threading the block reports the update rate
//! (the median of three windows and the best, as the peers' harnesses do),
//! the GEMM FLOPs of one update (counted at the GEMM seam,
//! `stride_policy::gemm_accounting`), the share of the update's thread time
//! spent in GEMM, and the fraction of the FLOP limit reached. The limit is
//! defined from this machine, in the same run and the same operand precision
//! (`--precision`; `auto` resolves per network width as a learner does): the threads the update uses (2 with parallel
//! critics, else 1) × the best one-thread GEMM rate measured (best of three
//! windows) on the update's dominant shape (the critics' hidden layer over
//! 2·256 + 3·10·256 = 8192 rows). The same update is a divan benchmark too
//! (`cargo bench -p stride-learner --bench cql_update`); this is what a user
//! of the binary runs on their machine.

use std::fmt::Write as _;
use std::time::Instant;

use stride_learner::batch_decode::OwnedBatch;
use stride_learner::config::PrecisionSetting;
use stride_learner::cql::{Cql, CqlConfig};
use stride_policy::gemm::{self, Mat, Precision};
use stride_policy::gemm_accounting;

use super::machine::{CpuTicks, cpu_model, steal_since};

/// Rows each critic sees per update at batch 256 with 10 CQL actions: TD and
/// data-term rows, then 3 · 10 CQL actions per state (`2b + 3kb`, cql.rs).
const CRITIC_ROWS: usize = 2 * 256 + 3 * 10 * 256;

/// One measured configuration.
#[derive(Clone, Copy)]
struct UpdateRate {
    updates_per_second: f64,
    /// GEMM FLOPs of one update.
    flops: f64,
    /// Seconds of one update, wall clock.
    wall: f64,
    /// Seconds of one update inside GEMM, summed over threads.
    gemm: f64,
}

/// The windows of one configuration: the median window (by rate) and the best rate.
struct Windows {
    median: UpdateRate,
    best: f64,
}

/// Windows per figure of the main table: the median of three, as the peers'
/// harnesses report (`bench/peers/peer_bench.py`), so that one neighbour's
/// burst moves neither side of a ratio more than the other.
const WINDOWS: usize = 3;

/// Updates per second after 10 warm-up updates, with GEMM accounting on; the
/// critics on two threads or (as in an experiment, one learner per core) on
/// one; `windows` timed windows of `seconds` each.
fn learner_updates(
    hidden: usize,
    seconds: f64,
    windows: usize,
    parallel_critics: bool,
    precision: Precision,
) -> Windows {
    learner_updates_at(4, 1, hidden, (seconds, windows), parallel_critics, precision)
}

/// [`learner_updates`] for observations of `obs` and actions of `act` floats.
fn learner_updates_at(
    obs: usize,
    act: usize,
    hidden: usize,
    (seconds, windows): (f64, usize),
    parallel_critics: bool,
    precision: Precision,
) -> Windows {
    let batch = OwnedBatch::uniform(256, obs, act, 0);
    let config = CqlConfig { parallel_critics, precision, ..CqlConfig::paper(obs, act, vec![hidden, hidden]) };
    let mut cql = Cql::new(config);
    for _ in 0..10 {
        cql.update(&batch.view());
    }
    let mut rates: Vec<UpdateRate> = (0..windows.max(1))
        .map(|_| {
            gemm_accounting::enable(true);
            let _ = gemm_accounting::take();
            let start = Instant::now();
            let mut updates = 0u64;
            while start.elapsed().as_secs_f64() < seconds {
                cql.update(&batch.view());
                updates += 1;
            }
            let elapsed = start.elapsed().as_secs_f64();
            let totals = gemm_accounting::take();
            gemm_accounting::enable(false);
            let n = updates.max(1) as f64;
            UpdateRate {
                updates_per_second: updates as f64 / elapsed,
                flops: totals.flops as f64 / n,
                wall: elapsed / n,
                gemm: totals.seconds / n,
            }
        })
        .collect();
    rates.sort_by(|a, b| a.updates_per_second.total_cmp(&b.updates_per_second));
    Windows { median: rates[rates.len() / 2], best: rates[rates.len() - 1].updates_per_second }
}

/// The best one-thread GFLOP/s of the learner's GEMM on `m × k · k × n` in
/// `precision` over three windows of `seconds / 3` (the best, so that a
/// neighbour's burst on a shared machine lowers neither the limit nor, in
/// turn, raises the fraction).
fn gemm_gflops(m: usize, k: usize, n: usize, seconds: f64, precision: Precision) -> f64 {
    precision.run(|| gemm_gflops_here(m, k, n, seconds))
}

fn gemm_gflops_here(m: usize, k: usize, n: usize, seconds: f64) -> f64 {
    let a: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.01).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i % 7) as f32 * 0.01).collect();
    let mut c = vec![0.0f32; m * n];
    let mut best = 0.0f64;
    for _ in 0..3 {
        let start = Instant::now();
        let mut calls = 0u64;
        while start.elapsed().as_secs_f64() < seconds / 3.0 {
            gemm::gemm(1.0, Mat::new(&a, m, k), Mat::new(&b, k, n), 0.0, &mut c);
            calls += 1;
        }
        best = best.max(2.0 * (m * k * n) as f64 * calls as f64 / start.elapsed().as_secs_f64() / 1e9);
    }
    std::hint::black_box(&c);
    best
}

/// The learner block of the report. `STRIDE_BENCH_HIDDEN=64` (or 256) runs
/// one size only, for profiling.
pub fn report(seconds: f64, setting: PrecisionSetting, out: &mut String) {
    let t = CpuTicks::now();
    let only: Option<usize> = std::env::var("STRIDE_BENCH_HIDDEN").ok().and_then(|v| v.parse().ok());
    // `auto` resolves per width, as a learner's config does.
    let precision_at = |hidden: usize| setting.resolve(&[hidden, hidden]);
    let kernels = [256usize, 64]
        .map(|h| format!("{h}-{h}: {} ({})", precision_at(h), precision_at(h).run(gemm::kernel_family)))
        .join(", ");
    let _ = writeln!(
        out,
        "\nCPU: {}; precision {setting}; precision and GEMM kernel of the hidden layers: {kernels}",
        cpu_model()
    );
    let _ = writeln!(
        out,
        "\n| CQL update, obs 4, act 1, batch 256, 10 CQL actions | updates/s, median of {WINDOWS} × {seconds} s (best) | GFLOP/update | GEMM share of thread time | best one-thread GEMM GFLOP/s (dominant shape) | fraction of FLOP limit |\n|---|---|---|---|---|---|"
    );
    let mut breakdown = String::new();
    for (hidden, bar) in [(256usize, "≥ 24"), (64, "≥ 200")] {
        if only.is_some_and(|h| h != hidden) {
            continue;
        }
        let precision = precision_at(hidden);
        let rate = gemm_gflops(CRITIC_ROWS, hidden, hidden, seconds.min(3.0), precision);
        for parallel in [true, false] {
            let Windows { median: u, best } = learner_updates(hidden, seconds, WINDOWS, parallel, precision);
            let threads = if parallel { 2.0 } else { 1.0 };
            let limit = threads * rate * 1e9;
            let label = if parallel {
                format!("{hidden}-{hidden}, critics on two threads (bar {bar})")
            } else {
                format!("{hidden}-{hidden}, critics on one thread (an experiment's learner)")
            };
            let _ = writeln!(
                out,
                "| {label} | {:.1} ({best:.1}) | {:.2} | {:.0} % | {rate:.1} | {:.0} % |",
                u.updates_per_second,
                u.flops / 1e9,
                100.0 * u.gemm / (threads * u.wall),
                100.0 * u.flops * u.updates_per_second / limit
            );
            if !parallel {
                let _ = writeln!(
                    breakdown,
                    "- {hidden}-{hidden}, one thread: {:.2} ms per update = GEMM {:.2} ms ({:.1} GFLOP/s) + the rest {:.2} ms",
                    u.wall * 1e3,
                    u.gemm * 1e3,
                    u.flops / u.gemm.max(1e-12) / 1e9,
                    (u.wall - u.gemm) * 1e3
                );
            }
        }
    }
    let _ = writeln!(
        out,
        "FLOP limit: threads used × the best one-thread GEMM rate on the critics' hidden layer ({CRITIC_ROWS} × h · h × h) in this precision, measured above in this run."
    );
    let _ = writeln!(
        out,
        "Where one update's time goes (critics on one thread, so the parts add up; the median window):\n{breakdown}"
    );
    // The same update at Meta-World door-open's and FrankaKitchen's shapes,
    // next to the pendulum's.
    let _ = writeln!(
        out,
        "| CQL updates/s, batch 256, 10 CQL actions, one window of {} s | pendulum (obs 4, act 1) | door-open (obs 39, act 4) | kitchen (obs 59, act 9) |\n|---|---|---|---|",
        seconds / 2.0
    );
    for hidden in [256usize, 64] {
        if only.is_some_and(|h| h != hidden) {
            continue;
        }
        let precision = precision_at(hidden);
        for parallel in [true, false] {
            let [pendulum, door, kitchen] = [(4, 1), (39, 4), (59, 9)].map(|(o, a)| {
                learner_updates_at(o, a, hidden, (seconds / 2.0, 1), parallel, precision).median.updates_per_second
            });
            let threads = if parallel { "two threads" } else { "one thread" };
            let _ =
                writeln!(out, "| {hidden}-{hidden}, critics on {threads} | {pendulum:.1} | {door:.1} | {kitchen:.1} |");
        }
    }
    let _ = writeln!(out, "steal during learner benchmarks: {}", steal_since(t));
}
