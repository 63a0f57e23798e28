//! From a replay `Batch` to the learner's columns: tensors checked against
//! their shapes, actions scaled into the policy's (−1, 1) and clipped to ±0.999
//! (as the reference code does for dataset actions), rewards scaled and
//! shifted per step ([`RewardTransform`]), and the δt feature appended to
//! observations and next observations when the learner conditions on δt.
//!
//! # Layout
//! - [`OwnedBatch`] — decoded columns, viewable as a [`crate::cql::Batch`].
//! - [`RewardTransform`] — `scale · r + bias` per step, applied to n-step sums.
//! - [`decode`] — the conversion, with errors naming the tensor.

use stride_proto::pb;
use stride_proto::tensor;

use crate::cql::Batch;
use stride_policy::weights::{DtFeature, WeightsError};

/// Dataset actions are clipped to this magnitude in policy units.
const ACTION_CLIP: f32 = 0.999;

/// Decoded batch columns.
///
/// It has the columns of the replay's `BatchBuffers`, but not its type: the
/// learner meets the replay only through the wire (`pb::Batch`), and its
/// columns differ in meaning (actions in policy units, the δt feature
/// appended to observations).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OwnedBatch {
    /// Rows.
    pub rows: usize,
    /// Observation width including the δt feature.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// `[rows, obs_dim]`
    pub obs: Vec<f32>,
    /// `[rows, act_dim]` in policy units.
    pub act: Vec<f32>,
    /// `[rows]`
    pub reward: Vec<f32>,
    /// `[rows]`
    pub discount: Vec<f32>,
    /// `[rows, obs_dim]`
    pub next_obs: Vec<f32>,
    /// `[rows, act_dim]` in policy units.
    pub next_act: Vec<f32>,
    /// `[rows]`
    pub next_act_valid: Vec<f32>,
    /// `[rows]` δt of each row, seconds.
    pub dt: Vec<f32>,
    /// `[rows]` the replay shard each row came from (its index in the
    /// learner's `replay` list; 0 with one replay).
    pub shard: Vec<u32>,
}

impl OwnedBatch {
    /// A batch of `rows` with observations and actions uniform in (−0.9, 0.9),
    /// discount 0.99 and every next action valid: what the update benchmarks
    /// (`cargo bench -p stride-learner`, `stride bench learner`) train on, so
    /// their figures do not depend on a replay. (The standalone candle and burn
    /// benchmarks draw the same ranges in `bench/cql-bench-harness`.)
    pub fn uniform(rows: usize, obs_dim: usize, act_dim: usize, seed: u64) -> Self {
        use rand::{Rng as _, SeedableRng as _};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-0.9f32..0.9)).collect() };
        Self {
            rows,
            obs_dim,
            act_dim,
            obs: v(rows * obs_dim),
            act: v(rows * act_dim),
            reward: v(rows),
            discount: vec![0.99; rows],
            next_obs: v(rows * obs_dim),
            next_act: v(rows * act_dim),
            next_act_valid: vec![1.0; rows],
            dt: vec![0.01; rows],
            shard: vec![0; rows],
        }
    }

    /// Keeps `rows` rows, removing the others at random positions (a stream's
    /// extra row, see `shards::rows_to_keep`). Rows are independent draws, so
    /// which ones go does not matter, only that no table's rows are favoured.
    pub fn keep_random_rows<R: rand::Rng + ?Sized>(&mut self, rows: usize, rng: &mut R) {
        fn swap_remove<T: Copy>(column: &mut Vec<T>, width: usize, row: usize, last: usize) {
            for k in 0..width {
                column.swap(row * width + k, last * width + k);
            }
            column.truncate(last * width);
        }
        let (od, ad) = (self.obs_dim, self.act_dim);
        while self.rows > rows {
            let (row, last) = (rng.random_range(0..self.rows), self.rows - 1);
            swap_remove(&mut self.obs, od, row, last);
            swap_remove(&mut self.act, ad, row, last);
            swap_remove(&mut self.reward, 1, row, last);
            swap_remove(&mut self.discount, 1, row, last);
            swap_remove(&mut self.next_obs, od, row, last);
            swap_remove(&mut self.next_act, ad, row, last);
            swap_remove(&mut self.next_act_valid, 1, row, last);
            swap_remove(&mut self.dt, 1, row, last);
            swap_remove(&mut self.shard, 1, row, last);
            self.rows = last;
        }
    }

    /// Appends the rows of `other` (same widths), marking them as from `shard`.
    pub fn append(&mut self, mut other: Self, shard: u32) {
        debug_assert!(self.rows == 0 || (self.obs_dim, self.act_dim) == (other.obs_dim, other.act_dim));
        if self.rows == 0 {
            self.obs_dim = other.obs_dim;
            self.act_dim = other.act_dim;
        }
        self.rows += other.rows;
        self.obs.append(&mut other.obs);
        self.act.append(&mut other.act);
        self.reward.append(&mut other.reward);
        self.discount.append(&mut other.discount);
        self.next_obs.append(&mut other.next_obs);
        self.next_act.append(&mut other.next_act);
        self.next_act_valid.append(&mut other.next_act_valid);
        self.dt.append(&mut other.dt);
        self.shard.extend(std::iter::repeat_n(shard, other.rows));
    }

    /// The columns as the update reads them.
    pub fn view(&self) -> Batch<'_> {
        Batch {
            rows: self.rows,
            obs: &self.obs,
            act: &self.act,
            reward: &self.reward,
            discount: &self.discount,
            next_obs: &self.next_obs,
            next_act: &self.next_act,
            next_act_valid: &self.next_act_valid,
        }
    }
}

