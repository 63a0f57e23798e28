//! The tanh-squashed Gaussian policy head of SAC / CQL, with analytic gradients.
//!
//! This is `TanhGaussianPolicy` + `ReparameterizedTanhGaussian` of the reference
//! JAX CQL code (young-geng/JaxCQL) without the network: the policy MLP produces
//! the raw outputs, this head turns them into squashed actions and their
//! log-densities, and maps upstream gradients back onto the raw outputs and the
//! head's two learned scalars.
//!
//! # Layout
//! All buffers are row-major `f32`, one row per state; `A` is the action
//! dimension.
//! - `net_out [rows, 2A]`: per row `mean[0..A]` then `raw_log_std[A..2A]`
//!   (the split order of `jnp.split(out, 2, axis=-1)`).
//! - `eps [rows, A]`: standard-normal noise, owned by the caller (fill it with
//!   [`standard_normal`]); ignored in deterministic mode.
//! - `action_out [rows, A]`, `log_prob_out [rows]`: outputs.
//! - `d_action [rows, A]`, `d_log_prob [rows]`: upstream gradients;
//!   `d_net_out [rows, 2A]` is overwritten with the gradient w.r.t. `net_out`.
//! - [`HeadCache`]: the per-element intermediates of the last forward pass,
//!   sized once for the largest batch and reused (no allocation in the hot path).
//!
//! # Formulas
//! With learned scalars `m = log_std_multiplier` (init 1) and
//! `b = log_std_offset` (init −1), per element `j` of a row:
//! ```text
//! pre_j     = m·raw_j + b
//! log_std_j = clamp(pre_j, −20, 2)          std_j = exp(log_std_j)
//! z_j       = eps_j   (sampled)  |  0   (deterministic)
//! u_j       = mean_j + std_j·z_j            action_j = tanh(u_j)
//! log_prob  = Σ_j [ −½ z_j² − log_std_j − ½ ln(2π) ] − Σ_j ln(1 − tanh(u_j)²)
//! ln(1 − tanh(u)²) = 2·(ln 2 − |u| − softplus(−2|u|))
//! ```
//! The last line is the stable form used by distrax's `Tanh` bijector
//! (`2(ln 2 − u − softplus(−2u))`), written with `|u|` because the quantity is
//! even in `u` and the `|u|` form has no cancellation for either sign: the
//! naive `ln(1 − tanh(u)²)` in `f32` is off by ~0.06 at `|u| = 8` and is
//! `−∞` from `|u| ≈ 9` on, where `tanh` rounds to 1.
//!
//! Deterministic mode is the reference's `deterministic=True`: the action is
//! `tanh(mean)` and its log-probability is the density at `u = mean`, i.e. the
//! formula with `z = 0`.
//!
//! Backward (reparameterised: `z` is held fixed, `u` moves with the parameters,
//! so the Gaussian term depends only on `log_std`):
//! ```text
//! g_u       = d_action·(1 − tanh(u)²) + d_log_prob·2·tanh(u)
//! d_mean    = g_u
//! g_log_std = g_u·std·z − d_log_prob
//! g_pre     = g_log_std where −20 ≤ pre ≤ 2, else 0   (clamped ⇒ no gradient)
//! d_raw     = m·g_pre,   d_m = Σ raw·g_pre,   d_b = Σ g_pre
//! ```
//! `1 − tanh(u)²` in `g_u` is `4e/(1 + e)²` with `e = e^{−2|u|}` (`squash`),
//! not `1 − a²`, which loses all precision once `tanh(u)` rounds near 1. The
//! exponentials and the log come from `vector_math` (no libm calls), so the
//! forward pass's loop over elements vectorises.

use crate::vector_math;
use rand_distr::StandardNormal;

/// Lower clamp of `log_std` (reference: `jnp.clip(log_std, -20.0, 2.0)`).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of `log_std`.
pub const LOG_STD_MAX: f32 = 2.0;

/// `½ ln(2π)`, the per-dimension normalising constant of a standard normal.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// The squash of `u` and its Jacobian: `(tanh u, 1 − tanh²u, ln(1 − tanh²u))`,
/// from `e = e^{−2|u|}` and `e − 1`, each relatively exact for every |u| (so
/// `tanh` keeps its digits near 0 and 1 − tanh² does not round to 0 where f32
/// `tanh` rounds to ±1): `tanh|u| = −(e − 1)/(1 + e)`, `1 − tanh² = 4e/(1 + e)²` and
/// `ln(1 − tanh²) = 2·(ln 2 − |u| − ln(1 + e))`, the last finite for every |u|.
/// Past |u| ≈ 43.7, `e` stays at `e^{−87.33}` (`vector_math::exp`'s floor),
/// so 1 − tanh² ends near 5e-38 instead of going to 0 through subnormals.
/// No libm calls, so the forward pass's loop over elements vectorises
/// (`vector_math`): with three libm calls per element (`expm1`, `log1p`,
/// `tanh`, and `exp` for the std) libm was ~14 % of a door-open learner's
/// update at 64-64 (docs/BENCHMARKS.md).
#[inline(always)]
fn squash(u: f32) -> (f32, f32, f32) {
    let a = u.abs();
    // Both relatively exact: `e` for 1 − tanh² far out (1 + (e − 1) would
    // cancel there), `e − 1` for tanh near 0. (`exp_m1` evaluates the same
    // `exp` for its far branch; inlined, the compiler may share the two.)
    let e = vector_math::exp(-2.0 * a);
    let e_minus_one = vector_math::exp_m1(-2.0 * a);
    let one_plus_e = 1.0 + e;
    let t = (-e_minus_one / one_plus_e).copysign(u);
    let sech2 = 4.0 * e / (one_plus_e * one_plus_e);
    let log_det = 2.0 * (std::f32::consts::LN_2 - a - vector_math::ln_1p_unit(e));
    (t, sech2, log_det)
}

