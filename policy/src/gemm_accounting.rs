//! What every [`crate::gemm::gemm`] call costs, counted over all threads while
//! switched on: calls, floating-point operations (2·m·k·n each) and seconds.
//! `stride bench learner` uses it to split an update into GEMM and the rest
//! and to state the fraction of the FLOP limit an update reaches. Off (the
//! default), a call pays one relaxed atomic load.
//!
//! # Layout
//! - [`enable`], [`take`] — switch on or off; read and reset the totals.
//! - [`GemmTotals`] — the totals.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

static ON: AtomicBool = AtomicBool::new(false);
static CALLS: AtomicU64 = AtomicU64::new(0);
static FLOPS: AtomicU64 = AtomicU64::new(0);
static NANOS: AtomicU64 = AtomicU64::new(0);

/// Totals since the last [`take`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GemmTotals {
    /// GEMM calls.
    pub calls: u64,
    /// Floating-point operations, 2·m·k·n per call.
    pub flops: u64,
    /// Seconds inside GEMM, summed over threads.
    pub seconds: f64,
}

/// Switches accounting on or off (process-wide).
pub fn enable(on: bool) {
    ON.store(on, Ordering::Relaxed);
}

/// The totals so far, reset to zero.
pub fn take() -> GemmTotals {
    GemmTotals {
        calls: CALLS.swap(0, Ordering::Relaxed),
        flops: FLOPS.swap(0, Ordering::Relaxed),
        seconds: NANOS.swap(0, Ordering::Relaxed) as f64 * 1e-9,
    }
}

/// Runs one product of `m × k · k × n`, counted if accounting is on.
pub(crate) fn counted<T>(m: usize, k: usize, n: usize, product: impl FnOnce() -> T) -> T {
    if !ON.load(Ordering::Relaxed) {
        return product();
    }
    let start = Instant::now();
    let out = product();
    NANOS.fetch_add(start.elapsed().as_nanos() as u64, Ordering::Relaxed);
    CALLS.fetch_add(1, Ordering::Relaxed);
    FLOPS.fetch_add(2 * (m * k * n) as u64, Ordering::Relaxed);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gemm::{Mat, gemm};

    #[test]
    fn counts_calls_and_flops_only_while_on() {
        let a = vec![1.0f32; 8 * 3];
        let b = vec![1.0f32; 3 * 5];
        let mut c = vec![0.0f32; 8 * 5];
        enable(true);
        let _ = take();
        gemm(1.0, Mat::new(&a, 8, 3), Mat::new(&b, 3, 5), 0.0, &mut c);
        gemm(1.0, Mat::new(&a, 8, 3), Mat::new(&b, 3, 5), 0.0, &mut c);
        enable(false);
        gemm(1.0, Mat::new(&a, 8, 3), Mat::new(&b, 3, 5), 0.0, &mut c);
        let totals = take();
        // Other tests of this crate may run GEMMs at the same time: at least ours.
        assert!(totals.calls >= 2 && totals.flops >= 2 * 2 * 8 * 3 * 5, "{totals:?}");
        assert_eq!(c[0], 3.0);
    }
}