fn column(name: &'static str, t: &Option<pb::Tensor>) -> Result<(Vec<u32>, Vec<f32>), WeightsError> {
    let t = t.as_ref().ok_or(WeightsError::Input { field: name, message: "missing".into() })?;
    let values = tensor::to_f32(name, t).map_err(|e| WeightsError::Input { field: name, message: e.to_string() })?;
    Ok((t.shape.clone(), values))
}

fn with_feature(
    values: Vec<f32>,
    width: usize,
    dt: &[f32],
    feature: Option<&DtFeature>,
) -> Result<Vec<f32>, WeightsError> {
    let Some(feature) = feature else { return Ok(values) };
    let mut out = Vec::with_capacity(values.len() + dt.len());
    for (row, &d) in values.chunks_exact(width).zip(dt) {
        out.extend_from_slice(row);
        out.push(feature.feature(f64::from(d)).or_else(|_| {
            // Batch δts are f32: match them at f32 precision.
            feature
                .values
                .iter()
                .find(|v| (**v as f32) == d)
                .map(|&v| ((v - feature.mean) / feature.std) as f32)
                .ok_or(WeightsError::Input { field: "dt", message: format!("{d} is not a training δt") })
        })?);
    }
    Ok(out)
}

/// Every per-step reward r becomes `scale · r + bias`. The replay sends
/// n-step sums `R = Σ_{i<w} γ^i r_{t+i}`, so a row becomes
/// `scale · R + bias · Σ_{i<w} γ^i` with its own window w and γ_δt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardTransform {
    /// Multiplies every reward.
    pub scale: f32,
    /// Added to every reward after scaling.
    pub bias: f32,
}

impl RewardTransform {
    /// Rewards as recorded.
    pub const IDENTITY: Self = Self { scale: 1.0, bias: 0.0 };

