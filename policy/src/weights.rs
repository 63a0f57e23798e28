//! Policy weights as safetensors: what the learner publishes, what actors and
//! the `Act` RPC run, and what users open in Python (`safetensors.numpy.load`).
//!
//! Tensors (all f32, row-major; the names are spelled in [`crate::format`]):
//!
//! | name | shape | meaning |
//! |---|---|---|
//! | `policy.layers.<i>.kernel` | `[in, out]` | layer `i` weight (`x · kernel + bias`; transpose for `torch.nn.Linear`) |
//! | `policy.layers.<i>.bias` | `[out]` | layer `i` bias |
//! | `policy.log_std_multiplier` | `[1]` | `log_std = clamp(m · raw + b, −20, 2)` |
//! | `policy.log_std_offset` | `[1]` | |
//!
//! Hidden layers use ReLU; the last layer emits `[mean | raw_log_std]`, and the
//! action is `action_scale · tanh(mean)` (deterministic) or
//! `action_scale · tanh(mean + std · ε)`. Metadata
//! (string map): `format = stride-tanh-gaussian-v1`, `obs_dim` (without the δt
//! feature), `act_dim`, `layers`, `action_scale`, `version`, `step`, and with δt conditioning
//! `dt_values` (comma-separated training δts), `dt_mean`, `dt_std`: the policy's
//! input is then `obs ++ [(δt − dt_mean) / dt_std]`.
//!
//! # Layout
//! - [`DtFeature`] — the normalised δt input feature.
//! - [`PolicyWeights`] — a loaded policy: export, import, act.
//! - [`WeightsError`] — what a malformed file or request gets.

use std::collections::HashMap;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::format::{FORMAT, LOG_STD_MULTIPLIER, LOG_STD_OFFSET, layer_bias, layer_kernel, meta};
use crate::linear::Linear;
use crate::mlp::{Mlp, MlpCache};
use crate::tanh_gaussian::{HeadCache, TanhGaussianHead};

/// δt values closer than this (seconds) are the same δt.
const DT_MATCH: f64 = 1e-9;

