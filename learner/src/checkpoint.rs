//! Checkpoints: everything a learner needs to continue — both critics and their
//! targets, the policy and its head, α, every Adam moment, the update count and
//! the policy version — in one safetensors file (`checkpoint.safetensors`,
//! written to a temporary name and renamed, so a crash never leaves half a file).
//!
//! The random generator's state is saved too (as JSON in the metadata), and so
//! is the step at which the checkpoint's policy version was published: the
//! trainer checkpoints before every publication, so every published version
//! can be recovered and a resumed run never serves a version number with other
//! weights. (The replay's batch stream is not part of the checkpoint: a
//! resumed learner draws other batches than an uninterrupted one would.)
//!
//! # Layout
//! - [`save`] / [`load`] — the file.
//! - `buffers` — the name of every saved buffer, in one place.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::adam::Adam;
use crate::cql::Cql;
use stride_policy::mlp::Mlp;
use stride_policy::weights::WeightsError;

/// The checkpoint file name inside a checkpoint directory.
pub const FILE: &str = "checkpoint.safetensors";

/// Position in training restored from a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Resumed {
    /// Updates done.
    pub step: u64,
    /// The last policy version published.
    pub version: u64,
    /// The update step at which `version` was published (absent in
    /// checkpoints written before it was recorded).
    pub version_step: Option<u64>,
    /// Whether the random generator was restored (else it is the seed's).
    pub rng_restored: bool,
}

fn mlp_buffers<'a>(prefix: &str, mlp: &'a Mlp, out: &mut Vec<(String, &'a [f32])>) {
    for (i, l) in mlp.layers.iter().enumerate() {
        out.push((format!("{prefix}.layers.{i}.kernel"), &l.w));
        out.push((format!("{prefix}.layers.{i}.bias"), &l.b));
    }
}

fn adam_buffers<'a>(prefix: &str, adam: &'a Adam, out: &mut Vec<(String, &'a [f32])>) {
    let (m, v) = adam.moments();
    for (i, (m, v)) in m.iter().zip(v).enumerate() {
        out.push((format!("{prefix}.m.{i}"), m));
        out.push((format!("{prefix}.v.{i}"), v));
    }
}