    /// `scale · reward + bias · Σ_{i<window} γ^i` for every row.
    fn apply(self, batch: &pb::Batch, reward: &mut [f32]) -> Result<(), WeightsError> {
        if self == Self::IDENTITY {
            return Ok(());
        }
        if self.bias == 0.0 {
            reward.iter_mut().for_each(|r| *r *= self.scale);
            return Ok(());
        }
        let (_, gamma) = column("gamma", &batch.gamma)?;
        let rows = reward.len();
        for (name, len) in [("gamma", gamma.len()), ("window", batch.window.len())] {
            if len != rows {
                return Err(WeightsError::Input {
                    field: name,
                    message: format!("{len} values, expected {rows} (reward_bias needs every row's γ and window)"),
                });
            }
        }
        for ((r, &g), &w) in reward.iter_mut().zip(&gamma).zip(&batch.window) {
            // Σ_{i<w} γ^i in f64: γ close to 1 makes the closed form cancel badly.
            let g = f64::from(g);
            let steps = if (1.0 - g).abs() < 1e-12 { f64::from(w) } else { (1.0 - g.powi(w as i32)) / (1.0 - g) };
            *r = (f64::from(self.scale) * f64::from(*r) + f64::from(self.bias) * steps) as f32;
        }
        Ok(())
    }
}

