//! ReLU multi-layer perceptrons with activation caches and a backward pass.
//!
//! Hidden layers are `Linear → ReLU`, the last layer is linear. The cache keeps
//! each hidden layer's post-ReLU activations (ReLU's derivative is read from
//! them: 1 where the activation is positive) and two scratch buffers for the
//! backward deltas, all sized on first use and then reused, so an update
//! allocates nothing.
//!
//! An input whose leading features repeat across rows (a critic's states
//! under many actions) can go in grouped ([`Mlp::forward_grouped`]): the first
//! layer then computes the repeated part once per group (`crate::grouped`).
//!
//! # Layout
//! - [`Mlp`] — layers built from a width list.
//! - [`MlpCache`] — activations of one forward pass.
//! - [`MlpGrads`] — gradients of every layer.

use rand::Rng;

use crate::grouped::{self, GroupedInput};
use crate::linear::{Init, Linear, LinearGrads};

/// A ReLU MLP.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    /// Layers, input first.
    pub layers: Vec<Linear>,
}

/// Gradients of every layer of an [`Mlp`].
#[derive(Debug, Clone, PartialEq)]
pub struct MlpGrads {
    /// Per layer, input first.
    pub layers: Vec<LinearGrads>,
}

/// Activations of one forward pass.
#[derive(Debug, Default, Clone)]
pub struct MlpCache {
    rows: usize,
    hidden: Vec<Vec<f32>>,
    out: Vec<f32>,
    delta: Vec<f32>,
    delta_next: Vec<f32>,
    /// Grouped input only: the first layer's per-group part, then the
    /// per-group sums of its deltas.
    prefix_out: Vec<f32>,
    group_sums: Vec<f32>,
}

/// What the first layer reads.
#[derive(Clone, Copy)]
enum Input<'a> {
    Dense(&'a [f32]),
    Grouped(&'a GroupedInput<'a>),
}

impl MlpCache {
    /// The output of the last forward pass, `[rows, out_dim]`.
    pub fn output(&self) -> &[f32] {
        &self.out
    }
}

