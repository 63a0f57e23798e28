//! A dense layer `y = x · W + b` on row-major batches, with its backward pass.
//!
//! `W` is stored `[in, out]` so the forward pass is one GEMM without transposes
//! and the weight gradient `xᵀ · dy` is one GEMM with a stride transpose.
//!
//! # Layout
//! - [`Init`] — initialisation schemes of the reference CQL code.
//! - [`Linear`], [`LinearGrads`] — parameters and their gradients.

use rand::Rng;
use rand_distr::{Distribution, Normal, Uniform};

use crate::gemm::{Epilogue, Mat, gemm, gemm_then};

/// How weights start (biases start at zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    /// N(0, 1/fan_in): LeCun normal, the default of flax `Dense` used by JaxCQL
    /// for hidden layers (untruncated here).
    LecunNormal,
    /// U(−√(3s/fan_in), √(3s/fan_in)): `variance_scaling(s, fan_in, uniform)`,
    /// JaxCQL's last layers with s = 1e-2.
    VarianceScalingUniform(f64),
}

/// A dense layer.
#[derive(Debug, Clone, PartialEq)]
pub struct Linear {
    /// Input features.
    pub in_dim: usize,
    /// Output features.
    pub out_dim: usize,
    /// `[in_dim, out_dim]`, row-major.
    pub w: Vec<f32>,
    /// `[out_dim]`.
    pub b: Vec<f32>,
}

/// Gradients of a [`Linear`], same shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGrads {
    /// dL/dW.
    pub w: Vec<f32>,
    /// dL/db.
    pub b: Vec<f32>,
}

impl Linear {
    /// A layer initialised by `init`.
    pub fn new<R: Rng + ?Sized>(in_dim: usize, out_dim: usize, init: Init, rng: &mut R) -> Self {
        let fan_in = in_dim.max(1) as f64;
        let w = match init {
            Init::LecunNormal => {
                let normal = Normal::new(0.0, (1.0 / fan_in).sqrt()).expect("finite std");
                (0..in_dim * out_dim).map(|_| normal.sample(rng) as f32).collect()
            }
            Init::VarianceScalingUniform(scale) => {
                let limit = (3.0 * scale / fan_in).sqrt();
                let uniform = Uniform::new_inclusive(-limit, limit).expect("finite limit");
                (0..in_dim * out_dim).map(|_| uniform.sample(rng) as f32).collect()
            }
        };
        Self { in_dim, out_dim, w, b: vec![0.0; out_dim] }
    }

    /// Zero gradients shaped like this layer.
    pub fn zero_grads(&self) -> LinearGrads {
        LinearGrads { w: vec![0.0; self.w.len()], b: vec![0.0; self.b.len()] }
    }

    /// `y[rows, out] = x[rows, in] · W + b`.
    pub fn forward(&self, x: &[f32], rows: usize, y: &mut [f32]) {
        self.forward_activated(x, rows, y, false);
    }

    /// [`Self::forward`], then ReLU if `relu`. The bias and the activation are
    /// the product's epilogue: written with each tile by the bf16 kernel, one
    /// pass over the output after a `beta = 0` GEMM in f32 (instead of a bias
    /// broadcast the GEMM must read back; measured: a few % of a 64-64 update).
    pub fn forward_activated(&self, x: &[f32], rows: usize, y: &mut [f32], relu: bool) {
        let out = &mut y[..rows * self.out_dim];
        let epilogue = Epilogue { bias: Some(&self.b), relu };
        gemm_then(
            1.0,
            Mat::new(x, rows, self.in_dim),
            Mat::new(&self.w, self.in_dim, self.out_dim),
            0.0,
            out,
            epilogue,
        );
    }

    /// Backward of [`Self::forward`] for upstream `dy[rows, out]`: writes (or,
    /// with `accumulate`, adds) dL/dW and dL/db into `grads`, and dL/dx into `dx`.
    pub fn backward(
        &self,
        x: &[f32],
        rows: usize,
        dy: &[f32],
        grads: &mut LinearGrads,
        accumulate: bool,
        dx: Option<&mut [f32]>,
    ) {
        let dy = &dy[..rows * self.out_dim];
        if !accumulate {
            grads.b.iter_mut().for_each(|g| *g = 0.0);
        }
        for row in dy.chunks_exact(self.out_dim) {
            for (g, d) in grads.b.iter_mut().zip(row) {
                *g += d;
            }
        }
        self.backward_products(x, rows, dy, &mut grads.w, accumulate, dx);
    }

    /// The two GEMMs of [`Self::backward`]: dL/dW into `grad_w` (added with
    /// `accumulate`) and dL/dx into `dx`, leaving dL/db to the caller — an MLP
    /// sums it in the same pass that applies the ReLU mask to `dy`.
    pub fn backward_products(
        &self,
        x: &[f32],
        rows: usize,
        dy: &[f32],
        grad_w: &mut [f32],
        accumulate: bool,
        dx: Option<&mut [f32]>,
    ) {
        let dy = &dy[..rows * self.out_dim];
        let beta = if accumulate { 1.0 } else { 0.0 };
        gemm(1.0, Mat::new(x, rows, self.in_dim).t(), Mat::new(dy, rows, self.out_dim), beta, grad_w);
        if let Some(dx) = dx {
            gemm(1.0, Mat::new(dy, rows, self.out_dim), Mat::new(&self.w, self.in_dim, self.out_dim).t(), 0.0, dx);
        }
    }
}

impl Linear {
    /// dL/dx only, for `dy[rows, out]` (no parameter gradients): how a loss
    /// reaches a network's input without training the network.
    pub fn backward_input(&self, rows: usize, dy: &[f32], dx: &mut [f32]) {
        let dy = &dy[..rows * self.out_dim];
        gemm(1.0, Mat::new(dy, rows, self.out_dim), Mat::new(&self.w, self.in_dim, self.out_dim).t(), 0.0, dx);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn forward_is_affine_and_init_scales_hold() {
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let layer = Linear::new(256, 256, Init::LecunNormal, &mut rng);
        let var: f64 = layer.w.iter().map(|&w| f64::from(w).powi(2)).sum::<f64>() / layer.w.len() as f64;
        assert!((var * 256.0 - 1.0).abs() < 0.05, "LeCun variance 1/fan_in, got {var}");
        let last = Linear::new(256, 1, Init::VarianceScalingUniform(1e-2), &mut rng);
        let limit = (3.0 * 1e-2f64 / 256.0).sqrt() as f32;
        assert!(last.w.iter().all(|w| w.abs() <= limit));

        let mut small = Linear::new(2, 2, Init::LecunNormal, &mut rng);
        small.w = vec![1.0, 2.0, 3.0, 4.0];
        small.b = vec![0.5, -0.5];
        let mut y = vec![0.0; 2];
        small.forward(&[1.0, 1.0], 1, &mut y);
        assert_eq!(y, vec![4.5, 5.5]);
    }
}