/// Decodes and normalises one batch.
pub fn decode(
    batch: &pb::Batch,
    action_scale: f32,
    reward_transform: RewardTransform,
    feature: Option<&DtFeature>,
) -> Result<OwnedBatch, WeightsError> {
    let (obs_shape, obs) = column("obs", &batch.obs)?;
    let (act_shape, act) = column("act", &batch.act)?;
    let (_, mut reward) = column("reward", &batch.reward)?;
    let (_, discount) = column("discount", &batch.discount)?;
    let (_, next_obs) = column("next_obs", &batch.next_obs)?;
    let (_, next_act) = column("next_act", &batch.next_act)?;
    let (_, next_act_valid) = column("next_act_valid", &batch.next_act_valid)?;
    let (_, dt) = column("dt", &batch.dt)?;
    let [rows, od] = obs_shape[..] else {
        return Err(WeightsError::Input { field: "obs", message: format!("shape {obs_shape:?} is not 2-D") });
    };
    let [_, ad] = act_shape[..] else {
        return Err(WeightsError::Input { field: "act", message: format!("shape {act_shape:?} is not 2-D") });
    };
    let (rows, od, ad) = (rows as usize, od as usize, ad as usize);
    for (name, len, want) in [
        ("reward", reward.len(), rows),
        ("discount", discount.len(), rows),
        ("next_obs", next_obs.len(), rows * od),
        ("next_act", next_act.len(), rows * ad),
        ("next_act_valid", next_act_valid.len(), rows),
        ("dt", dt.len(), rows),
    ] {
        if len != want {
            return Err(WeightsError::Input { field: name, message: format!("{len} values, expected {want}") });
        }
    }
    reward_transform.apply(batch, &mut reward)?;
    let scale = |v: Vec<f32>| -> Vec<f32> {
        v.into_iter().map(|a| (a / action_scale).clamp(-ACTION_CLIP, ACTION_CLIP)).collect()
    };
    Ok(OwnedBatch {
        rows,
        obs_dim: od + usize::from(feature.is_some()),
        act_dim: ad,
        obs: with_feature(obs, od, &dt, feature)?,
        act: scale(act),
        reward,
        discount,
        next_obs: with_feature(next_obs, od, &dt, feature)?,
        next_act: scale(next_act),
        next_act_valid,
        shard: vec![0; dt.len()],
        dt,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_proto::tensor::from_f32;

    fn batch() -> pb::Batch {
        pb::Batch {
            obs: Some(from_f32(&[2, 3], &[1.0, 0.0, 0.5, 0.0, 1.0, -0.5])),
            act: Some(from_f32(&[2, 1], &[2.0, -1.0])),
            reward: Some(from_f32(&[2], &[1.0, 0.0])),
            discount: Some(from_f32(&[2], &[0.99, 0.0])),
            next_obs: Some(from_f32(&[2, 3], &[1.0, 0.1, 0.4, 0.1, 0.9, -0.4])),
            next_act: Some(from_f32(&[2, 1], &[0.5, 0.0])),
            next_act_valid: Some(from_f32(&[2], &[1.0, 0.0])),
            dt: Some(from_f32(&[2], &[0.02, 0.005])),
            ..pb::Batch::default()
        }
    }

    #[test]
    fn actions_scaled_and_dt_feature_appended() {
        let feature = DtFeature::new(&[0.02, 0.01, 0.005]);
        let b = decode(&batch(), 2.0, RewardTransform::IDENTITY, Some(&feature)).expect("valid");
        assert_eq!((b.rows, b.obs_dim, b.act_dim), (2, 4, 1));
        assert_eq!(b.act, vec![0.999, -0.5], "scaled to policy units and clipped");
        assert!((b.obs[3] - 1.336).abs() < 1e-3 && (b.obs[7] + 1.069).abs() < 1e-3, "{:?}", b.obs);
        assert_eq!(b.next_obs[4..7], [0.1, 0.9, -0.4]);
        let plain = decode(&batch(), 2.0, RewardTransform::IDENTITY, None).expect("valid");
        assert_eq!(plain.obs_dim, 3);
    }

    #[test]
    fn reward_scale_and_bias_apply_per_step_inside_the_n_step_sum() {
        // Two rows from per-step rewards [1, 2, 3] (window 3, γ 0.9) and [5] (window 1, γ 0.5):
        // brute force Σ γ^i (s · r_i + b) against the decoded sums.
        let steps: [(&[f32], f32); 2] = [(&[1.0, 2.0, 3.0], 0.9), (&[5.0], 0.5)];
        let nstep = |f: &dyn Fn(f32) -> f32| -> Vec<f32> {
            steps.iter().map(|(rs, g)| rs.iter().enumerate().map(|(i, r)| g.powi(i as i32) * f(*r)).sum()).collect()
        };
        let mut b = batch();
        b.reward = Some(from_f32(&[2], &nstep(&|r| r)));
        b.gamma = Some(from_f32(&[2], &[0.9, 0.5]));
        b.window = vec![3, 1];
        let t = RewardTransform { scale: 10.0, bias: -1.0 };
        let got = decode(&b, 1.0, t, None).expect("valid").reward;
        let want = nstep(&|r| 10.0 * r - 1.0);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-4, "{got:?} vs {want:?}");
        }
        let scaled = decode(&b, 1.0, RewardTransform { scale: 0.5, bias: 0.0 }, None).expect("valid").reward;
        assert_eq!(scaled, nstep(&|r| 0.5 * r));
        b.window = vec![3];
        let err = decode(&b, 1.0, t, None).expect_err("a window short");
        assert!(matches!(err, WeightsError::Input { field: "window", .. }), "{err}");
    }

    #[test]
    fn keeping_random_rows_keeps_whole_rows() {
        let mut b = OwnedBatch::uniform(5, 3, 2, 1);
        b.reward = vec![0.0, 1.0, 2.0, 3.0, 4.0];
        let before = b.clone();
        let mut rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(2);
        b.keep_random_rows(3, &mut rng);
        assert_eq!((b.rows, b.obs.len(), b.act.len(), b.next_obs.len(), b.shard.len()), (3, 9, 6, 9, 3));
        for (row, r) in b.reward.iter().enumerate() {
            // Every kept row is one of the originals, all its columns together.
            let i = *r as usize;
            assert_eq!(b.obs[row * 3..row * 3 + 3], before.obs[i * 3..i * 3 + 3]);
            assert_eq!(b.next_act[row * 2..row * 2 + 2], before.next_act[i * 2..i * 2 + 2]);
        }
        b.keep_random_rows(3, &mut rng);
        assert_eq!(b.rows, 3, "nothing to drop");
    }

    #[test]
    fn malformed_batches_name_the_tensor() {
        let mut b = batch();
        b.reward = Some(from_f32(&[3], &[0.0; 3]));
        assert!(matches!(
            decode(&b, 1.0, RewardTransform::IDENTITY, None),
            Err(WeightsError::Input { field: "reward", .. })
        ));
        let mut b = batch();
        b.obs = None;
        assert!(matches!(
            decode(&b, 1.0, RewardTransform::IDENTITY, None),
            Err(WeightsError::Input { field: "obs", .. })
        ));
    }
}
