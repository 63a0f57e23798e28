//! The value-propagation chain of the paper's figures 2 and 4, computed by value iteration.
//!
//! A 1-D chain: the goal at distance 0 is worth 10, then [`CELLS`] cells at distances
//! 1..=8. Values are discounted by travel time (γ = 0.9 per unit time) and iterated
//! synchronously from V = 0. The point of the figure: after k sweeps a fine agent
//! (Δt = 1) has pushed value k cells from the goal, a coarse agent (Δt = 2, moving up to
//! 2 cells a step) 2k cells, so mixing their data mixes two propagation speeds. A fine
//! agent that backs up over N = 2 time units (n = N/Δt = 2 steps) propagates as far as
//! the coarse one and agrees with it on even distances: the adaptive N-step idea.

/// Cells in the chain besides the goal.
pub const CELLS: usize = 8;
/// Value of the goal, fixed throughout the iteration.
pub const GOAL_VALUE: f64 = 10.0;
/// Discount per unit of time.
pub const GAMMA: f64 = 0.9;

/// How an agent moves and backs up.
#[derive(Debug, Clone, PartialEq)]
pub struct Agent {
    /// Label for the figure.
    pub name: String,
    /// Time one step takes; a step is discounted by `GAMMA^dt`.
    pub dt: f64,
    /// Most cells one step can move.
    pub reach: usize,
    /// Steps per backup: 1 for ordinary value iteration, `N / dt` for N-step backups.
    pub n_step: usize,
}

impl Agent {
    /// Δt = 1, moves one cell, one-step backups.
    pub fn fine() -> Self {
        Self { name: "fine Δt = 1, 1-step".into(), dt: 1.0, reach: 1, n_step: 1 }
    }

    /// Δt = 2, moves up to two cells, one-step backups.
    pub fn coarse() -> Self {
        Self { name: "coarse Δt = 2, 1-step".into(), dt: 2.0, reach: 2, n_step: 1 }
    }

    /// The fine agent with backups over `horizon` time units: n = horizon / Δt steps.
    pub fn fine_n_step(horizon: f64) -> Self {
        let n = (horizon / 1.0).round().max(1.0) as usize;
        Self { name: format!("fine Δt = 1, N = {horizon} (n = {n})"), dt: 1.0, reach: 1, n_step: n }
    }
}

/// One synchronous sweep: each cell takes the best `n_step`-step path through `values`.
/// Entering the goal ends the path (it is terminal), so a path that reaches it after j
/// steps is worth `γ^{j·dt} · 10`.
fn sweep(agent: &Agent, values: &[f64]) -> Vec<f64> {
    let step_discount = GAMMA.powf(agent.dt);
    // Index 0 is the goal; it stays at GOAL_VALUE through every inner step.
    let mut w = values.to_vec();
    for _ in 0..agent.n_step {
        let mut next = w.clone();
        for (d, slot) in next.iter_mut().enumerate().skip(1) {
            let lo = d.saturating_sub(agent.reach);
            let hi = (d + agent.reach).min(CELLS);
            *slot = (lo..=hi).map(|to| step_discount * w[to]).fold(f64::NEG_INFINITY, f64::max);
        }
        w = next;
    }
    w
}

/// Values at distances 1..=[`CELLS`] after `k` sweeps from V = 0.
pub fn values(agent: &Agent, k: usize) -> Vec<f64> {
    let mut v = vec![0.0; CELLS + 1];
    v[0] = GOAL_VALUE;
    for _ in 0..k {
        v = sweep(agent, &v);
    }
    v[1..].to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_close(got: &[f64], want: &[f64]) {
        assert_eq!(got.len(), want.len());
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((g - w).abs() < 1e-9, "distance {}: {g} vs {w} (all: {got:?})", i + 1);
        }
    }

    // The brief lists 5.3144 for 10 · 0.9^6 = 5.31441 (rounded to 4 places); exact here.
    #[test]
    fn three_sweeps_match_the_paper_figure() {
        assert_close(&values(&Agent::fine(), 3), &[9.0, 8.1, 7.29, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_close(&values(&Agent::coarse(), 3), &[8.1, 8.1, 6.561, 6.561, 5.31441, 5.31441, 0.0, 0.0]);
        assert_close(&values(&Agent::fine_n_step(2.0), 3), &[9.0, 8.1, 7.29, 6.561, 5.9049, 5.31441, 0.0, 0.0]);
    }

    #[test]
    fn n_step_fine_agrees_with_coarse_on_even_distances() {
        for k in 1..=6 {
            let fine_n = values(&Agent::fine_n_step(2.0), k);
            let coarse = values(&Agent::coarse(), k);
            for d in (2..=CELLS).step_by(2) {
                assert!((fine_n[d - 1] - coarse[d - 1]).abs() < 1e-9, "k {k}, distance {d}");
            }
        }
    }

    #[test]
    fn converges_to_discounted_distance() {
        // Enough sweeps reach every cell: V(d) = 10 γ^d for the fine agent.
        let v = values(&Agent::fine(), 20);
        for (i, x) in v.iter().enumerate() {
            assert!((x - GOAL_VALUE * GAMMA.powi(i as i32 + 1)).abs() < 1e-9);
        }
    }
}