/// Why weights could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WeightsError {
    /// Not a safetensors file of this format.
    #[error("policy weights: {0}")]
    Format(String),
    /// A request field is wrong (the field is named).
    #[error("invalid `{field}`: {message}")]
    Input {
        /// Request field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// The δt input feature `(δt − mean) / std` over the training δts (population
/// std, as the paper's code), e.g. −1.069, −0.267, +1.336 for pendulum.
#[derive(Debug, Clone, PartialEq)]
pub struct DtFeature {
    /// δts seen in training.
    pub values: Vec<f64>,
    /// Their mean.
    pub mean: f64,
    /// Their population standard deviation (1 if all equal).
    pub std: f64,
}

impl DtFeature {
    /// The feature for these training δts.
    pub fn new(values: &[f64]) -> Self {
        let n = values.len().max(1) as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        let std = if var > 0.0 { var.sqrt() } else { 1.0 };
        Self { values: values.to_vec(), mean, std }
    }

    /// The feature of `dt`, or an error if `dt` is not a training δt.
    pub fn feature(&self, dt: f64) -> Result<f32, WeightsError> {
        if !dt.is_finite() || !self.values.iter().any(|v| (v - dt).abs() <= DT_MATCH) {
            return Err(WeightsError::Input {
                field: "dt",
                message: format!("{dt} is not a δt this policy was trained on ({:?})", self.values),
            });
        }
        Ok(((dt - self.mean) / self.std) as f32)
    }
}

/// A policy ready to act.
#[derive(Debug, Clone)]
pub struct PolicyWeights {
    /// The network (its input includes the δt feature when `dt` is set).
    pub net: Mlp,
    /// The squashing head.
    pub head: TanhGaussianHead,
    /// Observation features, without the δt feature.
    pub obs_dim: usize,
    /// δt conditioning, if trained with it.
    pub dt: Option<DtFeature>,
    /// Environment units per policy unit: the policy acts in (−1, 1), the
    /// environment gets `action_scale · a` (pendulum: 2 N·m).
    pub action_scale: f32,
    /// Publication counter.
    pub version: u64,
    /// Learner step at publication.
    pub step: u64,
}

fn bytes_of(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn floats_of(view: &TensorView<'_>) -> Vec<f32> {
    view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

impl PolicyWeights {
    /// Serialises to safetensors bytes.
    pub fn to_safetensors(&self) -> Result<Vec<u8>, WeightsError> {
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (i, layer) in self.net.layers.iter().enumerate() {
            owned.push((layer_kernel(i), vec![layer.in_dim, layer.out_dim], bytes_of(&layer.w)));
            owned.push((layer_bias(i), vec![layer.out_dim], bytes_of(&layer.b)));
        }
        owned.push((LOG_STD_MULTIPLIER.into(), vec![1], bytes_of(&[self.head.log_std_multiplier])));
        owned.push((LOG_STD_OFFSET.into(), vec![1], bytes_of(&[self.head.log_std_offset])));
        let views: Vec<(String, TensorView<'_>)> = owned
            .iter()
            .map(|(name, shape, data)| {
                TensorView::new(Dtype::F32, shape.clone(), data)
                    .map(|v| (name.clone(), v))
                    .map_err(|e| WeightsError::Format(e.to_string()))
            })
            .collect::<Result<_, _>>()?;
        let mut metadata = HashMap::from([
            (meta::FORMAT.to_string(), FORMAT.to_string()),
            (meta::OBS_DIM.to_string(), self.obs_dim.to_string()),
            (meta::ACT_DIM.to_string(), self.head.act_dim.to_string()),
            (meta::LAYERS.to_string(), self.net.layers.len().to_string()),
            (meta::VERSION.to_string(), self.version.to_string()),
            (meta::ACTION_SCALE.to_string(), self.action_scale.to_string()),
            (meta::STEP.to_string(), self.step.to_string()),
        ]);
        if let Some(dt) = &self.dt {
            let values: Vec<String> = dt.values.iter().map(f64::to_string).collect();
            metadata.insert(meta::DT_VALUES.into(), values.join(","));
            metadata.insert(meta::DT_MEAN.into(), dt.mean.to_string());
            metadata.insert(meta::DT_STD.into(), dt.std.to_string());
        }
        safetensors::serialize(views, Some(metadata)).map_err(|e| WeightsError::Format(e.to_string()))
    }

    /// Parses safetensors bytes written by [`Self::to_safetensors`].
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, WeightsError> {
        let format = |m: String| WeightsError::Format(m);
        let (_, metadata) = SafeTensors::read_metadata(bytes).map_err(|e| format(e.to_string()))?;
        let found = metadata.metadata().clone().unwrap_or_default();
        if found.get(meta::FORMAT).map(String::as_str) != Some(FORMAT) {
            return Err(format(format!("not a {FORMAT} file")));
        }
        let number = |key: &str| -> Result<u64, WeightsError> {
            found.get(key).and_then(|v| v.parse().ok()).ok_or_else(|| format(format!("metadata `{key}` missing")))
        };
        let tensors = SafeTensors::deserialize(bytes).map_err(|e| format(e.to_string()))?;
        let get = |name: &str| -> Result<(Vec<usize>, Vec<f32>), WeightsError> {
            let view = tensors.tensor(name).map_err(|_| format(format!("tensor `{name}` missing")))?;
            if view.dtype() != Dtype::F32 {
                return Err(format(format!("tensor `{name}` is not f32")));
            }
            Ok((view.shape().to_vec(), floats_of(&view)))
        };
        let mut layers = Vec::new();
        for i in 0..number(meta::LAYERS)? as usize {
            let (shape, w) = get(&layer_kernel(i))?;
            let (bshape, b) = get(&layer_bias(i))?;
            if shape.len() != 2 || bshape != [shape[1]] {
                return Err(format(format!("layer {i} has shapes {shape:?} and {bshape:?}")));
            }
            if let Some(prev) = layers.last().map(|l: &Linear| l.out_dim)
                && prev != shape[0]
            {
                return Err(format(format!("layer {i} takes {} inputs, the layer before gives {prev}", shape[0])));
            }
            layers.push(Linear { in_dim: shape[0], out_dim: shape[1], w, b });
        }
        let act_dim = number(meta::ACT_DIM)? as usize;
        if layers.last().map(|l| l.out_dim) != Some(2 * act_dim) {
            return Err(format("the last layer must output 2 · act_dim values".into()));
        }
        let mut head = TanhGaussianHead::new(act_dim);
        head.log_std_multiplier = get(LOG_STD_MULTIPLIER)?.1.first().copied().unwrap_or(1.0);
        head.log_std_offset = get(LOG_STD_OFFSET)?.1.first().copied().unwrap_or(-1.0);
        let dt = match found.get(meta::DT_VALUES) {
            None => None,
            Some(values) => {
                let values: Vec<f64> = values
                    .split(',')
                    .map(|v| v.parse().map_err(|_| format(format!("bad dt value `{v}`"))))
                    .collect::<Result<_, _>>()?;
                Some(DtFeature::new(&values))
            }
        };
        let obs_dim = number(meta::OBS_DIM)? as usize;
        let expected_in = obs_dim + usize::from(dt.is_some());
        if layers[0].in_dim != expected_in {
            return Err(format(format!("the first layer takes {} inputs, expected {expected_in}", layers[0].in_dim)));
        }
        let action_scale = found.get(meta::ACTION_SCALE).and_then(|v| v.parse().ok()).unwrap_or(1.0);
        Ok(Self {
            net: Mlp { layers },
            head,
            obs_dim,
            dt,
            action_scale,
            version: number(meta::VERSION)?,
            step: number(meta::STEP)?,
        })
    }

    /// Actions for `obs [rows, obs_dim]` at time step `dt` (noise `eps [rows,
    /// act_dim]` unless `deterministic`). Bad input is an error naming the field.
    pub fn act(&self, obs: &[f32], dt: f64, deterministic: bool, eps: &[f32]) -> Result<Vec<f32>, WeightsError> {
        let od = self.obs_dim;
        let ad = self.head.act_dim;
        if obs.is_empty() || !obs.len().is_multiple_of(od) {
            return Err(WeightsError::Input {
                field: "obs",
                message: format!("{} values is not a whole number of {od}-float observations", obs.len()),
            });
        }
        if let Some(i) = obs.iter().position(|v| !v.is_finite()) {
            return Err(WeightsError::Input { field: "obs", message: format!("element {i} is {}", obs[i]) });
        }
        let rows = obs.len() / od;
        let input: Vec<f32> = match &self.dt {
            None => obs.to_vec(),
            Some(feature) => {
                let f = feature.feature(dt)?;
                obs.chunks_exact(od).flat_map(|row| row.iter().copied().chain(std::iter::once(f))).collect()
            }
        };
        if !deterministic && eps.len() != rows * ad {
            return Err(WeightsError::Input { field: "eps", message: format!("need {} noise values", rows * ad) });
        }
        let mut cache = MlpCache::default();
        let out = self.net.forward(&input, rows, &mut cache).to_vec();
        let mut head_cache = HeadCache::new(rows, ad);
        let mut action = vec![0.0; rows * ad];
        let mut log_prob = vec![0.0; rows];
        self.head.forward(&out, eps, rows, deterministic, &mut head_cache, &mut action, &mut log_prob);
        action.iter_mut().for_each(|a| *a *= self.action_scale);
        Ok(action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::Init;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn policy(dt: Option<DtFeature>) -> PolicyWeights {
        let mut rng = Pcg64Mcg::seed_from_u64(2);
        let input = 3 + usize::from(dt.is_some());
        PolicyWeights {
            net: Mlp::new(&[input, 16, 16, 2], Init::LecunNormal, Init::LecunNormal, &mut rng),
            head: TanhGaussianHead::new(1),
            obs_dim: 3,
            dt,
            action_scale: 2.0,
            version: 7,
            step: 700,
        }
    }

    #[test]
    fn pendulum_dt_feature_matches_the_paper() {
        let f = DtFeature::new(&[0.02, 0.01, 0.005]);
        let got: Vec<f32> = [0.005, 0.01, 0.02].iter().map(|&dt| f.feature(dt).unwrap()).collect();
        for (g, want) in got.iter().zip([-1.069f32, -0.267, 1.336]) {
            assert!((g - want).abs() < 1e-3, "{got:?}");
        }
        assert!(matches!(f.feature(0.03), Err(WeightsError::Input { field: "dt", .. })));
    }

    #[test]
    fn round_trip_keeps_every_weight_and_action() {
        let p = policy(Some(DtFeature::new(&[0.02, 0.01, 0.005])));
        let bytes = p.to_safetensors().unwrap();
        let q = PolicyWeights::from_safetensors(&bytes).unwrap();
        assert_eq!(q.net, p.net);
        assert_eq!((q.version, q.step, q.obs_dim), (7, 700, 3));
        let obs = [0.1, -0.2, 0.3, 1.0, 0.0, -4.0];
        let a = p.act(&obs, 0.01, true, &[]).unwrap();
        assert_eq!(q.act(&obs, 0.01, true, &[]).unwrap(), a);
        assert!(a.iter().all(|v| v.abs() < 2.0), "actions in the environment's range");
        // The δt feature changes the action.
        assert_ne!(q.act(&obs, 0.02, true, &[]).unwrap(), a);
    }

    #[test]
    fn bad_requests_and_files_are_errors() {
        let p = policy(Some(DtFeature::new(&[0.02, 0.01])));
        let field = |r: Result<Vec<f32>, WeightsError>| match r {
            Err(WeightsError::Input { field, .. }) => field,
            other => panic!("expected an input error, got {other:?}"),
        };
        assert_eq!(field(p.act(&[0.0; 4], 0.01, true, &[])), "obs");
        assert_eq!(field(p.act(&[0.0, f32::NAN, 0.0], 0.01, true, &[])), "obs");
        assert_eq!(field(p.act(&[0.0; 3], 0.5, true, &[])), "dt");
        assert_eq!(field(p.act(&[0.0; 3], 0.01, false, &[0.0; 2])), "eps");
        assert!(PolicyWeights::from_safetensors(b"not safetensors").is_err());
        let mut bytes = p.to_safetensors().unwrap();
        let n = bytes.len();
        bytes.truncate(n - 8);
        assert!(PolicyWeights::from_safetensors(&bytes).is_err());
    }
}