impl Mlp {
    /// `widths = [in, hidden…, out]`; hidden layers use `hidden_init`, the last `last_init`.
    pub fn new<R: Rng + ?Sized>(widths: &[usize], hidden_init: Init, last_init: Init, rng: &mut R) -> Self {
        assert!(widths.len() >= 2, "an MLP needs an input and an output width");
        let last = widths.len() - 2;
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| Linear::new(w[0], w[1], if i == last { last_init } else { hidden_init }, rng))
            .collect();
        Self { layers }
    }

    /// Input features.
    pub fn in_dim(&self) -> usize {
        self.layers[0].in_dim
    }

    /// Output features.
    pub fn out_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].out_dim
    }

    /// Zero gradients shaped like this network.
    pub fn zero_grads(&self) -> MlpGrads {
        MlpGrads { layers: self.layers.iter().map(Linear::zero_grads).collect() }
    }

    /// Runs `x[rows, in]` through the network; the output is `cache.output()`.
    pub fn forward<'c>(&self, x: &[f32], rows: usize, cache: &'c mut MlpCache) -> &'c [f32] {
        self.forward_from(Input::Dense(x), rows, cache)
    }

    /// [`Self::forward`] on the rows of a grouped input, its repeated prefixes
    /// multiplied once each.
    pub fn forward_grouped<'c>(&self, x: &GroupedInput<'_>, cache: &'c mut MlpCache) -> &'c [f32] {
        self.forward_from(Input::Grouped(x), x.rows(), cache)
    }

    fn forward_from<'c>(&self, x: Input<'_>, rows: usize, cache: &'c mut MlpCache) -> &'c [f32] {
        let hidden_layers = self.layers.len() - 1;
        cache.rows = rows;
        cache.hidden.resize_with(hidden_layers, Vec::new);
        let first = |layer: &Linear, y: &mut [f32], prefix_out: &mut Vec<f32>, relu: bool| match x {
            Input::Dense(x) => layer.forward_activated(x, rows, y, relu),
            Input::Grouped(x) => grouped::forward(layer, x, y, prefix_out, relu),
        };
        for i in 0..hidden_layers {
            let layer = &self.layers[i];
            let (before, after) = cache.hidden.split_at_mut(i);
            let h = &mut after[0];
            h.resize(rows * layer.out_dim, 0.0);
            if i == 0 {
                first(layer, h, &mut cache.prefix_out, true);
            } else {
                layer.forward_activated(&before[i - 1], rows, h, true);
            }
        }
        let last = &self.layers[hidden_layers];
        cache.out.resize(rows * last.out_dim, 0.0);
        if hidden_layers == 0 {
            first(last, &mut cache.out, &mut cache.prefix_out, false);
        } else {
            last.forward(&cache.hidden[hidden_layers - 1], rows, &mut cache.out);
        }
        &cache.out
    }

    /// Backward of the last [`Self::forward`] on `x` for upstream `d_out[rows, out]`:
    /// writes (or adds, with `accumulate`) parameter gradients into `grads`, and
    /// dL/dx into `d_x` if given.
    pub fn backward(
        &self,
        x: &[f32],
        cache: &mut MlpCache,
        d_out: &[f32],
        grads: &mut MlpGrads,
        accumulate: bool,
        d_x: Option<&mut [f32]>,
    ) {
        self.backward_from(Input::Dense(x), cache, d_out, grads, accumulate, d_x);
    }

    /// Backward of the last [`Self::forward_grouped`] on `x`: parameter
    /// gradients only (a grouped input is data, not trained).
    pub fn backward_grouped(
        &self,
        x: &GroupedInput<'_>,
        cache: &mut MlpCache,
        d_out: &[f32],
        grads: &mut MlpGrads,
        accumulate: bool,
    ) {
        self.backward_from(Input::Grouped(x), cache, d_out, grads, accumulate, None);
    }

    fn backward_from(
        &self,
        x: Input<'_>,
        cache: &mut MlpCache,
        d_out: &[f32],
        grads: &mut MlpGrads,
        accumulate: bool,
        mut d_x: Option<&mut [f32]>,
    ) {
        let rows = cache.rows;
        let n = self.layers.len();
        let max_width = self.layers.iter().map(|l| l.in_dim.max(l.out_dim)).max().unwrap_or(0);
        cache.delta.resize(rows * max_width, 0.0);
        cache.delta_next.resize(rows * max_width, 0.0);
        // The last layer reads `d_out` in place and sums its own bias gradient;
        // every layer below gets its bias gradient from the pass that applies
        // its ReLU mask, so each delta is read once outside the GEMMs.
        let last = &self.layers[n - 1];
        if n == 1 {
            match x {
                Input::Dense(x) => last.backward(x, rows, d_out, &mut grads.layers[0], accumulate, d_x),
                Input::Grouped(x) => {
                    grouped::sum_by_group(&d_out[..rows * last.out_dim], x, last.out_dim, &mut cache.group_sums);
                    grouped::bias_grads(&cache.group_sums, last.out_dim, &mut grads.layers[0].b, accumulate);
                    grouped::weight_grads(last, x, d_out, &cache.group_sums, &mut grads.layers[0].w, accumulate);
                }
            }
            return;
        }
        let d_in = Some(&mut cache.delta[..rows * last.in_dim]);
        last.backward(&cache.hidden[n - 2], rows, d_out, &mut grads.layers[n - 1], accumulate, d_in);
        for i in (0..n - 1).rev() {
            let layer = &self.layers[i];
            let delta = &mut cache.delta[..rows * layer.out_dim];
            if let (0, Input::Grouped(x)) = (i, x) {
                let grads = &mut grads.layers[0];
                let (h, sums) = (&cache.hidden[0], &mut cache.group_sums);
                grouped::backward_hidden(layer, x, h, delta, sums, &mut grads.w, &mut grads.b, accumulate);
                break;
            }
            // Through this layer's ReLU: zero where it was inactive (an
            // unconditional select, so the loop vectorises), then dL/db.
            relu_mask_bias_grad(delta, &cache.hidden[i], layer.out_dim, &mut grads.layers[i].b, accumulate);
            let delta = &cache.delta[..rows * layer.out_dim];
            let (input, d_in) = match (i, x) {
                (0, Input::Dense(x)) => (x, d_x.take()),
                _ => (&cache.hidden[i - 1][..], Some(&mut cache.delta_next[..rows * layer.in_dim])),
            };
            layer.backward_products(input, rows, delta, &mut grads.layers[i].w, accumulate, d_in);
            std::mem::swap(&mut cache.delta, &mut cache.delta_next);
        }
    }
}

impl Mlp {
    /// dL/dx of the last forward pass without parameter gradients (e.g. the
    /// policy loss through a critic that this loss must not train).
    pub fn backward_input(&self, cache: &mut MlpCache, d_out: &[f32], d_x: &mut [f32]) {
        let rows = cache.rows;
        let n = self.layers.len();
        let max_width = self.layers.iter().map(|l| l.in_dim.max(l.out_dim)).max().unwrap_or(0);
        cache.delta.resize(rows * max_width, 0.0);
        cache.delta_next.resize(rows * max_width, 0.0);
        if n == 1 {
            self.layers[0].backward_input(rows, d_out, d_x);
            return;
        }
        self.layers[n - 1].backward_input(rows, d_out, &mut cache.delta[..rows * self.layers[n - 1].in_dim]);
        for i in (0..n - 1).rev() {
            let layer = &self.layers[i];
            relu_mask(&mut cache.delta[..rows * layer.out_dim], &cache.hidden[i]);
            let delta = &cache.delta[..rows * layer.out_dim];
            if i == 0 {
                layer.backward_input(rows, delta, d_x);
                break;
            }
            layer.backward_input(rows, delta, &mut cache.delta_next[..rows * layer.in_dim]);
            std::mem::swap(&mut cache.delta, &mut cache.delta_next);
        }
    }

