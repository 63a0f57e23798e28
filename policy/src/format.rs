//! The names of the policy's safetensors file: its format tag, tensor names and
//! metadata keys, the contract between the learner that writes the file and
//! every reader (Rust actors, the `Act` RPC, Python's `safetensors.numpy.load`).
//!
//! [`crate::weights`] documents the meaning of each; this module is the only
//! place the strings are spelled.
//!
//! # Layout
//! - [`FORMAT`] — the value of the [`meta::FORMAT`] key.
//! - [`layer_kernel`], [`layer_bias`], [`LOG_STD_MULTIPLIER`], [`LOG_STD_OFFSET`] — tensor names.
//! - [`meta`] — metadata keys.

/// The format tag in the metadata.
pub const FORMAT: &str = "stride-tanh-gaussian-v1";

/// Tensor `[in, out]`: the kernel of layer `i` (`x · kernel + bias`).
pub fn layer_kernel(i: usize) -> String {
    format!("policy.layers.{i}.kernel")
}

/// Tensor `[out]`: the bias of layer `i`.
pub fn layer_bias(i: usize) -> String {
    format!("policy.layers.{i}.bias")
}

/// Tensor `[1]`: `m` in `log_std = clamp(m · raw + b, −20, 2)`.
pub const LOG_STD_MULTIPLIER: &str = "policy.log_std_multiplier";

/// Tensor `[1]`: `b` in `log_std = clamp(m · raw + b, −20, 2)`.
pub const LOG_STD_OFFSET: &str = "policy.log_std_offset";

/// Metadata keys (all values are strings).
pub mod meta {
    /// Always [`super::FORMAT`].
    pub const FORMAT: &str = "format";
    /// Observation features, without the δt feature.
    pub const OBS_DIM: &str = "obs_dim";
    /// Action dimensions.
    pub const ACT_DIM: &str = "act_dim";
    /// Number of dense layers.
    pub const LAYERS: &str = "layers";
    /// Environment units per policy unit.
    pub const ACTION_SCALE: &str = "action_scale";
    /// Publication counter.
    pub const VERSION: &str = "version";
    /// Learner update step at publication.
    pub const STEP: &str = "step";
    /// δt-conditioned policies only: the training δts, comma-separated.
    pub const DT_VALUES: &str = "dt_values";
    /// δt-conditioned policies only: mean of the training δts.
    pub const DT_MEAN: &str = "dt_mean";
    /// δt-conditioned policies only: population std of the training δts.
    pub const DT_STD: &str = "dt_std";
}
