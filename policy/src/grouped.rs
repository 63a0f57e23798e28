//! Inputs whose leading features repeat across rows, and the first layer's
//! products on them without the repeats.
//!
//! A critic sees each state with many actions: CQL's regulariser evaluates
//! `Q(s, a)` at 30 sampled actions per state, so of the 8 192 rows of one
//! update only 512 hold distinct states. Written out, the first layer's
//! product `[s, a] · W` spends most of its FLOPs on the state half of rows
//! that repeat (door-open: 39 of 43 inputs). Split `W` by rows into `W_s` (the
//! state's) and `W_a`, and the same layer is
//!
//! - forward: `y_r = act(P_{g(r)} + a_r · W_a)`, `P = S · W_s + b` computed once
//!   per distinct state (`g(r)`: the row's group, its state's index);
//! - weight gradient: `dW_a = Aᵀ · δ`, `dW_s = Sᵀ · G` with `G_g = Σ_{g(r)=g} δ_r`
//!   (the deltas summed per group first), `db = Σ_g G_g`.
//!
//! The same numbers as the written-out product up to the order of the f32
//! sums (`tests::grouped_first_layer_matches_the_written_out_input`).
//!
//! # Layout
//! - [`GroupedInput`] — distinct prefixes, the per-row rest and the row → group map.
//! - [`forward`] — the first layer's forward on it, bias and optional ReLU.
//! - [`backward_hidden`] — a hidden first layer's parameter gradients (ReLU
//!   mask and `G` in one pass over its deltas).
//! - [`sum_by_group`], [`weight_grads`], [`bias_grads`] — `G`, then `dW` from
//!   `δ` and `G`, and `db` from `G`.

use crate::gemm::{Epilogue, Mat, gemm, gemm_then};
use crate::linear::Linear;

/// Rows `[prefix[group[r]], rest[r]]`, `group.len()` of them, without writing
/// the repeated prefixes out. Built only by [`GroupedInput::new`], which checks
/// the shapes the products below rely on.
#[derive(Debug, Clone, Copy)]
pub struct GroupedInput<'a> {
    /// `[groups, prefix_dim]`: each distinct prefix once (e.g. a state).
    prefix: &'a [f32],
    /// Features of one prefix.
    prefix_dim: usize,
    /// `[rows, rest_dim]`: the features that differ row by row (e.g. an action).
    rest: &'a [f32],
    /// Features of one row's rest.
    rest_dim: usize,
    /// `[rows]`: the prefix row of each row.
    group: &'a [u32],
}

impl<'a> GroupedInput<'a> {
    /// The input, its shapes checked.
    ///
    /// # Panics
    /// If a buffer's length disagrees with its shape or a group index is out
    /// of range: a shape bug in the caller, never a consequence of data.
    pub fn new(prefix: &'a [f32], prefix_dim: usize, rest: &'a [f32], rest_dim: usize, group: &'a [u32]) -> Self {
        assert!(prefix_dim > 0 && prefix.len().is_multiple_of(prefix_dim), "grouped input: prefix is not whole rows");
        assert_eq!(rest.len(), group.len() * rest_dim, "grouped input: rest is not one row per group index");
        let groups = prefix.len() / prefix_dim;
        assert!(group.iter().all(|&g| (g as usize) < groups), "grouped input: a group index past the prefixes");
        Self { prefix, prefix_dim, rest, rest_dim, group }
    }

    /// Rows of the input.
    pub fn rows(&self) -> usize {
        self.group.len()
    }

    /// Distinct prefixes.
    pub fn groups(&self) -> usize {
        self.prefix.len() / self.prefix_dim
    }

    /// Features of one written-out row.
    pub fn width(&self) -> usize {
        self.prefix_dim + self.rest_dim
    }

    /// The rows written out, `[rows, width]`: the reference the tests hold the
    /// grouped products to.
    #[cfg(test)]
    fn written_out(&self) -> Vec<f32> {
        let (p, q) = (self.prefix_dim, self.rest_dim);
        let mut out = Vec::with_capacity(self.rows() * self.width());
        for (r, &g) in self.group.iter().enumerate() {
            let g = g as usize;
            out.extend_from_slice(&self.prefix[g * p..(g + 1) * p]);
            out.extend_from_slice(&self.rest[r * q..(r + 1) * q]);
        }
        out
    }
}