/// Writes `cql` to `dir/checkpoint.safetensors`, with `version`, the last
/// version published, and `version_step`, the step it was published at.
pub fn save(cql: &Cql, version: u64, version_step: u64, dir: &Path) -> Result<(), WeightsError> {
    let io = |e: std::io::Error| WeightsError::Format(format!("checkpoint {}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(io)?;
    let scalars = [cql.head.log_std_multiplier, cql.head.log_std_offset, cql.log_alpha];
    let mut buffers: Vec<(String, &[f32])> = Vec::new();
    for i in 0..2 {
        mlp_buffers(&format!("q{i}"), &cql.q[i], &mut buffers);
        mlp_buffers(&format!("q{i}_target"), &cql.q_target[i], &mut buffers);
        adam_buffers(&format!("q{i}_adam"), &cql.q_opt[i], &mut buffers);
    }
    mlp_buffers("policy", &cql.policy, &mut buffers);
    adam_buffers("policy_adam", &cql.policy_opt, &mut buffers);
    adam_buffers("head_adam", &cql.head_opt, &mut buffers);
    adam_buffers("alpha_adam", &cql.alpha_opt, &mut buffers);
    buffers.push(("scalars".into(), &scalars));
    let bytes: Vec<(String, Vec<u8>, usize)> =
        buffers.iter().map(|(n, b)| (n.clone(), b.iter().flat_map(|v| v.to_le_bytes()).collect(), b.len())).collect();
    let views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(n, data, len)| {
            TensorView::new(Dtype::F32, vec![*len], data)
                .map(|v| (n.clone(), v))
                .map_err(|e| WeightsError::Format(e.to_string()))
        })
        .collect::<Result<_, _>>()?;
    let adam_steps = [&cql.q_opt[0], &cql.q_opt[1], &cql.policy_opt, &cql.head_opt, &cql.alpha_opt]
        .iter()
        .map(|a| a.step.to_string())
        .collect::<Vec<_>>()
        .join(",");
    let meta = HashMap::from([
        ("format".to_string(), "stride-cql-checkpoint-v1".to_string()),
        ("step".to_string(), cql.step.to_string()),
        ("version".to_string(), version.to_string()),
        ("version_step".to_string(), version_step.to_string()),
        ("adam_steps".to_string(), adam_steps),
        ("rng".to_string(), serde_json::to_string(&cql.rng).map_err(|e| WeightsError::Format(e.to_string()))?),
    ]);
    let data = safetensors::serialize(views, Some(meta)).map_err(|e| WeightsError::Format(e.to_string()))?;
    let tmp = dir.join(format!("{FILE}.tmp"));
    // Written and synced before the rename: the version it holds is published
    // right after, so the file must survive even a machine crash.
    let mut file = std::fs::File::create(&tmp).map_err(io)?;
    std::io::Write::write_all(&mut file, &data).map_err(io)?;
    file.sync_all().map_err(io)?;
    std::fs::rename(&tmp, dir.join(FILE)).map_err(io)
}

/// Restores `cql` (built with the same config) from `dir`; `None` if there is no checkpoint.
pub fn load(cql: &mut Cql, dir: &Path) -> Result<Option<Resumed>, WeightsError> {
    let path = dir.join(FILE);
    let Ok(bytes) = std::fs::read(&path) else { return Ok(None) };
    let err = |m: String| WeightsError::Format(format!("checkpoint {}: {m}", path.display()));
    let (_, metadata) = SafeTensors::read_metadata(&bytes).map_err(|e| err(e.to_string()))?;
    let meta = metadata.metadata().clone().unwrap_or_default();
    let tensors = SafeTensors::deserialize(&bytes).map_err(|e| err(e.to_string()))?;
    let fill = |name: &str, out: &mut [f32]| -> Result<(), WeightsError> {
        let view = tensors.tensor(name).map_err(|_| err(format!("`{name}` missing")))?;
        if view.data().len() != out.len() * 4 {
            return Err(err(format!("`{name}` has another size: was the network config changed?")));
        }
        for (o, b) in out.iter_mut().zip(view.data().chunks_exact(4)) {
            *o = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
        Ok(())
    };
    let fill_mlp = |prefix: &str, mlp: &mut Mlp| -> Result<(), WeightsError> {
        for (i, l) in mlp.layers.iter_mut().enumerate() {
            fill(&format!("{prefix}.layers.{i}.kernel"), &mut l.w)?;
            fill(&format!("{prefix}.layers.{i}.bias"), &mut l.b)?;
        }
        Ok(())
    };
    let fill_adam = |prefix: &str, adam: &mut Adam, step: u64| -> Result<(), WeightsError> {
        adam.step = step;
        let (m, v) = adam.moments_mut();
        for (i, (m, v)) in m.iter_mut().zip(v.iter_mut()).enumerate() {
            fill(&format!("{prefix}.m.{i}"), m)?;
            fill(&format!("{prefix}.v.{i}"), v)?;
        }
        Ok(())
    };
    let number = |key: &str| -> Result<u64, WeightsError> {
        meta.get(key).and_then(|v| v.parse().ok()).ok_or_else(|| err(format!("metadata `{key}` missing")))
    };
    let steps: Vec<u64> =
        meta.get("adam_steps").map(|s| s.split(',').filter_map(|v| v.parse().ok()).collect()).unwrap_or_default();
    if steps.len() != 5 {
        return Err(err("metadata `adam_steps` malformed".into()));
    }
    for (i, &step) in steps.iter().take(2).enumerate() {
        fill_mlp(&format!("q{i}"), &mut cql.q[i])?;
        fill_mlp(&format!("q{i}_target"), &mut cql.q_target[i])?;
        fill_adam(&format!("q{i}_adam"), &mut cql.q_opt[i], step)?;
    }
    fill_mlp("policy", &mut cql.policy)?;
    fill_adam("policy_adam", &mut cql.policy_opt, steps[2])?;
    fill_adam("head_adam", &mut cql.head_opt, steps[3])?;
    fill_adam("alpha_adam", &mut cql.alpha_opt, steps[4])?;
    let mut scalars = [0.0f32; 3];
    fill("scalars", &mut scalars)?;
    cql.head.log_std_multiplier = scalars[0];
    cql.head.log_std_offset = scalars[1];
    cql.log_alpha = scalars[2];
    cql.step = number("step")?;
    let rng = meta.get("rng").map(|r| serde_json::from_str(r).map_err(|e| err(format!("metadata `rng`: {e}"))));
    let rng_restored = match rng {
        Some(rng) => {
            cql.rng = rng?;
            true
        }
        None => false,
    };
    let version_step = meta.get("version_step").and_then(|v| v.parse().ok());
    Ok(Some(Resumed { step: cql.step, version: number("version")?, version_step, rng_restored }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cql::{Batch, CqlConfig};

    #[test]
    fn a_restored_learner_has_every_buffer_back() {
        let rows = 8;
        let obs: Vec<f32> = (0..rows * 3).map(|i| (i as f32 * 0.3).sin()).collect();
        let act: Vec<f32> = (0..rows).map(|i| (i as f32 * 0.7).cos() * 0.9).collect();
        let ones = vec![1.0f32; rows];
        let discount = vec![0.9f32; rows];
        let batch = Batch {
            rows,
            obs: &obs,
            act: &act,
            reward: &ones,
            discount: &discount,
            next_obs: &obs,
            next_act: &act,
            next_act_valid: &ones,
        };
        let config = CqlConfig { cql_actions: 2, ..CqlConfig::paper(3, 1, vec![8, 8]) };
        let mut a = Cql::new(config.clone());
        for _ in 0..5 {
            a.update(&batch);
        }
        let dir = tempfile::tempdir().expect("tempdir");
        save(&a, 3, 4, dir.path()).expect("saved");
        let mut b = Cql::new(CqlConfig { seed: 99, ..config });
        let resumed = load(&mut b, dir.path()).expect("loads").expect("present");
        assert_eq!(resumed, Resumed { step: 5, version: 3, version_step: Some(4), rng_restored: true });
        assert_eq!(
            (b.q[1].clone(), b.q_target[0].clone(), b.policy.clone()),
            (a.q[1].clone(), a.q_target[0].clone(), a.policy.clone())
        );
        assert_eq!((b.log_alpha, b.head), (a.log_alpha, a.head));
        assert_eq!(b.q_opt[0].moments(), a.q_opt[0].moments());
        assert_eq!(b.policy_opt.step, a.policy_opt.step);
        // The generator continues where it was: the next updates are the same.
        let (next_a, next_b) = (a.update(&batch), b.update(&batch));
        assert_eq!(format!("{next_a:?}"), format!("{next_b:?}"));
        assert!(load(&mut b, &dir.path().join("nothing")).expect("no error").is_none());
        // A checkpoint of another network size is refused, not half-loaded.
        let mut c = Cql::new(CqlConfig::paper(3, 1, vec![16, 16]));
        assert!(load(&mut c, dir.path()).is_err());
    }
}