/// Fills `out` with independent standard-normal draws (the `eps` of
/// [`TanhGaussianHead::forward`]).
pub fn standard_normal(rng: &mut impl rand::Rng, out: &mut [f32]) {
    for x in out {
        *x = rng.sample(StandardNormal);
    }
}

/// Which forward pass filled a [`HeadCache`]; the matching backward checks it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CacheMode {
    /// Nothing computed yet.
    Empty,
    /// [`TanhGaussianHead::forward`] (sampled or deterministic).
    Sampled,
}

/// Per-element intermediates of one forward pass, reused across calls.
///
/// Create it once with the largest batch size; passes with fewer rows reuse the
/// same storage, so the hot path never allocates.
#[derive(Debug, Clone)]
pub struct HeadCache {
    mode: CacheMode,
    rows: usize,
    act_dim: usize,
    /// The standardised noise actually used: `eps`, or 0 (deterministic).
    z: Vec<f32>,
    /// `std = exp(log_std)`.
    std: Vec<f32>,
    /// Scratch of the forward pass: the clamped `log_std`, `u = mean + std·z`
    /// and `ln(1 − tanh(u)²)`, element by element.
    log_std: Vec<f32>,
    u: Vec<f32>,
    log_det: Vec<f32>,
    /// `tanh(u)`.
    tanh_u: Vec<f32>,
    /// `1 − tanh(u)²`, from the stable log.
    sech2: Vec<f32>,
    /// `true` where the pre-clamp `log_std` is inside `[LOG_STD_MIN, LOG_STD_MAX]`
    /// (gradient passes), `false` where the clamp is active (gradient 0).
    pass: Vec<bool>,
}

impl HeadCache {
    /// A cache for up to `max_rows` rows of `act_dim` action dimensions.
    pub fn new(max_rows: usize, act_dim: usize) -> Self {
        let n = max_rows * act_dim;
        Self {
            mode: CacheMode::Empty,
            rows: 0,
            act_dim,
            z: Vec::with_capacity(n),
            std: Vec::with_capacity(n),
            log_std: Vec::with_capacity(n),
            u: Vec::with_capacity(n),
            log_det: Vec::with_capacity(n),
            tanh_u: Vec::with_capacity(n),
            sech2: Vec::with_capacity(n),
            pass: Vec::with_capacity(n),
        }
    }

    /// Rows of the last forward pass (0 before any).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Sizes the buffers for `rows` rows; only grows storage past the largest
    /// size seen so far (`Vec::resize` within capacity does not allocate).
    fn prepare(&mut self, rows: usize, act_dim: usize, mode: CacheMode) {
        let n = rows * act_dim;
        self.mode = mode;
        self.rows = rows;
        self.act_dim = act_dim;
        self.z.resize(n, 0.0);
        self.std.resize(n, 0.0);
        self.log_std.resize(n, 0.0);
        self.u.resize(n, 0.0);
        self.log_det.resize(n, 0.0);
        self.tanh_u.resize(n, 0.0);
        self.sech2.resize(n, 0.0);
        self.pass.resize(n, false);
    }
}

/// The tanh-squashed Gaussian head: turns `[mean | raw_log_std]` rows into
/// actions in `(−1, 1)^A` and their log-densities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TanhGaussianHead {
    /// Learned scale `m` of the raw log-std (init 1.0).
    pub log_std_multiplier: f32,
    /// Learned offset `b` of the raw log-std (init −1.0).
    pub log_std_offset: f32,
    /// Action dimension `A`; the network emits `2A` floats per row.
    pub act_dim: usize,
}

impl TanhGaussianHead {
    /// A head for `act_dim` action dimensions with the reference initial
    /// scalars (`multiplier = 1`, `offset = −1`).
    pub fn new(act_dim: usize) -> Self {
        Self { log_std_multiplier: 1.0, log_std_offset: -1.0, act_dim }
    }

    /// Clamped log-std of one raw output, and whether the clamp let it through.
    #[inline]
    fn log_std(&self, raw: f32) -> (f32, bool) {
        let pre = self.log_std_multiplier * raw + self.log_std_offset;
        // Inclusive bounds: the gradient passes at exactly ±bound (measure zero).
        (pre.clamp(LOG_STD_MIN, LOG_STD_MAX), (LOG_STD_MIN..=LOG_STD_MAX).contains(&pre))
    }

