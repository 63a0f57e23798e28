//! Q over the pendulum's state space at the end of training (the paper's
//! appendix figure 9): for every (θ, θ̇) on a grid and every δt, min(Q₁, Q₂)
//! of the final critics at the action the final deterministic policy picks.
//!
//! Computed from the unit's last checkpoint with the learner's own networks,
//! and written as [`QGridRecord`] JSON lines so `stride plot` can redraw it.
//!
//! # Layout
//! - [`pendulum_q_grid`] — evaluates a checkpoint over the grid.
//! - [`write_q_grid`] — `q-grid.jsonl`.

use std::path::Path;

use anyhow::{Context, bail};
use stride_learner::LearnerConfig;
use stride_learner::checkpoint;
use stride_learner::cql::Cql;
use stride_policy::mlp::MlpCache;
use stride_policy::weights::{DtFeature, PolicyWeights};
use stride_proto::metric_lines::{QGridRecord, append, finite};

/// Grid points per axis.
pub const POINTS: usize = 41;
/// |θ̇| range of the grid (the pendulum's speed limit).
pub const MAX_SPEED: f64 = 8.0;

fn axis(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n).map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64).collect()
}

/// Evaluates the checkpoint in `checkpoint_dir` (trained with `learner` on
/// pendulum observations `[cos θ, sin θ, θ̇]`, actions of one torque, over the
/// δts `train_dts`) at each of `eval_dts`.
pub fn pendulum_q_grid(
    learner: &LearnerConfig,
    checkpoint_dir: &Path,
    train_dts: &[f64],
    eval_dts: &[f64],
) -> anyhow::Result<Vec<QGridRecord>> {
    let (obs_dim, act_dim) = (3usize, 1usize);
    let mut cql = Cql::new(learner.cql_config(obs_dim, act_dim));
    let Some(resumed) = checkpoint::load(&mut cql, checkpoint_dir)? else {
        bail!("no checkpoint in {}", checkpoint_dir.display());
    };
    let feature = learner.dt_conditioning.then(|| DtFeature::new(train_dts));
    let policy = PolicyWeights {
        net: cql.policy.clone(),
        head: cql.head,
        obs_dim,
        dt: feature.clone(),
        action_scale: learner.action_scale,
        version: resumed.version,
        step: resumed.step,
    };
    let theta = axis(-std::f64::consts::PI, std::f64::consts::PI, POINTS);
    let theta_dot = axis(-MAX_SPEED, MAX_SPEED, POINTS);
    let mut grids = Vec::new();
    for &dt in eval_dts {
        let mut obs = Vec::with_capacity(POINTS * POINTS * obs_dim);
        for &w in &theta_dot {
            for &th in &theta {
                obs.extend_from_slice(&[th.cos() as f32, th.sin() as f32, w as f32]);
            }
        }
        let rows = POINTS * POINTS;
        let action = policy.act(&obs, dt, true, &[]).with_context(|| format!("policy at δt {dt}"))?;
        let f = feature.as_ref().map(|f| f.feature(dt)).transpose()?;
        let mut input = Vec::with_capacity(rows * (cql.config.obs_dim + act_dim));
        for (o, a) in obs.chunks_exact(obs_dim).zip(&action) {
            input.extend_from_slice(o);
            input.extend(f);
            // The critics see actions in policy units ([−1, 1]).
            input.push(a / learner.action_scale);
        }
        let mut cache = MlpCache::default();
        let q1 = cql.q[0].forward(&input, rows, &mut cache).to_vec();
        let q2 = cql.q[1].forward(&input, rows, &mut cache);
        let q_min: Vec<Option<f64>> = q1.iter().zip(q2).map(|(a, b)| finite(f64::from(a.min(*b)))).collect();
        let q = q_min.chunks_exact(POINTS).map(<[Option<f64>]>::to_vec).collect();
        grids.push(QGridRecord { dt, step: resumed.step, theta: theta.clone(), theta_dot: theta_dot.clone(), q });
    }
    Ok(grids)
}

/// Writes one JSON line per grid to `path` (replacing it).
pub fn write_q_grid(path: &Path, grids: &[QGridRecord]) -> anyhow::Result<()> {
    let mut file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    for grid in grids {
        append(&mut file, grid)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_values_are_the_checkpoint_critics_at_the_policy_action() {
        let dir = tempfile::tempdir().expect("tempdir");
        let learner = LearnerConfig { hidden: vec![8, 8], seed: 3, ..LearnerConfig::default() };
        let dts = [0.02, 0.01, 0.005];
        let cql = Cql::new(learner.cql_config(3, 1));
        checkpoint::save(&cql, 2, cql.step, dir.path()).expect("save");
        let grids = pendulum_q_grid(&learner, dir.path(), &dts, &[0.01]).expect("grid");
        assert_eq!(grids.len(), 1);
        let g = &grids[0];
        assert_eq!((g.theta.len(), g.theta_dot.len(), g.q.len(), g.q[0].len()), (POINTS, POINTS, POINTS, POINTS));
        // One point recomputed by hand: θ = 0 (middle column), θ̇ = −8 (first row).
        let (i, j) = (POINTS / 2, 0);
        assert!(g.theta[i].abs() < 1e-12 && (g.theta_dot[j] + MAX_SPEED).abs() < 1e-12);
        let f = DtFeature::new(&dts).feature(0.01).expect("feature");
        let policy = PolicyWeights {
            net: cql.policy.clone(),
            head: cql.head,
            obs_dim: 3,
            dt: Some(DtFeature::new(&dts)),
            action_scale: 2.0,
            version: 2,
            step: 0,
        };
        let obs = [1.0f32, 0.0, -8.0];
        let a = policy.act(&obs, 0.01, true, &[]).expect("act")[0] / 2.0;
        let input = [obs[0], obs[1], obs[2], f, a];
        let mut cache = MlpCache::default();
        let q1 = cql.q[0].forward(&input, 1, &mut cache)[0];
        let q2 = cql.q[1].forward(&input, 1, &mut cache)[0];
        let got = g.q[j][i].expect("finite");
        assert!((got - f64::from(q1.min(q2))).abs() < 1e-6, "{got} vs {}", q1.min(q2));
        // The file reads back, strictly, as the records written.
        let path = dir.path().join("q-grid.jsonl");
        write_q_grid(&path, &grids).expect("write");
        let back = stride_proto::metric_lines::read_records::<QGridRecord>(&path).expect("read back");
        assert_eq!(back, grids);
    }
}