/// `y[rows, out] = act([prefix, rest] · W + b)` for the first layer `layer`,
/// with `prefix_out` (resized to `[groups, out]`) keeping `P = prefix · W_s + b`:
/// `rest · W_a` by a GEMM, then one pass adds each row's `P_g` and applies the ReLU.
///
/// # Panics
/// If `layer.in_dim` is not the input's width or `y` is short.
pub fn forward(layer: &Linear, x: &GroupedInput<'_>, y: &mut [f32], prefix_out: &mut Vec<f32>, relu: bool) {
    let (p, q, out) = (x.prefix_dim, x.rest_dim, layer.out_dim);
    assert_eq!(layer.in_dim, p + q, "grouped input: {} features for a layer of {}", p + q, layer.in_dim);
    let rows = x.rows();
    let (w_s, w_a) = layer.w.split_at(p * out);
    prefix_out.resize(x.groups() * out, 0.0);
    let bias = Epilogue { bias: Some(&layer.b), relu: false };
    gemm_then(1.0, Mat::new(x.prefix, x.groups(), p), Mat::new(w_s, p, out), 0.0, prefix_out, bias);
    let y = &mut y[..rows * out];
    gemm(1.0, Mat::new(x.rest, rows, q), Mat::new(w_a, q, out), 0.0, y);
    for (y_row, &g) in y.chunks_exact_mut(out).zip(x.group) {
        let g = g as usize;
        let p_row = &prefix_out[g * out..(g + 1) * out];
        if relu {
            y_row.iter_mut().zip(p_row).for_each(|(v, p)| *v = (*v + p).max(0.0));
        } else {
            y_row.iter_mut().zip(p_row).for_each(|(v, p)| *v += p);
        }
    }
}

/// `sums[groups, width] = Σ_{group[r] = g} delta[r]`.
pub fn sum_by_group(delta: &[f32], x: &GroupedInput<'_>, width: usize, sums: &mut Vec<f32>) {
    sums.clear();
    sums.resize(x.groups() * width, 0.0);
    for (d_row, &g) in delta.chunks_exact(width).zip(x.group) {
        let g = g as usize;
        sums[g * width..(g + 1) * width].iter_mut().zip(d_row).for_each(|(s, d)| *s += d);
    }
}

/// The first layer's `dW` (written, or added with `accumulate`) from the
/// deltas at its output `delta[rows, out]` and their per-group sums
/// `group_sums[groups, out]` ([`sum_by_group`]): `W_s`'s rows from
/// `prefixᵀ · G`, `W_a`'s from `restᵀ · δ`.
pub fn weight_grads(
    layer: &Linear,
    x: &GroupedInput<'_>,
    delta: &[f32],
    group_sums: &[f32],
    grad_w: &mut [f32],
    accumulate: bool,
) {
    let (p, q, out) = (x.prefix_dim, x.rest_dim, layer.out_dim);
    let beta = if accumulate { 1.0 } else { 0.0 };
    let (g_s, g_a) = grad_w[..(p + q) * out].split_at_mut(p * out);
    gemm(1.0, Mat::new(x.prefix, x.groups(), p).t(), Mat::new(group_sums, x.groups(), out), beta, g_s);
    let rows = x.rows();
    gemm(1.0, Mat::new(x.rest, rows, q).t(), Mat::new(&delta[..rows * out], rows, out), beta, g_a);
}

/// The backward of a hidden first layer (`Linear → ReLU`) on a grouped input:
/// one pass over its output deltas `delta[rows, out]` applies the ReLU mask
/// read from `h` (in place) and sums the masked deltas per group into
/// `group_sums`; then [`weight_grads`], and `db = Σ_g G_g`. Written, or added
/// with `accumulate`.
#[allow(clippy::too_many_arguments)]
pub fn backward_hidden(
    layer: &Linear,
    x: &GroupedInput<'_>,
    h: &[f32],
    delta: &mut [f32],
    group_sums: &mut Vec<f32>,
    grad_w: &mut [f32],
    grad_b: &mut [f32],
    accumulate: bool,
) {
    let out = layer.out_dim;
    let delta = &mut delta[..x.rows() * out];
    group_sums.clear();
    group_sums.resize(x.groups() * out, 0.0);
    for ((d_row, h_row), &g) in delta.chunks_exact_mut(out).zip(h.chunks_exact(out)).zip(x.group) {
        let g = g as usize;
        for ((d, &h), s) in d_row.iter_mut().zip(h_row).zip(&mut group_sums[g * out..(g + 1) * out]) {
            *d = if h > 0.0 { *d } else { 0.0 };
            *s += *d;
        }
    }
    weight_grads(layer, x, delta, group_sums, grad_w, accumulate);
    bias_grads(group_sums, out, grad_b, accumulate);
}

