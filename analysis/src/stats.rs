//! Summary statistics over seeds: mean, sample standard deviation and the 95 % confidence
//! interval of the mean, as the paper reports them ("averaged and reported with 95 %
//! confidence intervals over runs from 5 seeds").
//!
//! The half-width is `t_{0.975, n−1} · s / √n` with the Student t quantile from `statrs`.
//! With one sample the spread is unknown, so `s` and the half-width are NaN (shown as
//! "± –" and written to JSON as `null`), never 0, which would claim a certainty the data
//! does not have.

use serde::Serialize;
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Arithmetic mean; NaN for no samples.
pub fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// Sample standard deviation (n − 1 in the denominator); NaN for fewer than two samples.
pub fn sample_std(xs: &[f64]) -> f64 {
    if xs.len() < 2 {
        return f64::NAN;
    }
    let m = mean(xs);
    let ss: f64 = xs.iter().map(|x| (x - m).powi(2)).sum();
    (ss / (xs.len() - 1) as f64).sqrt()
}

/// The 0.975 quantile of Student's t with `dof` degrees of freedom; NaN for `dof` = 0.
pub fn t_975(dof: usize) -> f64 {
    if dof == 0 {
        return f64::NAN;
    }
    match StudentsT::new(0.0, 1.0, dof as f64) {
        Ok(t) => t.inverse_cdf(0.975),
        Err(_) => f64::NAN,
    }
}

/// Half-width of the two-sided 95 % confidence interval of the mean; NaN for n < 2.
pub fn ci95_half_width(xs: &[f64]) -> f64 {
    if xs.len() < 2 {
        return f64::NAN;
    }
    t_975(xs.len() - 1) * sample_std(xs) / (xs.len() as f64).sqrt()
}

/// Mean and spread of one table cell or one curve point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    /// Number of samples (seeds, or episodes for reference policies).
    pub n: usize,
    /// Their mean; NaN (JSON `null`) when `n` = 0.
    pub mean: f64,
    /// Sample standard deviation; NaN when `n` < 2.
    pub std: f64,
    /// 95 % confidence half-width of the mean; NaN when `n` < 2.
    pub ci95: f64,
}

impl Summary {
    /// Summarises `xs`.
    pub fn of(xs: &[f64]) -> Self {
        Self { n: xs.len(), mean: mean(xs), std: sample_std(xs), ci95: ci95_half_width(xs) }
    }

    /// `"64.8 ± 8.4"` with one decimal; `"64.8 ± –"` for one sample; `"–"` for none.
    pub fn format(&self) -> String {
        if self.n == 0 || self.mean.is_nan() {
            return "–".to_string();
        }
        if self.ci95.is_nan() {
            return format!("{:.1} ± –", self.mean);
        }
        format!("{:.1} ± {:.1}", self.mean, self.ci95)
    }

    /// The mean alone with one decimal, `"–"` for none.
    pub fn format_mean(&self) -> String {
        if self.n == 0 || self.mean.is_nan() { "–".to_string() } else { format!("{:.1}", self.mean) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // t quantiles from standard tables (e.g. scipy.stats.t.ppf(0.975, dof)).
    const T_975: [(usize, f64); 4] = [(1, 12.706205), (2, 4.302653), (4, 2.776445), (30, 2.042272)];

    #[test]
    fn t_quantiles_match_tables() {
        for (dof, t) in T_975 {
            assert!((t_975(dof) - t).abs() < 1e-5, "dof {dof}: {} vs {t}", t_975(dof));
        }
        assert!(t_975(0).is_nan());
    }

    #[test]
    fn one_two_three_by_hand() {
        let xs = [1.0, 2.0, 3.0];
        assert_eq!(mean(&xs), 2.0);
        assert!((sample_std(&xs) - 1.0).abs() < 1e-12);
        // 4.302653 / sqrt(3)
        assert!((ci95_half_width(&xs) - 2.484138).abs() < 1e-5);
        assert_eq!(Summary::of(&xs).format(), "2.0 ± 2.5");
    }

    #[test]
    fn sample_std_uses_n_minus_one() {
        // Squared deviations 4 + 0 + 4 + 16... of [2, 4, 4, 4, 5, 5, 7, 9]: sum 32, /7.
        let xs = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0];
        assert!((sample_std(&xs) - (32.0f64 / 7.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn one_sample_has_no_interval() {
        let s = Summary::of(&[42.0]);
        assert_eq!(s.mean, 42.0);
        assert!(s.std.is_nan() && s.ci95.is_nan());
        assert_eq!(s.format(), "42.0 ± –");
        assert_eq!(serde_json::to_value(s).unwrap()["ci95"], serde_json::Value::Null);
    }

    #[test]
    fn no_samples() {
        let s = Summary::of(&[]);
        assert!(s.mean.is_nan());
        assert_eq!(s.format(), "–");
        assert_eq!(s.format_mean(), "–");
    }
}
