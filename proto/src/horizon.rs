//! Adaptive N-step horizons: how many steps a row looks ahead, and its discount.
//!
//! The paper (section 5) sets n = N / δt with N a horizon in seconds (default: the
//! coarsest δt), so every table bootstraps after the same physical time. A
//! fractional n is rounded per row by a Bernoulli draw whose success probability
//! is the fractional part, which makes E[n] = N / δt exactly; the public code
//! floors instead (an option here).
//!
//! # Layout
//! - [`HorizonRule`] — ONE_STEP, ADAPTIVE, MAX_N or FIXED.
//! - [`Rounding`] — Bernoulli or floor.
//! - [`StepsDraw`] — the real-valued n of a table and how to draw an integer from it.
//! - [`per_step_gamma`] — γ_δt for per-δt or constant discount scaling.

use rand::Rng;

/// How the horizon of each row is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HorizonRule {
    /// Naive mixing: n = 1.
    OneStep,
    /// n = N / δt of the row's table.
    Adaptive {
        /// N, seconds.
        horizon_seconds: f64,
    },
    /// n = N / min δt of the selected tables, for every row.
    MaxN {
        /// N, seconds.
        horizon_seconds: f64,
        /// Smallest δt among the selected tables.
        min_dt: f64,
    },
    /// n = the given value.
    Fixed(u32),
}

/// How a fractional n becomes an integer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rounding {
    /// ceil with probability frac(n), else floor.
    Bernoulli,
    /// floor(n).
    Floor,
}

/// Relative tolerance under which N / δt counts as an integer: 0.02 / 0.005 is
/// 4.000000000000001 in f64 and must be exactly 4, not a 1e-15 Bernoulli coin.
const INTEGER_TOLERANCE: f64 = 1e-9;

/// The real-valued steps of one table under a rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepsDraw {
    floor: u32,
    frac: f64,
    rounding: Rounding,
}

impl StepsDraw {
    /// n for a table of time step `dt` under `rule`.
    pub fn new(rule: HorizonRule, dt: f64, rounding: Rounding) -> Self {
        let real = match rule {
            HorizonRule::OneStep => 1.0,
            HorizonRule::Adaptive { horizon_seconds } => horizon_seconds / dt,
            HorizonRule::MaxN { horizon_seconds, min_dt } => horizon_seconds / min_dt,
            HorizonRule::Fixed(n) => f64::from(n),
        };
        let nearest = real.round();
        let (floor, frac) = if (real - nearest).abs() <= INTEGER_TOLERANCE * nearest.max(1.0) {
            (nearest, 0.0)
        } else {
            (real.floor(), real - real.floor())
        };
        // At least one step: a horizon shorter than δt still needs one reward.
        let (floor, frac) = if floor < 1.0 { (1.0, 0.0) } else { (floor, frac) };
        Self { floor: floor.min(f64::from(u32::MAX)) as u32, frac, rounding }
    }

    /// The largest n this table can draw.
    pub fn max(&self) -> u32 {
        if self.frac > 0.0 && self.rounding == Rounding::Bernoulli { self.floor.saturating_add(1) } else { self.floor }
    }

    /// The expected n.
    pub fn mean(&self) -> f64 {
        match self.rounding {
            Rounding::Bernoulli => f64::from(self.floor) + self.frac,
            Rounding::Floor => f64::from(self.floor),
        }
    }

    /// One draw.
    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> u32 {
        if self.frac > 0.0 && self.rounding == Rounding::Bernoulli && rng.random::<f64>() < self.frac {
            self.floor + 1
        } else {
            self.floor
        }
    }
}

/// γ_δt: with per-δt scaling γ^(δt / reference δt) so that a second of time is
/// discounted the same in every table; otherwise γ per step.
pub fn per_step_gamma(gamma: f64, dt: f64, reference_dt: f64, per_dt: bool) -> f64 {
    if per_dt { gamma.powf(dt / reference_dt) } else { gamma }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn pendulum_horizons_are_exact_integers() {
        let rule = HorizonRule::Adaptive { horizon_seconds: 0.02 };
        for (dt, n) in [(0.02, 1), (0.01, 2), (0.005, 4)] {
            let draw = StepsDraw::new(rule, dt, Rounding::Bernoulli);
            assert_eq!((draw.max(), draw.mean()), (n, f64::from(n)), "dt {dt}");
        }
        let max_n = HorizonRule::MaxN { horizon_seconds: 0.02, min_dt: 0.005 };
        assert_eq!(StepsDraw::new(max_n, 0.02, Rounding::Bernoulli).max(), 4);
        assert_eq!(StepsDraw::new(HorizonRule::OneStep, 0.005, Rounding::Bernoulli).max(), 1);
        assert_eq!(StepsDraw::new(HorizonRule::Fixed(7), 0.005, Rounding::Bernoulli).max(), 7);
    }

    #[test]
    fn kitchen_fraction_rounds_by_bernoulli_or_floor() {
        // Kitchen: frame skip 30 with N = frame skip 40 → n = 4/3.
        let rule = HorizonRule::Adaptive { horizon_seconds: 40.0 * 0.002 };
        let bern = StepsDraw::new(rule, 30.0 * 0.002, Rounding::Bernoulli);
        assert_eq!(bern.max(), 2);
        assert!((bern.mean() - 4.0 / 3.0).abs() < 1e-12);
        let floor = StepsDraw::new(rule, 30.0 * 0.002, Rounding::Floor);
        assert_eq!((floor.max(), floor.mean()), (1, 1.0));
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        assert!((0..1000).all(|_| floor.draw(&mut rng) == 1));
    }

    #[test]
    fn bernoulli_frequency_within_binomial_bound() {
        // p = 1/3; 60_000 draws; 5 standard deviations of the binomial count.
        let rule = HorizonRule::Adaptive { horizon_seconds: 0.08 };
        let draw = StepsDraw::new(rule, 0.06, Rounding::Bernoulli);
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let trials = 60_000u32;
        let ceil = (0..trials).filter(|_| draw.draw(&mut rng) == 2).count() as f64;
        let p = 1.0 / 3.0;
        let sd = (f64::from(trials) * p * (1.0 - p)).sqrt();
        assert!((ceil - f64::from(trials) * p).abs() < 5.0 * sd, "ceil count {ceil}");
    }

    #[test]
    fn gamma_per_dt_equalises_discount_per_second() {
        let g = 0.99;
        let coarse = per_step_gamma(g, 0.02, 0.02, true);
        let fine = per_step_gamma(g, 0.005, 0.02, true);
        assert!((coarse - 0.99).abs() < 1e-15);
        assert!((fine.powi(4) - coarse).abs() < 1e-12);
        assert_eq!(per_step_gamma(g, 0.005, 0.02, false), 0.99);
    }
}