    /// Reparameterised sample and its log-probability.
    ///
    /// `net_out [rows, 2A]`, `eps [rows, A]` → `action_out [rows, A]`,
    /// `log_prob_out [rows]`; fills `cache` for [`Self::backward`]. With
    /// `deterministic`, `u = mean` (`eps` is not read) and the log-probability
    /// is that of `tanh(mean)`.
    ///
    /// # Panics
    /// If a buffer length does not match `rows` and `act_dim`.
    #[allow(clippy::too_many_arguments)] // the caller owns every buffer
    pub fn forward(
        &self,
        net_out: &[f32],
        eps: &[f32],
        rows: usize,
        deterministic: bool,
        cache: &mut HeadCache,
        action_out: &mut [f32],
        log_prob_out: &mut [f32],
    ) {
        let a_dim = self.act_dim;
        assert_eq!(net_out.len(), rows * 2 * a_dim, "net_out must be [rows, 2A]");
        if !deterministic {
            assert_eq!(eps.len(), rows * a_dim, "eps must be [rows, A]");
        }
        assert_eq!(action_out.len(), rows * a_dim, "action_out must be [rows, A]");
        assert_eq!(log_prob_out.len(), rows, "log_prob_out must be [rows]");
        cache.prepare(rows, a_dim, CacheMode::Sampled);

        // Gather each element's clamped log-std, mean and noise (no libm here) ...
        for r in 0..rows {
            let out = &net_out[r * 2 * a_dim..(r + 1) * 2 * a_dim];
            let (mean, raw) = out.split_at(a_dim);
            for j in 0..a_dim {
                let k = r * a_dim + j;
                let (log_std, pass) = self.log_std(raw[j]);
                cache.log_std[k] = log_std;
                cache.pass[k] = pass;
                cache.u[k] = mean[j];
                cache.z[k] = if deterministic { 0.0 } else { eps[k] };
            }
        }
        // ... then the transcendental part over contiguous elements, which vectorises.
        let (log_std, std, u, z) = (&cache.log_std, &mut cache.std, &mut cache.u, &cache.z);
        for (((s, &ls), u), &z) in std.iter_mut().zip(log_std).zip(u.iter_mut()).zip(z) {
            *s = vector_math::exp(ls);
            *u += *s * z;
        }
        let (t_out, sech2_out, log_det_out) = (&mut cache.tanh_u, &mut cache.sech2, &mut cache.log_det);
        for (((&u, t), s2), ld) in
            cache.u.iter().zip(t_out.iter_mut()).zip(sech2_out.iter_mut()).zip(log_det_out.iter_mut())
        {
            (*t, *s2, *ld) = squash(u);
        }
        if deterministic {
            // Deterministic actions are libm's tanh(mean), bit for bit the
            // action `act` serves (behaviour cloning trains on these).
            for (t, &u) in cache.tanh_u.iter_mut().zip(&cache.u) {
                *t = u.tanh();
            }
        }
        action_out.copy_from_slice(&cache.tanh_u);
        for (r, lp_out) in log_prob_out.iter_mut().enumerate() {
            // Row sums in f64: the terms reach ±20 per dimension and differ in
            // sign, so an f32 sum would cost a few ulps of the row value.
            let mut lp = 0.0f64;
            for k in r * a_dim..(r + 1) * a_dim {
                let z = f64::from(cache.z[k]);
                lp += -0.5 * z * z - f64::from(cache.log_std[k]) - HALF_LN_2PI - f64::from(cache.log_det[k]);
            }
            *lp_out = lp as f32;
        }
    }

    /// Gradients of a scalar loss through [`Self::forward`].
    ///
    /// Takes the same `net_out` and the `cache` of that forward pass, upstream
    /// `d_action [rows, A]` and `d_log_prob [rows]`; overwrites
    /// `d_net_out [rows, 2A]` and returns `(d_log_std_multiplier,
    /// d_log_std_offset)` summed over all rows. The noise is taken from the
    /// cache (held fixed: reparameterisation). Where `log_std` is clamped its
    /// gradient is 0, so that element contributes nothing to `d_raw_log_std`
    /// or to the two scalars.
    ///
    /// # Panics
    /// If `cache` is not from a [`Self::forward`] of `rows` rows, or a buffer
    /// length does not match.
    pub fn backward(
        &self,
        net_out: &[f32],
        rows: usize,
        cache: &HeadCache,
        d_action: &[f32],
        d_log_prob: &[f32],
        d_net_out: &mut [f32],
    ) -> (f32, f32) {
        let a_dim = self.act_dim;
        assert_eq!(cache.mode, CacheMode::Sampled, "cache is not from forward()");
        assert_eq!((cache.rows, cache.act_dim), (rows, a_dim), "cache is from a pass of another shape");
        assert_eq!(net_out.len(), rows * 2 * a_dim, "net_out must be [rows, 2A]");
        assert_eq!(d_action.len(), rows * a_dim, "d_action must be [rows, A]");
        assert_eq!(d_log_prob.len(), rows, "d_log_prob must be [rows]");
        assert_eq!(d_net_out.len(), rows * 2 * a_dim, "d_net_out must be [rows, 2A]");

        let m = self.log_std_multiplier;
        // The scalars sum over every element of the batch: f64 keeps that sum
        // independent of batch size to f32 precision.
        let (mut d_m, mut d_b) = (0.0f64, 0.0f64);
        for r in 0..rows {
            let raw = &net_out[r * 2 * a_dim + a_dim..(r + 1) * 2 * a_dim];
            let (d_mean, d_raw) = d_net_out[r * 2 * a_dim..(r + 1) * 2 * a_dim].split_at_mut(a_dim);
            let g_lp = d_log_prob[r];
            for j in 0..a_dim {
                let k = r * a_dim + j;
                // d(−ln(1 − tanh²u))/du = 2·tanh(u).
                let g_u = d_action[k] * cache.sech2[k] + g_lp * 2.0 * cache.tanh_u[k];
                d_mean[j] = g_u;
                // du/dlog_std = std·z; the Gaussian term contributes −1 per dim.
                let g_pre = if cache.pass[k] { g_u * cache.std[k] * cache.z[k] - g_lp } else { 0.0 };
                d_raw[j] = m * g_pre;
                d_m += f64::from(raw[j]) * f64::from(g_pre);
                d_b += f64::from(g_pre);
            }
        }
        (d_m as f32, d_b as f32)
    }

