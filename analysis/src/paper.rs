//! The paper's Table 1 pendulum, door-open and kitchen numbers, printed beside ours for comparison.
//!
//! Read from the LaTeX source (`table:perf`): normalized return, mean ± 95 % CI over
//! 5 seeds with 5 evaluation episodes each, at the end of training.

/// One row of the paper's pendulum table: δt (or `None` for the average), then
/// (mean, CI half-width) for naive mixing and for adaptive N-step.
pub type PaperRow = (Option<f64>, (f64, f64), (f64, f64));

/// Table 1, door-open rows (max success, %), by frame skip 10 / 5 / 2 / 1: one
/// row per δt from coarse to fine, then the average. The paper reports door-open
/// over 5 seeds × 5 evaluations too.
pub const DOOR_OPEN_TABLE1: [PaperRow; 5] = [
    (Some(10.0), (100.0, 0.0), (89.5, 8.1)),
    (Some(5.0), (95.0, 3.9), (92.9, 5.7)),
    (Some(2.0), (100.0, 0.0), (100.0, 0.0)),
    (Some(1.0), (5.7, 4.2), (87.5, 7.5)),
    (None, (75.2, 2.0), (92.5, 5.3)),
];

/// Table 1, kitchen-complete rows (100 × sub-tasks completed / 4), by frame skip 40 /
/// 30, then the average.
pub const KITCHEN_TABLE1: [PaperRow; 3] =
    [(Some(40.0), (20.2, 5.7), (34.6, 8.7)), (Some(30.0), (9.3, 4.4), (19.9, 7.2)), (None, (14.7, 5.0), (27.3, 7.9))];

/// Table 1, pendulum rows.
pub const PENDULUM_TABLE1: [PaperRow; 4] = [
    (Some(0.02), (64.8, 8.4), (91.1, 3.7)),
    (Some(0.01), (57.5, 10.5), (81.5, 2.4)),
    (Some(0.005), (37.5, 3.5), (62.0, 6.3)),
    (None, (53.3, 7.5), (78.2, 4.2)),
];