    /// `self = (1 − tau) · self + tau · online` (Polyak averaging of a target network).
    pub fn polyak_from(&mut self, online: &Mlp, tau: f32) {
        for (t, o) in self.layers.iter_mut().zip(&online.layers) {
            for (tw, ow) in t.w.iter_mut().zip(&o.w) {
                *tw += tau * (ow - *tw);
            }
            for (tb, ob) in t.b.iter_mut().zip(&o.b) {
                *tb += tau * (ob - *tb);
            }
        }
    }
}

/// `d ← d · 1[h > 0]`: ReLU's derivative read from its output.
fn relu_mask(d: &mut [f32], h: &[f32]) {
    for (d, &h) in d.iter_mut().zip(h) {
        *d = if h > 0.0 { *d } else { 0.0 };
    }
}

/// [`relu_mask`] on `d[rows, width]`, and in the same pass the column sums of
/// the masked `d` written (or added, with `accumulate`) into `bias_grad`: the
/// layer's dL/db, summed row by row in the order [`Linear::backward`] uses.
fn relu_mask_bias_grad(d: &mut [f32], h: &[f32], width: usize, bias_grad: &mut [f32], accumulate: bool) {
    if !accumulate {
        bias_grad.iter_mut().for_each(|g| *g = 0.0);
    }
    for (d_row, h_row) in d.chunks_exact_mut(width).zip(h.chunks_exact(width)) {
        for ((d, &h), g) in d_row.iter_mut().zip(h_row).zip(bias_grad.iter_mut()) {
            *d = if h > 0.0 { *d } else { 0.0 };
            *g += *d;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    /// L = Σ c ⊙ f(x) in f64 from the f32 forward.
    fn loss(mlp: &Mlp, x: &[f32], rows: usize, c: &[f32]) -> f64 {
        let mut cache = MlpCache::default();
        mlp.forward(x, rows, &mut cache).iter().zip(c).map(|(&o, &c)| f64::from(o) * f64::from(c)).sum()
    }

    #[test]
    fn backward_matches_finite_differences() {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let widths = [3, 6, 5, 2];
        let mut mlp = Mlp::new(&widths, Init::LecunNormal, Init::LecunNormal, &mut rng);
        // Biases away from zero so no ReLU sits on its kink under the perturbation.
        for layer in &mut mlp.layers {
            layer.b.iter_mut().enumerate().for_each(|(i, b)| *b = 0.3 * ((i % 3) as f32 - 1.0));
        }
        let rows = 4;
        let x: Vec<f32> = (0..rows * 3).map(|i| ((i as f32) * 0.77).sin()).collect();
        let c: Vec<f32> = (0..rows * 2).map(|i| ((i as f32) * 1.3).cos()).collect();

        let mut cache = MlpCache::default();
        mlp.forward(&x, rows, &mut cache);
        let mut grads = mlp.zero_grads();
        let mut d_x = vec![0.0; rows * 3];
        mlp.backward(&x, &mut cache, &c, &mut grads, false, Some(&mut d_x));

        let h = 1e-3f32;
        let check = |analytic: f32, plus: f64, minus: f64, what: &str| {
            let fd = (plus - minus) / (2.0 * f64::from(h));
            let tol = 2e-3 * (1.0 + fd.abs());
            assert!((f64::from(analytic) - fd).abs() < tol, "{what}: analytic {analytic}, finite difference {fd}");
        };
        for l in 0..mlp.layers.len() {
            for p in 0..mlp.layers[l].w.len() {
                let mut m = mlp.clone();
                m.layers[l].w[p] += h;
                let plus = loss(&m, &x, rows, &c);
                m.layers[l].w[p] -= 2.0 * h;
                let minus = loss(&m, &x, rows, &c);
                check(grads.layers[l].w[p], plus, minus, &format!("layer {l} w[{p}]"));
            }
            for p in 0..mlp.layers[l].b.len() {
                let mut m = mlp.clone();
                m.layers[l].b[p] += h;
                let plus = loss(&m, &x, rows, &c);
                m.layers[l].b[p] -= 2.0 * h;
                let minus = loss(&m, &x, rows, &c);
                check(grads.layers[l].b[p], plus, minus, &format!("layer {l} b[{p}]"));
            }
        }
        for p in 0..x.len() {
            let mut xp = x.clone();
            xp[p] += h;
            let plus = loss(&mlp, &xp, rows, &c);
            xp[p] -= 2.0 * h;
            let minus = loss(&mlp, &xp, rows, &c);
            check(d_x[p], plus, minus, &format!("x[{p}]"));
        }

        // The input-only pass gives the same dL/dx.
        let mut d_x_only = vec![0.0; rows * 3];
        mlp.forward(&x, rows, &mut cache);
        mlp.backward_input(&mut cache, &c, &mut d_x_only);
        for (a, b) in d_x_only.iter().zip(&d_x) {
            assert!((a - b).abs() < 1e-6);
        }

        // Accumulating twice doubles the gradient.
        let mut twice = grads.clone();
        mlp.forward(&x, rows, &mut cache);
        mlp.backward(&x, &mut cache, &c, &mut twice, true, None);
        for (a, b) in twice.layers[0].w.iter().zip(&grads.layers[0].w) {
            assert!((a - 2.0 * b).abs() < 1e-5);
        }
    }
}
