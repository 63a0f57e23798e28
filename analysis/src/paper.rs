//! The paper's Table 1 pendulum numbers, printed beside ours for comparison.
//!
//! Read from the LaTeX source (`table:perf`): normalized return, mean ± 95 % CI over
//! 5 seeds with 5 evaluation episodes each, at the end of training.

/// One row of the paper's pendulum table: δt (or `None` for the average), then
/// (mean, CI half-width) for naive mixing and for adaptive N-step.
pub type PaperRow = (Option<f64>, (f64, f64), (f64, f64));

/// Table 1, pendulum rows.
pub const PENDULUM_TABLE1: [PaperRow; 4] = [
    (Some(0.02), (64.8, 8.4), (91.1, 3.7)),
    (Some(0.01), (57.5, 10.5), (81.5, 2.4)),
    (Some(0.005), (37.5, 3.5), (62.0, 6.3)),
    (None, (53.3, 7.5), (78.2, 4.2)),
];
