//! `exp`, `expm1` and `ln(1 + x)` on f32 without libm calls, so that a loop
//! over a slice of them vectorises.
//!
//! libm's `expf`, `expm1f` and `log1pf` are calls the compiler cannot inline
//! or vectorise: in the policy head they were ~14 % of a door-open learner's
//! update at 64-64 (perf, docs/BENCHMARKS.md), one call per action element
//! for each of the ~22 000 elements of an update. These are branch-free
//! polynomial forms (range reduction by a rounding constant, selects instead
//! of branches), accurate to a few ulps over the ranges the head uses, and
//! held to f64 references in the tests below.
//!
//! # Layout
//! - [`exp`] — `e^x`, flushed to `e^{−87.33}` below and saturated at `e^{88}`.
//! - [`exp_m1`] — `e^x − 1`, relatively exact near 0.
//! - [`ln_1p_unit`] — `ln(1 + x)` for `x ∈ [0, 1]`.

/// `1.5 · 2²³`: adding it rounds a float of magnitude < 2²² to an integer,
/// which the low mantissa bits then hold.
const ROUND: f32 = 12_582_912.0;
/// ln 2 in two parts: `LN2_HI` has few enough bits that `n · LN2_HI` is exact.
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// The exponent arguments `exp` accepts before clamping (`e^x` stays a normal f32).
const EXP_MIN: f32 = -87.33;
const EXP_MAX: f32 = 88.0;
/// Below this |x| `exp_m1` uses its own series (no cancellation in `e^x − 1`).
const EXPM1_SERIES: f32 = 0.346_573_6;

/// `e^r` for `|r| ≤ ln 2 / 2` (Cephes `expf`'s minimax polynomial).
#[inline(always)]
fn exp_reduced(r: f32) -> f32 {
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 1.666_666_5e-1)
        * r
        + 0.5;
    p * r * r + r + 1.0
}

/// `e^x` (relative error under 2 ulps); arguments below −87.33 give
/// `e^{−87.33}` (the smallest normal range), above 88 `e^{88}`; NaN stays NaN.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(EXP_MIN, EXP_MAX);
    // n = round(x / ln 2), read from the mantissa of the rounded sum.
    let t = x * std::f32::consts::LOG2_E + ROUND;
    let n = t.to_bits().wrapping_sub(ROUND.to_bits()) as i32;
    let nf = t - ROUND;
    let r = (x - nf * LN2_HI) - nf * LN2_LO;
    let scale = f32::from_bits((n.wrapping_add(127) as u32) << 23);
    exp_reduced(r) * scale
}

/// `e^x − 1`, relatively accurate for small |x| (under 3 ulps there, and
/// under 4 ulps of the result elsewhere); the same range as [`exp`].
#[inline(always)]
pub fn exp_m1(x: f32) -> f32 {
    // Taylor to x⁹/9!: the first omitted term is under 1e-9 relative at |x| = ln 2 / 2.
    let series = x + x
        * x
        * (0.5
            + x * (1.0 / 6.0
                + x * (1.0 / 24.0
                    + x * (1.0 / 120.0
                        + x * (1.0 / 720.0 + x * (1.0 / 5_040.0 + x * (1.0 / 40_320.0 + x / 362_880.0)))))));
    let far = exp(x) - 1.0;
    if x.abs() < EXPM1_SERIES { series } else { far }
}

/// `ln(1 + x)` for `x ∈ [0, 1]` with an absolute error under 1.5e-7 (2 ulps at most): `2 ·
/// atanh(s)` with `s = x / (2 + x) ∈ [0, 1/3]`, its odd series to `s¹⁷`.
#[inline(always)]
pub fn ln_1p_unit(x: f32) -> f32 {
    let s = x / (2.0 + x);
    let s2 = s * s;
    let p = 1.0
        + s2 * (1.0 / 3.0
            + s2 * (1.0 / 5.0
                + s2 * (1.0 / 7.0
                    + s2 * (1.0 / 9.0 + s2 * (1.0 / 11.0 + s2 * (1.0 / 13.0 + s2 * (1.0 / 15.0 + s2 / 17.0)))))));
    2.0 * s * p
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `count + 1` evenly spaced points of `[lo, hi]`, ends included.
    fn samples(lo: f32, hi: f32, count: usize) -> impl Iterator<Item = f32> {
        (0..=count).map(move |i| lo + (hi - lo) * (i as f32 / count as f32))
    }

    fn ulps(got: f32, want: f64) -> f64 {
        let ulp = f64::from(f32::EPSILON) * want.abs().max(f64::from(f32::MIN_POSITIVE));
        (f64::from(got) - want).abs() / ulp
    }

    #[test]
    fn exp_is_within_two_ulps_of_f64_and_clamps_at_the_normal_range() {
        for x in samples(-87.3, 88.0, 400_000).chain([0.0, -0.0, 1e-8, -1e-8, 0.5, -0.5]) {
            let e = ulps(exp(x), f64::from(x).exp());
            assert!(e <= 2.0, "exp({x}) = {}, {e} ulps from {}", exp(x), f64::from(x).exp());
        }
        assert_eq!(exp(-200.0), exp(EXP_MIN));
        assert!(exp(-200.0).is_normal() && exp(-200.0) > 0.0);
        assert_eq!(exp(1000.0), exp(EXP_MAX));
        assert!(exp(f32::NAN).is_nan());
    }

    #[test]
    fn exp_m1_is_relatively_exact_near_zero_and_within_four_ulps_elsewhere() {
        let tiny = [1e-30f32, -1e-30, 1e-7, -1e-7, 1e-4, -3e-4];
        for x in samples(-87.0, 10.0, 400_000).chain(samples(-0.4, 0.4, 100_000)).chain(tiny) {
            let want = f64::from(x).exp_m1();
            let e = ulps(exp_m1(x), want);
            assert!(e <= 4.0, "expm1({x}) = {}, {e} ulps from {want}", exp_m1(x));
        }
        // Both sides of the switch to exp(x) − 1.
        for x in [EXPM1_SERIES, -EXPM1_SERIES, f32::from_bits(EXPM1_SERIES.to_bits() - 1)] {
            assert!(ulps(exp_m1(x), f64::from(x).exp_m1()) <= 4.0, "at the switch, x = {x}");
        }
    }

    #[test]
    fn ln_1p_unit_is_within_its_absolute_bound_on_the_unit_interval() {
        for x in samples(0.0, 1.0, 400_000).chain([1e-38, 1e-20, 1e-8, f32::MIN_POSITIVE]) {
            let want = f64::from(x).ln_1p();
            let err = (f64::from(ln_1p_unit(x)) - want).abs();
            assert!(err <= 1.5e-7, "ln(1 + {x}) = {}, want {want} (error {err})", ln_1p_unit(x));
            // Relatively exact for tiny x too (no 1 + x rounding).
            assert!(err <= 4.0 * f64::from(f32::EPSILON) * want.max(1e-45) + 1e-45, "ln(1 + {x}) relative");
        }
    }
}
