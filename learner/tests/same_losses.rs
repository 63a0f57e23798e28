//! The losses of 200 CQL updates (64-64, batch 256, a fixed uniform batch,
//! seed 0) against the ones recorded in `tests/data/cql_200_updates.json`. A
//! change to the numeric core that is meant to change nothing but speed (a
//! GEMM kernel, a fused pass) must pass it; the finite-difference tests and
//! the candle/burn cross-check say whether the numbers are right, this test
//! says they did not move.
//!
//! How far they may move: training amplifies rounding. Changing one policy
//! weight by one ulp, with the same kernels, moved these losses by 0 over the
//! first 50 updates, 2e-6 by update 100 and up to 7.5e-4 (relative, or
//! absolute below 1) by update 200; replacing `matrixmultiply` by `gemm`
//! (another summation order in every product) moved them by ≤ 6e-7 over the
//! first 40 updates and up to 8.4e-4 by update 200 (docs/BENCHMARKS.md). So
//! the bound is 1e-5 over the first 40 updates, where a wrong product shows at
//! once, and 2e-3 over all 200, where only rounding lives.
//!
//! The reference was written by the `matrixmultiply` build of the GEMM seam:
//! `STRIDE_WRITE_REFERENCE=1 cargo test -p stride-learner --test same_losses`
//! rewrites it (only when a change is meant to alter the numbers).

use std::path::PathBuf;

use stride_learner::batch_decode::OwnedBatch;
use stride_learner::cql::{Cql, CqlConfig};

/// Updates over which only the kernels' own rounding may show.
const EARLY: usize = 40;

fn reference_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/cql_200_updates.json")
}

/// Per update: `UpdateMetrics::values` (td_loss ×2, cql_loss ×2, policy_loss,
/// alpha_loss, alpha, mean_q, mean_log_pi).
fn losses() -> Vec<[f32; 9]> {
    let batch = OwnedBatch::uniform(256, 4, 1, 0);
    let mut cql = Cql::new(CqlConfig::paper(4, 1, vec![64, 64]));
    (0..200).map(|_| cql.update(&batch.view()).values()).collect()
}

#[test]
fn two_hundred_updates_give_the_recorded_losses() {
    let got = losses();
    if std::env::var_os("STRIDE_WRITE_REFERENCE").is_some() {
        std::fs::write(reference_path(), serde_json::to_string(&got).expect("serialises")).expect("writes");
        return;
    }
    let text = std::fs::read_to_string(reference_path()).expect("the reference file is in the repository");
    let want: Vec<[f32; 9]> = serde_json::from_str(&text).expect("parses");
    assert_eq!(got.len(), want.len());
    let names = stride_learner::cql::UpdateMetrics::NAMES;
    let mut worst = [(0.0f32, 0usize, ""); 2];
    for (step, (g, w)) in got.iter().zip(&want).enumerate() {
        for ((&g, &w), name) in g.iter().zip(w).zip(names) {
            let err = (g - w).abs() / w.abs().max(1.0);
            let phase = usize::from(step >= EARLY);
            if err > worst[phase].0 {
                worst[phase] = (err, step, name);
            }
        }
    }
    let [early, late] = worst;
    assert!(early.0 <= 1e-5, "update {} of the first {EARLY}: {} differs by {:.2e}", early.1, early.2, early.0);
    assert!(late.0 <= 2e-3, "update {}: {} differs by {:.2e}", late.1, late.2, late.0);
}
