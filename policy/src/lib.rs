//! The policy stride learns and acts with: its network and its file format.
//!
//! Everything that acts (Rust actors, the learner's `Act` RPC, evaluation) and
//! the learner that trains it share this crate, so the forward pass an actor
//! runs is the one the learner optimised, and the actor links no trainer.
//! Each layer keeps its backward pass beside its forward pass: one
//! finite-difference test per module checks both against the same code, and
//! the learner (optimiser, CQL, training, checkpoints) builds on them.
//!
//! Everything is f32 on row-major buffers behind one GEMM seam: the `gemm`
//! crate's f32 kernels (chosen by measurement in `docs/BENCHMARKS.md`), or,
//! for a thread that asks for it (the learner with `precision = "bf16"`),
//! stride's bf16-operand kernel with f32 sums.
//!
//! # Layout
//! - [`gemm`] — the one matrix-multiply entry point (transposes by strides).
//! - [`gemm_bf16`] — the same product with bf16 operands and f32 sums (AVX512-BF16).
//! - [`gemm_accounting`] — calls, FLOPs and time in GEMM, for benchmarks.
//! - [`grouped`] — inputs whose leading features repeat across rows, and the
//!   first layer's products on them.
//! - [`linear`] — a dense layer: forward, backward, parameter access.
//! - [`mlp`] — ReLU multi-layer perceptrons with activation caches.
//! - [`tanh_gaussian`] — the tanh-squashed Gaussian policy head.
//! - [`vector_math`] — `exp`, `expm1`, `ln(1 + x)` that vectorise (no libm calls).
//! - [`format`] — the safetensors file's tensor names and metadata keys.
//! - [`weights`] — the policy as safetensors: export, import, act.

pub mod format;
pub mod gemm;
pub mod gemm_accounting;
pub mod gemm_bf16;
pub mod grouped;
pub mod linear;
pub mod mlp;
pub mod tanh_gaussian;
pub mod vector_math;
pub mod weights;

pub use tanh_gaussian::standard_normal;
pub use weights::{DtFeature, PolicyWeights, WeightsError};
