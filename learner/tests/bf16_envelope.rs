//! bf16 operands against f32: the losses of 200 CQL updates (64-64 and
//! 256-256, batch 256, a fixed uniform batch, seed 0) in both precisions.
//!
//! bf16 keeps 8 bits of mantissa, so each product's operands move by up to
//! 2⁻⁹ relative and the losses follow; f32 weights, sums and Adam keep that
//! from accumulating. Measured on 24 Dec 2026 (AMD EPYC, AVX512-BF16), the
//! largest deviation over the 200 updates (relative, or absolute below 1) was
//! 2.3e-3 at 64-64 and 4.2e-3 at 256-256 (the policy loss; td losses ≤ 1.4e-3,
//! α ≤ 2.2e-6), against 8.4e-4 for f32's own rounding (`same_losses.rs`).
//! The envelope is 1e-2. A bf16 kernel that is wrong (a transposed operand, a
//! lost k block) moves the losses by far more from the first update on, and a
//! check that the two runs differ at all guards against comparing f32 with
//! itself.

use stride_learner::batch_decode::OwnedBatch;
use stride_learner::cql::{Cql, CqlConfig, UpdateMetrics};
use stride_policy::gemm::Precision;

fn losses(hidden: usize, precision: Precision) -> Vec<[f32; 9]> {
    let batch = OwnedBatch::uniform(256, 4, 1, 0);
    let mut cql = Cql::new(CqlConfig { precision, ..CqlConfig::paper(4, 1, vec![hidden, hidden]) });
    (0..200).map(|_| cql.update(&batch.view()).values()).collect()
}

/// The largest deviation allowed over the 200 updates.
const ENVELOPE: f64 = 1e-2;

/// |a − b| relative to the larger magnitude, or absolute below 1.
fn deviation(a: f32, b: f32) -> f64 {
    let (a, b) = (f64::from(a), f64::from(b));
    (a - b).abs() / a.abs().max(b.abs()).max(1.0)
}

#[test]
fn bf16_losses_stay_within_the_measured_envelope_of_f32() {
    if !stride_policy::gemm_bf16::available() {
        eprintln!("skipped: this CPU has no AVX512-BF16");
        return;
    }
    for hidden in [64, 256] {
        let f32_run = losses(hidden, Precision::F32);
        let bf16_run = losses(hidden, Precision::Bf16);
        let mut worst = [0f64; 9];
        for (f, b) in f32_run.iter().zip(&bf16_run) {
            for q in 0..9 {
                worst[q] = worst[q].max(deviation(f[q], b[q]));
            }
        }
        eprintln!(
            "{hidden}-{hidden}: largest deviation over 200 updates: {:?}",
            UpdateMetrics::NAMES.iter().zip(&worst).collect::<Vec<_>>()
        );
        assert!(worst.iter().any(|&w| w > 0.0), "the bf16 run equals the f32 run: bf16 did not run");
        for (name, w) in UpdateMetrics::NAMES.iter().zip(&worst) {
            assert!(*w < ENVELOPE, "{hidden}-{hidden}: {name} moved by {w} in bf16, beyond {ENVELOPE}");
        }
    }
}
