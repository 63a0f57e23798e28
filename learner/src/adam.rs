//! Adam (Kingma & Ba) with bias correction, optax defaults (β₁ 0.9, β₂ 0.999,
//! ε 1e-8), over the buffers of a network.
//!
//! # Layout
//! - [`AdamConfig`] — hyper-parameters.
//! - [`Adam`] — moment buffers for one [`Mlp`] (or any list of buffers).

use stride_policy::mlp::{Mlp, MlpGrads};

/// Adam hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Denominator floor.
    pub eps: f32,
}

impl AdamConfig {
    /// Defaults with learning rate `lr`.
    pub fn with_lr(lr: f32) -> Self {
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

/// Moments for a set of parameter buffers.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// Hyper-parameters.
    pub config: AdamConfig,
    /// Steps taken.
    pub step: u64,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
}

impl Adam {
    /// Zero moments for buffers of these lengths.
    pub fn new(config: AdamConfig, lens: &[usize]) -> Self {
        Self {
            config,
            step: 0,
            m: lens.iter().map(|&n| vec![0.0; n]).collect(),
            v: lens.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// Zero moments for every weight and bias of `mlp`.
    pub fn for_mlp(config: AdamConfig, mlp: &Mlp) -> Self {
        let lens: Vec<usize> = mlp.layers.iter().flat_map(|l| [l.w.len(), l.b.len()]).collect();
        Self::new(config, &lens)
    }

    /// First and second moments, one buffer per parameter buffer (checkpoints).
    pub fn moments(&self) -> (&[Vec<f32>], &[Vec<f32>]) {
        (&self.m, &self.v)
    }

    /// Mutable moments (restoring a checkpoint).
    pub fn moments_mut(&mut self) -> (&mut [Vec<f32>], &mut [Vec<f32>]) {
        (&mut self.m, &mut self.v)
    }

    /// One step over `(param, grad)` pairs, in the order of construction.
    pub fn step<'a>(&mut self, pairs: impl IntoIterator<Item = (&'a mut [f32], &'a [f32])>) {
        self.step += 1;
        let c = self.config;
        let t = self.step as i32;
        // Bias corrections folded into the step size.
        let correction1 = 1.0 - c.beta1.powi(t);
        let correction2 = 1.0 - c.beta2.powi(t);
        let step_size = c.lr * correction2.sqrt() / correction1;
        let eps = c.eps * correction2.sqrt();
        for ((param, grad), (m, v)) in pairs.into_iter().zip(self.m.iter_mut().zip(self.v.iter_mut())) {
            debug_assert_eq!(param.len(), grad.len());
            for i in 0..param.len() {
                let g = grad[i];
                m[i] = c.beta1 * m[i] + (1.0 - c.beta1) * g;
                v[i] = c.beta2 * v[i] + (1.0 - c.beta2) * g * g;
                param[i] -= step_size * m[i] / (v[i].sqrt() + eps);
            }
        }
    }

    /// One step over every buffer of `mlp` with `grads`.
    pub fn step_mlp(&mut self, mlp: &mut Mlp, grads: &MlpGrads) {
        let pairs = mlp
            .layers
            .iter_mut()
            .zip(&grads.layers)
            .flat_map(|(l, g)| [(l.w.as_mut_slice(), g.w.as_slice()), (l.b.as_mut_slice(), g.b.as_slice())]);
        self.step(pairs);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The textbook update, written out in f64.
    fn reference(steps: usize, lr: f64, grads: &[f64]) -> f64 {
        let (mut p, mut m, mut v) = (1.0f64, 0.0f64, 0.0f64);
        for (t, &g) in grads.iter().enumerate().take(steps) {
            m = 0.9 * m + 0.1 * g;
            v = 0.999 * v + 0.001 * g * g;
            let m_hat = m / (1.0 - 0.9f64.powi(t as i32 + 1));
            let v_hat = v / (1.0 - 0.999f64.powi(t as i32 + 1));
            p -= lr * m_hat / (v_hat.sqrt() + 1e-8);
        }
        p
    }

    #[test]
    fn matches_the_textbook_update() {
        let grads = [0.5, -1.0, 2.0, 0.1, 0.0, -0.3];
        let mut adam = Adam::new(AdamConfig::with_lr(1e-2), &[1]);
        let mut p = [1.0f32];
        for &g in &grads {
            let g = [g as f32];
            adam.step([(&mut p[..], &g[..])]);
        }
        let want = reference(grads.len(), 1e-2, &grads);
        assert!((f64::from(p[0]) - want).abs() < 1e-6, "{} vs {want}", p[0]);
    }

    #[test]
    fn descends_a_quadratic() {
        let mut adam = Adam::new(AdamConfig::with_lr(0.05), &[2]);
        let mut x = [3.0f32, -2.0];
        for _ in 0..500 {
            let g = [2.0 * x[0], 2.0 * x[1]];
            adam.step([(&mut x[..], &g[..])]);
        }
        assert!(x[0].abs() < 1e-2 && x[1].abs() < 1e-2, "{x:?}");
    }
}