    /// `log π(a | s)` of given actions `a ∈ (−1, 1)^A` (the reference's
    /// `policy.log_prob(observations, actions)`, which behaviour-cloning
    /// warm-ups maximise), and the gradient of `Σ_r weight · log π(a_r | s_r)`
    /// **added** to `d_net_out` (so it combines with a [`Self::backward`]
    /// written just before); returns that gradient's `(d_log_std_multiplier,
    /// d_log_std_offset)`.
    ///
    /// With `u = atanh(a)` and `z = (u − mean) / std`:
    /// `log π = Σ_j [−½ z² − log_std − ½ ln(2π) − ln(1 − a²)]`,
    /// `d/dmean = z / std`, `d/dlog_std = z² − 1` (0 where clamped). Actions
    /// are clamped to `±(1 − 1e-6)` first: at ±1 the density is undefined.
    ///
    /// # Panics
    /// If a buffer length does not match `rows` and `act_dim`.
    pub fn log_prob_of(
        &self,
        net_out: &[f32],
        actions: &[f32],
        rows: usize,
        weight: f32,
        log_prob_out: &mut [f32],
        d_net_out: &mut [f32],
    ) -> (f32, f32) {
        let a_dim = self.act_dim;
        assert_eq!(net_out.len(), rows * 2 * a_dim, "net_out must be [rows, 2A]");
        assert_eq!(actions.len(), rows * a_dim, "actions must be [rows, A]");
        assert_eq!(log_prob_out.len(), rows, "log_prob_out must be [rows]");
        assert_eq!(d_net_out.len(), rows * 2 * a_dim, "d_net_out must be [rows, 2A]");
        const EDGE: f64 = 1.0 - 1e-6;
        let m = self.log_std_multiplier;
        let (mut d_m, mut d_b) = (0.0f64, 0.0f64);
        for r in 0..rows {
            let out = &net_out[r * 2 * a_dim..(r + 1) * 2 * a_dim];
            let (mean, raw) = out.split_at(a_dim);
            let (d_mean, d_raw) = d_net_out[r * 2 * a_dim..(r + 1) * 2 * a_dim].split_at_mut(a_dim);
            let mut lp = 0.0f64;
            for j in 0..a_dim {
                // f64: atanh near ±1 and (1 − a)(1 + a) lose digits in f32.
                let a = f64::from(actions[r * a_dim + j]).clamp(-EDGE, EDGE);
                let u = a.atanh();
                let (log_std, pass) = self.log_std(raw[j]);
                let log_std = f64::from(log_std);
                let std = log_std.exp();
                let z = (u - f64::from(mean[j])) / std;
                lp += -0.5 * z * z - log_std - HALF_LN_2PI - ((1.0 - a) * (1.0 + a)).ln();
                let w = f64::from(weight);
                d_mean[j] += (w * z / std) as f32;
                let g_pre = if pass { w * (z * z - 1.0) } else { 0.0 };
                d_raw[j] += (f64::from(m) * g_pre) as f32;
                d_m += f64::from(raw[j]) * g_pre;
                d_b += g_pre;
            }
            log_prob_out[r] = lp as f32;
        }
        (d_m as f32, d_b as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    // ---------------------------------------------------------------------
    // Independent f64 reference. It shares no code with the implementation
    // and uses a different (but, in f64 and for |u| ≤ ~300, accurate) form of
    // the squash correction: ln(1 − tanh²u) = −2·ln(cosh u).
    // ---------------------------------------------------------------------

    /// What the reference needs to score rows.
    #[derive(Clone, Copy)]
    enum RefMode<'a> {
        Sampled(&'a [f64]),
        Deterministic,
    }

    /// Reference forward: actions and per-row log-probs, all in f64.
    fn reference(net: &[f64], m: f64, b: f64, a_dim: usize, mode: RefMode<'_>) -> (Vec<f64>, Vec<f64>) {
        let rows = net.len() / (2 * a_dim);
        let (mut act, mut lp) = (vec![0.0; rows * a_dim], vec![0.0; rows]);
        for r in 0..rows {
            for j in 0..a_dim {
                let k = r * a_dim + j;
                let mean = net[r * 2 * a_dim + j];
                let raw = net[r * 2 * a_dim + a_dim + j];
                let log_std = (m * raw + b).clamp(-20.0, 2.0);
                let std = log_std.exp();
                let (u, z) = match mode {
                    RefMode::Sampled(eps) => (mean + std * eps[k], eps[k]),
                    RefMode::Deterministic => (mean, 0.0),
                };
                act[k] = u.tanh();
                let gauss = -0.5 * z * z - log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
                lp[r] += gauss + 2.0 * u.cosh().ln();
            }
        }
        (act, lp)
    }

    fn to64(x: &[f32]) -> Vec<f64> {
        x.iter().map(|&v| f64::from(v)).collect()
    }

    fn assert_close(what: &str, got: f64, want: f64, abs: f64, rel: f64) {
        assert!(
            (got - want).abs() <= abs + rel * want.abs(),
            "{what}: got {got:.9e}, want {want:.9e} (diff {:.3e})",
            (got - want).abs()
        );
    }

    /// A batch exercising: ordinary rows; log_std clamped high, clamped low and
    /// mixed within a row; |u| ≈ 8 and ≈ 12 on both signs (where the naive
    /// f32 `ln(1 − tanh²)` is wrong or −∞).
    fn test_batch(rng: &mut Pcg64, m: f32, b: f32) -> (Vec<f32>, Vec<f32>, usize, usize) {
        let a_dim = 3;
        // raw value giving log_std = target under this (m, b).
        let raw_for = |target: f32| (target - b) / m;
        let mut rows: Vec<[f32; 6]> = Vec::new();
        for _ in 0..4 {
            let mut row = [0.0; 6];
            for v in &mut row[..3] {
                *v = rng.random_range(-1.5..1.5);
            }
            for v in &mut row[3..] {
                *v = rng.random_range(-1.0..1.0);
            }
            rows.push(row);
        }
        // Clamped high (pre = 3.5 and 5), with one unclamped element in the row.
        rows.push([0.2, -0.4, 0.7, raw_for(3.5), raw_for(5.0), raw_for(0.5)]);
        // Clamped low (pre = −24, −30), one unclamped element.
        rows.push([-0.3, 0.9, 0.1, raw_for(-24.0), raw_for(-30.0), raw_for(-1.5)]);
        // Large |u| with small std so u stays near ±8 / ±12 whatever eps is.
        rows.push([8.0, -8.0, 12.0, raw_for(-3.0), raw_for(-2.5), raw_for(-3.0)]);
        rows.push([-12.0, 8.5, -8.0, raw_for(-3.0), raw_for(-2.0), raw_for(-1.0)]);
        let n = rows.len();
        let net: Vec<f32> = rows.into_iter().flatten().collect();
        let mut eps = vec![0.0; n * a_dim];
        standard_normal(rng, &mut eps);
        (net, eps, n, a_dim)
    }

    /// Central-difference gradient of the f64 reference loss
    /// `L = Σ c1·action + Σ c2·log_prob` w.r.t. `net`, `m`, `b`.
    fn fd_gradient(
        net: &[f64],
        m: f64,
        b: f64,
        a_dim: usize,
        mode: RefMode<'_>,
        c1: &[f64],
        c2: &[f64],
    ) -> (Vec<f64>, f64, f64) {
        let loss = |net: &[f64], m: f64, b: f64| {
            let (act, lp) = reference(net, m, b, a_dim, mode);
            act.iter().zip(c1).map(|(a, c)| a * c).sum::<f64>() + lp.iter().zip(c2).map(|(l, c)| l * c).sum::<f64>()
        };
        let h = 1e-6;
        let mut g = vec![0.0; net.len()];
        let mut x = net.to_vec();
        for i in 0..net.len() {
            let x0 = x[i];
            let hi = h * x0.abs().max(1.0);
            x[i] = x0 + hi;
            let lp = loss(&x, m, b);
            x[i] = x0 - hi;
            let lm = loss(&x, m, b);
            x[i] = x0;
            g[i] = (lp - lm) / (2.0 * hi);
        }
        let gm = (loss(net, m + h, b) - loss(net, m - h, b)) / (2.0 * h);
        let gb = (loss(net, m, b + h) - loss(net, m, b - h)) / (2.0 * h);
        (g, gm, gb)
    }

    fn check_gradients(what: &str, got: &[f32], got_m: f32, got_b: f32, want: &[f64], want_m: f64, want_b: f64) {
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert_close(&format!("{what} d_net_out[{i}]"), f64::from(g), w, 1e-4, 1e-3);
        }
        assert_close(&format!("{what} d_multiplier"), f64::from(got_m), want_m, 1e-4, 1e-3);
        assert_close(&format!("{what} d_offset"), f64::from(got_b), want_b, 1e-4, 1e-3);
    }

    /// `log π(a)` of given actions by the change of variables in f64, written
    /// apart from [`TanhGaussianHead::log_prob_of`]: the Gaussian density of
    /// `u = ½ ln((1 + a)/(1 − a))` over `|d a / d u| = 1 − a²`.
    fn reference_log_prob_of(net: &[f64], m: f64, b: f64, a_dim: usize, actions: &[f64]) -> Vec<f64> {
        let rows = net.len() / (2 * a_dim);
        (0..rows)
            .map(|r| {
                (0..a_dim)
                    .map(|j| {
                        let (mean, raw) = (net[r * 2 * a_dim + j], net[r * 2 * a_dim + a_dim + j]);
                        let std = (m * raw + b).clamp(-20.0, 2.0).exp();
                        let a = actions[r * a_dim + j];
                        let u = 0.5 * ((1.0 + a) / (1.0 - a)).ln();
                        // ln of N(u; mean, std) / (1 − a²), in logs: the density
                        // itself underflows far from the mean.
                        -0.5 * ((u - mean) / std).powi(2)
                            - (std * (2.0 * std::f64::consts::PI).sqrt()).ln()
                            - (1.0 - a * a).ln()
                    })
                    .sum()
            })
            .collect()
    }

    #[test]
    fn log_prob_of_given_actions_matches_the_density_and_its_finite_differences() {
        let mut rng = Pcg64::seed_from_u64(11);
        for &(m, b) in &[(1.0f32, -1.0f32), (1.3, 0.4)] {
            let head = TanhGaussianHead { log_std_multiplier: m, log_std_offset: b, act_dim: 3 };
            // The ordinary rows and the one clamped high; not the rows clamped
            // low (std e⁻²⁰ puts a data action 10⁸ deviations out, beyond any
            // f32 gradient) nor the |u| ≈ 12 ones.
            let (net, _, _, a_dim) = test_batch(&mut rng, m, b);
            let rows = 5;
            let net = net[..rows * 2 * a_dim].to_vec();
            let mut actions: Vec<f32> = (0..rows * a_dim).map(|_| rng.random_range(-0.99..0.99)).collect();
            actions[1] = 0.999;
            actions[4] = -0.999;
            let weight = -0.7f32;
            let mut lp = vec![0.0; rows];
            // Added onto what is there: start from a backward's output.
            let before: Vec<f32> = (0..rows * 2 * a_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut d_net = before.clone();
            let (d_m, d_b) = head.log_prob_of(&net, &actions, rows, weight, &mut lp, &mut d_net);

            let (net64, acts64) = (to64(&net), to64(&actions));
            let want = reference_log_prob_of(&net64, f64::from(m), f64::from(b), a_dim, &acts64);
            for (r, (&got, &want)) in lp.iter().zip(&want).enumerate() {
                assert_close(&format!("log π row {r}"), f64::from(got), want, 1e-4, 1e-5);
            }
            let loss = |net: &[f64], m: f64, b: f64| {
                f64::from(weight) * reference_log_prob_of(net, m, b, a_dim, &acts64).iter().sum::<f64>()
            };
            let h = 1e-6;
            let (m64, b64) = (f64::from(m), f64::from(b));
            for i in 0..net.len() {
                let (mut hi, mut lo) = (net64.clone(), net64.clone());
                let step = h * net64[i].abs().max(1.0);
                hi[i] += step;
                lo[i] -= step;
                let fd = (loss(&hi, m64, b64) - loss(&lo, m64, b64)) / (2.0 * step);
                let got = f64::from(d_net[i]) - f64::from(before[i]);
                assert_close(&format!("d_net_out[{i}]"), got, fd, 1e-3, 1e-3);
            }
            let fd_m = (loss(&net64, m64 + h, b64) - loss(&net64, m64 - h, b64)) / (2.0 * h);
            let fd_b = (loss(&net64, m64, b64 + h) - loss(&net64, m64, b64 - h)) / (2.0 * h);
            assert_close("d_multiplier", f64::from(d_m), fd_m, 1e-3, 1e-3);
            assert_close("d_offset", f64::from(d_b), fd_b, 1e-3, 1e-3);
        }
    }

    /// Test 1: analytic backward vs central differences of the f64 reference,
    /// for every element of `net_out` and both scalars; forward values vs the
    /// reference too. Run at the initial scalars and at non-trivial ones.
    #[test]
    fn tanh_gaussian_gradients_match_finite_differences() {
        let mut rng = Pcg64::seed_from_u64(7);
        for &(m, b) in &[(1.0f32, -1.0f32), (0.8, -0.7), (1.3, 0.4)] {
            for deterministic in [false, true] {
                let head = TanhGaussianHead { log_std_multiplier: m, log_std_offset: b, act_dim: 3 };
                let (net, eps, rows, a_dim) = test_batch(&mut rng, m, b);
                let c1: Vec<f32> = (0..rows * a_dim).map(|_| rng.random_range(-2.0..2.0)).collect();
                let c2: Vec<f32> = (0..rows).map(|_| rng.random_range(-2.0..2.0)).collect();

                let mut cache = HeadCache::new(rows, a_dim);
                let (mut act, mut lp) = (vec![0.0; rows * a_dim], vec![0.0; rows]);
                head.forward(&net, &eps, rows, deterministic, &mut cache, &mut act, &mut lp);
                let mut d_net = vec![f32::NAN; rows * 2 * a_dim]; // must be overwritten
                let (dm, db) = head.backward(&net, rows, &cache, &c1, &c2, &mut d_net);

                let (net64, eps64) = (to64(&net), to64(&eps));
                let mode = if deterministic { RefMode::Deterministic } else { RefMode::Sampled(&eps64) };
                let (m64, b64) = (f64::from(m), f64::from(b));
                let what = format!("m={m} b={b} det={deterministic}");

                let (ref_act, ref_lp) = reference(&net64, m64, b64, a_dim, mode);
                for (i, (&a, &w)) in act.iter().zip(&ref_act).enumerate() {
                    assert_close(&format!("{what} action[{i}]"), f64::from(a), w, 1e-6, 0.0);
                }
                for (r, (&l, &w)) in lp.iter().zip(&ref_lp).enumerate() {
                    // ~1e-5 relative catches the naive f32 ln(1 − tanh²) at |u| = 8.
                    assert_close(&format!("{what} log_prob[{r}]"), f64::from(l), w, 2e-5, 2e-6);
                }

                let (fd, fd_m, fd_b) = fd_gradient(&net64, m64, b64, a_dim, mode, &to64(&c1), &to64(&c2));
                check_gradients(&what, &d_net, dm, db, &fd, fd_m, fd_b);

                // The clamped elements really have zero log-std gradient and
                // the unclamped ones in the same rows do not (rows 4 and 5:
                // elements 0, 1 clamped, element 2 free).
                for r in [4, 5] {
                    let g = &d_net[r * 2 * a_dim + a_dim..(r + 1) * 2 * a_dim];
                    assert_eq!((g[0], g[1]), (0.0, 0.0), "{what}: clamped row {r} must have zero log-std grad");
                    assert!(g[2].abs() > 1e-3, "{what}: unclamped element of row {r} lost its gradient");
                }
                assert!(dm.abs() > 1e-3 && db.abs() > 1e-3, "{what}: scalar gradients suspiciously small");
            }
        }
    }

    /// Test 2: for A = 1, the sampled `log_prob` equals the change-of-variables
    /// density `N(atanh(a); mean, std) / (1 − a²)` evaluated in f64 at the
    /// returned action.
    #[test]
    fn tanh_gaussian_log_prob_matches_change_of_variables_density() {
        let head = TanhGaussianHead::new(1);
        // (mean, raw_log_std, eps): std from e^{−3} to e^{2} (clamped), u up to ~2.5.
        let points: [(f32, f32, f32); 7] = [
            (0.0, 1.0, 0.0),
            (0.3, 0.3, 1.2),
            (-1.2, 0.5, -0.7),
            (0.9, -2.0, 2.5),
            (0.1, 4.0, 0.3),
            (-0.5, 1.8, -1.1),
            (1.5, 0.0, 0.9),
        ];
        let rows = points.len();
        let net: Vec<f32> = points.iter().flat_map(|&(mu, raw, _)| [mu, raw]).collect();
        let eps: Vec<f32> = points.iter().map(|p| p.2).collect();
        let mut cache = HeadCache::new(rows, 1);
        let (mut act, mut lp) = (vec![0.0; rows], vec![0.0; rows]);
        head.forward(&net, &eps, rows, false, &mut cache, &mut act, &mut lp);

        for (r, &(mu, raw, _)) in points.iter().enumerate() {
            let a = f64::from(act[r]);
            let std = (f64::from(raw) - 1.0).clamp(-20.0, 2.0).exp();
            let x = a.atanh();
            let normal_pdf =
                (-0.5 * ((x - f64::from(mu)) / std).powi(2)).exp() / (std * (2.0 * std::f64::consts::PI).sqrt());
            let want = (normal_pdf / (1.0 - a * a)).ln();
            assert_close(&format!("log_prob[{r}]"), f64::from(lp[r]), want, 1e-4, 1e-5);
        }
    }

    /// Test 3: the Monte Carlo mean of sampled actions for mean = 0.3,
    /// std = 0.5 matches E[tanh(u)], u ~ N(0.3, 0.5²), by numerical integration,
    /// within 5 standard errors; the second moment too. Also checks the noise.
    #[test]
    fn tanh_gaussian_sample_mean_matches_integral() {
        let (mu, sigma) = (0.3f64, 0.5f64);
        // log_std = raw − 1 = ln 0.5.
        let raw = (sigma.ln() + 1.0) as f32;
        let (e1, e2) = {
            // Trapezoid over ±12σ; the integrand is smooth, so 40k nodes are exact to ~1e-12.
            let n = 40_000;
            let (lo, hi) = (mu - 12.0 * sigma, mu + 12.0 * sigma);
            let dx = (hi - lo) / n as f64;
            let (mut s1, mut s2) = (0.0, 0.0);
            for i in 0..=n {
                let x = lo + i as f64 * dx;
                let w = if i == 0 || i == n { 0.5 } else { 1.0 };
                let pdf = (-0.5 * ((x - mu) / sigma).powi(2)).exp() / (sigma * (2.0 * std::f64::consts::PI).sqrt());
                s1 += w * pdf * x.tanh();
                s2 += w * pdf * x.tanh().powi(2);
            }
            (s1 * dx, s2 * dx)
        };

        let n = 200_000;
        let head = TanhGaussianHead::new(1);
        let mut rng = Pcg64::seed_from_u64(2022);
        let mut eps = vec![0.0; n];
        standard_normal(&mut rng, &mut eps);
        let eps_mean = eps.iter().map(|&e| f64::from(e)).sum::<f64>() / n as f64;
        let eps_var = eps.iter().map(|&e| f64::from(e).powi(2)).sum::<f64>() / n as f64 - eps_mean.powi(2);
        assert!(eps_mean.abs() < 5.0 / (n as f64).sqrt(), "noise mean {eps_mean}");
        assert!((eps_var - 1.0).abs() < 5.0 * (2.0 / n as f64).sqrt(), "noise variance {eps_var}");

        let net: Vec<f32> = (0..n).flat_map(|_| [mu as f32, raw]).collect();
        let mut cache = HeadCache::new(n, 1);
        let (mut act, mut lp) = (vec![0.0; n], vec![0.0; n]);
        head.forward(&net, &eps, n, false, &mut cache, &mut act, &mut lp);
        let m1 = act.iter().map(|&a| f64::from(a)).sum::<f64>() / n as f64;
        let m2 = act.iter().map(|&a| f64::from(a).powi(2)).sum::<f64>() / n as f64;
        let se1 = ((m2 - m1 * m1) / n as f64).sqrt();
        assert!((m1 - e1).abs() < 5.0 * se1, "E[action]: MC {m1} vs integral {e1} (se {se1})");
        let m4 = act.iter().map(|&a| f64::from(a).powi(4)).sum::<f64>() / n as f64;
        let se2 = ((m4 - m2 * m2) / n as f64).sqrt();
        assert!((m2 - e2).abs() < 5.0 * se2, "E[action²]: MC {m2} vs integral {e2} (se {se2})");
        // Guard that the bound is meaningful: the squash visibly shrinks the mean.
        assert!(e1 < 0.9 * mu && 5.0 * se1 < 0.01, "test lost its power: e1={e1} se={se1}");
    }

    /// Test 4: deterministic mode returns exactly tanh(mean), never reads eps
    /// (NaN noise must not leak), and scores the density at u = mean.
    #[test]
    fn tanh_gaussian_deterministic_returns_tanh_mean() {
        let head = TanhGaussianHead::new(2);
        let net = [0.3f32, -2.0, 0.4, -0.2, 9.0, -0.01, 3.0, 0.0];
        let rows = 2;
        let eps = [f32::NAN; 4];
        let mut cache = HeadCache::new(rows, 2);
        let (mut act, mut lp) = (vec![0.0; 4], vec![0.0; rows]);
        head.forward(&net, &eps, rows, true, &mut cache, &mut act, &mut lp);
        for r in 0..rows {
            for j in 0..2 {
                assert_eq!(act[r * 2 + j], std::hint::black_box(net[r * 4 + j]).tanh(), "row {r} dim {j}");
            }
        }
        let (_, want) = reference(&to64(&net), 1.0, -1.0, 2, RefMode::Deterministic);
        for r in 0..rows {
            assert!(lp[r].is_finite());
            assert_close(&format!("det log_prob[{r}]"), f64::from(lp[r]), want[r], 2e-5, 2e-6);
        }
        // Also with an empty eps slice: it is not read.
        head.forward(&net, &[], rows, true, &mut cache, &mut act, &mut lp);
        // black_box: LLVM may const-fold `tanh` with a different rounding than libm.
        assert_eq!(act[0], std::hint::black_box(0.3f32).tanh());
    }

    /// The stable squash correction stays finite and right where f32 tanh
    /// saturates, and the cache is reused without reallocating.
    #[test]
    fn tanh_gaussian_extreme_u_and_cache_reuse() {
        for &u in &[0.0f32, 1e-4, 0.5, -3.0, 8.0, -8.0, 12.0, -20.0, 50.0, -100.0] {
            let want = -2.0 * f64::from(u).cosh().ln();
            assert_close(&format!("ln(1 − tanh²({u}))"), f64::from(squash(u).2), want, 1e-5, 1e-6);
        }
        assert!(squash(100.0).2.is_finite() && squash(-100.0).1 >= 0.0);

        // d action / d mean = 1 − tanh²(u) must stay relatively accurate where
        // tanh(u) rounds near 1 (the naive f32 `1 − a²` is ~7% off at u = 8 and
        // 0 at u = 12). Deterministic mode makes u = mean exactly.
        let head1 = TanhGaussianHead::new(1);
        let means = [8.0f32, -8.0, 12.0, -12.0, 0.7];
        let rows = means.len();
        let net: Vec<f32> = means.iter().flat_map(|&mu| [mu, 0.0]).collect();
        let mut cache1 = HeadCache::new(rows, 1);
        let (mut act, mut lp) = (vec![0.0; rows], vec![0.0; rows]);
        head1.forward(&net, &[], rows, true, &mut cache1, &mut act, &mut lp);
        let mut d = vec![f32::NAN; rows * 2];
        head1.backward(&net, rows, &cache1, &vec![1.0; rows], &vec![0.0; rows], &mut d);
        for (r, &mu) in means.iter().enumerate() {
            let want = f64::from(mu).cosh().powi(-2);
            assert_close(&format!("d tanh/du at {mu}"), f64::from(d[2 * r]), want, 0.0, 1e-5);
        }

        let head = TanhGaussianHead::new(2);
        let mut cache = HeadCache::new(4, 2);
        let ptr = cache.z.as_ptr();
        for rows in [4usize, 1, 3, 4] {
            let net = vec![0.1f32; rows * 4];
            let eps = vec![0.5f32; rows * 2];
            let (mut act, mut lp) = (vec![0.0; rows * 2], vec![0.0; rows]);
            head.forward(&net, &eps, rows, false, &mut cache, &mut act, &mut lp);
            assert_eq!(cache.rows(), rows);
            let mut d = vec![0.0; rows * 4];
            head.backward(&net, rows, &cache, &act, &lp, &mut d);
        }
        assert_eq!(cache.z.as_ptr(), ptr, "cache reallocated within its capacity");
    }

    /// Every output of the squash against f64 over a sweep of u on both sides
    /// of where it stops taking tanh from libm: tanh within 4 ulps (libm's
    /// f32 tanh is within 1–2), 1 − tanh² and its log within 1e-6 relative.
    #[test]
    fn squash_matches_f64_from_zero_to_far_out() {
        let mut u = -30.0f32;
        while u <= 30.0 {
            let (t, sech2, log_det) = squash(u);
            let x = f64::from(u);
            let want_t = x.tanh();
            assert!(
                (f64::from(t) - want_t).abs() <= 4.0 * f64::from(f32::EPSILON) * want_t.abs().max(1e-30),
                "tanh({u}) = {t}, want {want_t}"
            );
            let want_sech2 = x.cosh().powi(-2);
            assert_close(&format!("1 − tanh²({u})"), f64::from(sech2), want_sech2, 0.0, 1e-6);
            assert_close(&format!("ln(1 − tanh²({u}))"), f64::from(log_det), want_sech2.ln(), 1e-6, 1e-6);
            u += 0.0137;
        }
        // Near 0, where tanh u ≈ u (no cancellation in the expm1 form), and far
        // out, where 1 − tanh² is tiny but still positive and its log finite.
        for u in [1e-30f32, -1e-7, 3e-4, 0.5, -0.5, 40.0, -60.0, 1e4] {
            let (t, sech2, log_det) = squash(u);
            let want_t = f64::from(u).tanh();
            assert!((f64::from(t) - want_t).abs() <= 4.0 * f64::from(f32::EPSILON) * want_t.abs(), "tanh({u}) = {t}");
            assert!(sech2 > 0.0 && log_det.is_finite(), "at u = {u}: 1 − tanh² = {sech2}, log {log_det}");
            let want_log_det =
                2.0 * (std::f64::consts::LN_2 - f64::from(u).abs() - (-2.0 * f64::from(u).abs()).exp().ln_1p());
            assert_close(&format!("ln(1 − tanh²({u}))"), f64::from(log_det), want_log_det, 1e-6, 1e-6);
        }
    }
}