/// `db = Σ_g G_g` from the per-group delta sums (written, or added with `accumulate`).
pub fn bias_grads(group_sums: &[f32], width: usize, grad_b: &mut [f32], accumulate: bool) {
    if !accumulate {
        grad_b.iter_mut().for_each(|g| *g = 0.0);
    }
    for row in group_sums.chunks_exact(width) {
        grad_b.iter_mut().zip(row).for_each(|(g, s)| *g += s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::Init;
    use crate::mlp::{Mlp, MlpCache};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= 1e-5 * (1.0 + y.abs()), "{what}[{i}]: grouped {x}, written out {y}");
        }
    }

    /// Groups used once, many times and not at all, in no particular order;
    /// every width the MLP supports (hidden layers, and a lone linear layer),
    /// narrow and wide rests.
    #[test]
    fn grouped_first_layer_matches_the_written_out_input() {
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        let nets: [(usize, usize, &[usize]); 5] =
            [(5, 2, &[16, 9, 1]), (5, 2, &[3]), (5, 2, &[40, 2]), (3, 18, &[21, 1]), (3, 18, &[5])];
        for (p, q, rest_widths) in nets {
            let widths: Vec<usize> = std::iter::once(p + q).chain(rest_widths.iter().copied()).collect();
            let mlp = Mlp::new(&widths, Init::LecunNormal, Init::LecunNormal, &mut rng);
            let groups = 6;
            let group: Vec<u32> = [0, 1, 2, 3, 3, 3, 3, 5, 5, 1, 0, 3, 5].to_vec();
            let rows = group.len();
            assert!(!group.contains(&4), "one group unused");
            let prefix: Vec<f32> = (0..groups * p).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let rest: Vec<f32> = (0..rows * q).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            let x = GroupedInput::new(&prefix, p, &rest, q, &group);
            let dense = x.written_out();
            let out_dim = *widths.last().unwrap();
            let d_out: Vec<f32> = (0..rows * out_dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();

            let mut c_dense = MlpCache::default();
            let y_dense = mlp.forward(&dense, rows, &mut c_dense).to_vec();
            let mut g_dense = mlp.zero_grads();
            mlp.backward(&dense, &mut c_dense, &d_out, &mut g_dense, false, None);

            let mut c_grouped = MlpCache::default();
            let y_grouped = mlp.forward_grouped(&x, &mut c_grouped).to_vec();
            close(&y_grouped, &y_dense, "output");
            let mut g_grouped = mlp.zero_grads();
            mlp.backward_grouped(&x, &mut c_grouped, &d_out, &mut g_grouped, false);
            for (l, (a, b)) in g_grouped.layers.iter().zip(&g_dense.layers).enumerate() {
                close(&a.w, &b.w, &format!("{widths:?} layer {l} dW"));
                close(&a.b, &b.b, &format!("{widths:?} layer {l} db"));
            }
            // Accumulating adds the same gradient again.
            mlp.forward_grouped(&x, &mut c_grouped);
            mlp.backward_grouped(&x, &mut c_grouped, &d_out, &mut g_grouped, true);
            let doubled: Vec<f32> = g_dense.layers[0].w.iter().map(|g| 2.0 * g).collect();
            close(&g_grouped.layers[0].w, &doubled, "accumulated dW");
        }
    }

    #[test]
    #[should_panic(expected = "group index past the prefixes")]
    fn a_group_past_the_prefixes_is_a_shape_bug() {
        let _ = GroupedInput::new(&[0.0; 4], 2, &[0.0; 3], 1, &[0, 1, 2]);
    }
}
