//! The n-step sampler: builds each row's window at request time from raw rewards.
//!
//! For a start `t` in an episode with `T` transitions and a drawn `n`:
//! `window = min(n, T − t)` (windows never cross an episode end),
//! `reward = Σ_{i<window} γ_δt^i r_{t+i}`, `next_obs = s_{t+window}`,
//! `discount = 0` if the window reaches a terminal state, else `γ_δt^window`
//! (a time-limit truncation bootstraps from the last stored state). In an
//! episode that is still open, a window must end at a state already stored;
//! starts whose window does not fit yet are redrawn.
//!
//! Starts are uniform over a table's transitions: an episode is drawn uniformly
//! and accepted with probability `len / max_len` (rejection sampling), so the
//! cost of a batch does not grow with the buffer.
//!
//! # Layout
//! - [`BatchBuffers`] — column buffers of a batch, reused across batches.
//! - [`sample_into`] — fills the buffers from a plan.
//! - [`BatchBuffers::to_proto`] — packs them as a `Batch`.

use rand::Rng;
use stride_proto::pb;
use stride_proto::tensor;

use crate::store::ReplayStore;
use crate::table::{EpisodeEnd, Table};
use stride_proto::sample_plan::{MixRule, SamplePlan};

/// Draws per row before a table is declared to have no fitting window.
const MAX_TRIES_PER_ROW: usize = 10_000;

/// Column buffers of one batch, reused across requests. The learner's
/// `OwnedBatch` has the same columns after decoding the wire message, with
/// actions rescaled and the δt feature added, so the two are separate types.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct BatchBuffers {
    /// Floats per observation.
    pub obs_dim: usize,
    /// Floats per action.
    pub act_dim: usize,
    /// `[B, obs_dim]`
    pub obs: Vec<f32>,
    /// `[B, act_dim]`
    pub act: Vec<f32>,
    /// `[B]`
    pub reward: Vec<f32>,
    /// `[B]`
    pub discount: Vec<f32>,
    /// `[B, obs_dim]`
    pub next_obs: Vec<f32>,
    /// `[B, act_dim]`
    pub next_act: Vec<f32>,
    /// `[B]`
    pub next_act_valid: Vec<f32>,
    /// `[B]`
    pub dt: Vec<f32>,
    /// `[B]`
    pub gamma: Vec<f32>,
    /// `[B]`
    pub n: Vec<u32>,
    /// `[B]`
    pub window: Vec<u32>,
    /// `[B]`
    pub actor_id: Vec<u32>,
    /// `[B]`
    pub episode_id: Vec<u64>,
    /// `[B]`
    pub step_index: Vec<u64>,
    /// `[B]` index into `table_refs`
    pub table_index: Vec<u32>,
    /// Tables of the batch.
    pub table_refs: Vec<pb::TableRef>,
}

impl BatchBuffers {
    fn clear(&mut self) {
        self.obs.clear();
        self.act.clear();
        self.reward.clear();
        self.discount.clear();
        self.next_obs.clear();
        self.next_act.clear();
        self.next_act_valid.clear();
        self.dt.clear();
        self.gamma.clear();
        self.n.clear();
        self.window.clear();
        self.actor_id.clear();
        self.episode_id.clear();
        self.step_index.clear();
        self.table_index.clear();
        self.table_refs.clear();
    }

    /// Rows in the batch.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// No rows.
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    /// Packs the batch into its wire form.
    pub fn to_proto(&self) -> pb::Batch {
        let b = self.len() as u32;
        let (od, ad) = (self.obs_dim as u32, self.act_dim as u32);
        pb::Batch {
            obs: Some(tensor::from_f32(&[b, od], &self.obs)),
            act: Some(tensor::from_f32(&[b, ad], &self.act)),
            reward: Some(tensor::from_f32(&[b], &self.reward)),
            discount: Some(tensor::from_f32(&[b], &self.discount)),
            next_obs: Some(tensor::from_f32(&[b, od], &self.next_obs)),
            next_act: Some(tensor::from_f32(&[b, ad], &self.next_act)),
            next_act_valid: Some(tensor::from_f32(&[b], &self.next_act_valid)),
            dt: Some(tensor::from_f32(&[b], &self.dt)),
            n: self.n.clone(),
            window: self.window.clone(),
            actor_id: self.actor_id.clone(),
            episode_id: self.episode_id.clone(),
            step_index: self.step_index.clone(),
            gamma: Some(tensor::from_f32(&[b], &self.gamma)),
            tables: self.table_refs.clone(),
            table_index: self.table_index.clone(),
        }
    }
}

/// A table whose episodes cannot fit a window of the drawn n.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("table {topic}: no complete {n}-step window found in {tries} draws; wait for more data")]
pub struct NoWindow {
    /// The table.
    pub topic: String,
    /// The n that did not fit.
    pub n: u32,
    /// Draws made.
    pub tries: usize,
}

/// Rows per selected table: each table's planned share of the batch
/// (`TablePlan::share`, the one rule a learner over shards plans with too).
fn split_rows<R: Rng + ?Sized>(plan: &SamplePlan, rng: &mut R) -> Vec<usize> {
    let k = plan.tables.len();
    let mut rows = vec![plan.batch_size / k; k];
    match plan.mix {
        MixRule::EqualPerDt => {
            // The remainder goes to distinct tables chosen at random, so no δt is favoured.
            let mut order: Vec<usize> = (0..k).collect();
            for i in 0..plan.batch_size % k {
                let j = rng.random_range(i..k);
                order.swap(i, j);
                rows[order[i]] += 1;
            }
        }
        MixRule::Proportional => {
            // Each row's table drawn by share (the shares sum to 1; float
            // rounding past the last one falls to the last table).
            rows.iter_mut().for_each(|r| *r = 0);
            for _ in 0..plan.batch_size {
                let mut u = rng.random::<f64>();
                let pick = plan.tables.iter().position(|t| {
                    if u < t.share {
                        true
                    } else {
                        u -= t.share;
                        false
                    }
                });
                rows[pick.unwrap_or(k - 1)] += 1;
            }
        }
    }
    rows
}

/// Fills `out` with one batch following `plan`.
pub fn sample_into<R: Rng + ?Sized>(
    store: &ReplayStore,
    plan: &SamplePlan,
    rng: &mut R,
    out: &mut BatchBuffers,
) -> Result<(), NoWindow> {
    out.clear();
    let first = &store.tables()[plan.tables[0].table];
    out.obs_dim = first.obs_dim();
    out.act_dim = first.act_dim();
    let rows = split_rows(plan, rng);
    for (ti, (table_plan, &count)) in plan.tables.iter().zip(&rows).enumerate() {
        let table = &store.tables()[table_plan.table];
        out.table_refs.push(pb::TableRef { env_id: table.key().env_id.clone(), dt: table.key().dt_seconds() });
        for _ in 0..count {
            let n = table_plan.steps.draw(rng);
            let (episode, start) = draw_start(table, n, rng)?;
            push_row(out, table, episode, start, n, table_plan.gamma, ti as u32);
        }
    }
    Ok(())
}

/// A uniform start among the table's transitions whose n-window fits.
fn draw_start<R: Rng + ?Sized>(table: &Table, n: u32, rng: &mut R) -> Result<(usize, usize), NoWindow> {
    let episodes = table.episodes();
    let max_len = table.max_transitions();
    if max_len > 0 {
        for _ in 0..MAX_TRIES_PER_ROW {
            let e = rng.random_range(0..episodes.len());
            let t = rng.random_range(0..max_len);
            let episode = &episodes[e];
            if t >= episode.transitions() {
                continue;
            }
            // An open episode's window must end at a stored state.
            if episode.end == EpisodeEnd::Open && t + n as usize > episode.steps() - 1 {
                continue;
            }
            return Ok((e, t));
        }
    }
    Err(NoWindow { topic: table.key().topic(), n, tries: MAX_TRIES_PER_ROW })
}

fn push_row(out: &mut BatchBuffers, table: &Table, e: usize, t: usize, n: u32, gamma: f64, table_index: u32) {
    let (od, ad) = (table.obs_dim(), table.act_dim());
    let episode = &table.episodes()[e];
    let steps = episode.steps();
    let window = (n as usize).min(steps - t);
    let end = t + window;
    let mut reward = 0.0f64;
    let mut discount = 1.0f64;
    for &r in &episode.reward[t..end] {
        reward += discount * f64::from(r);
        discount *= gamma;
    }
    let terminal = episode.end == EpisodeEnd::Terminal && end == steps;
    out.obs.extend_from_slice(&episode.obs[t * od..(t + 1) * od]);
    out.act.extend_from_slice(&episode.act[t * ad..(t + 1) * ad]);
    out.reward.push(reward as f32);
    out.discount.push(if terminal { 0.0 } else { discount as f32 });
    out.next_obs.extend_from_slice(&episode.obs[end * od..(end + 1) * od]);
    if end < steps {
        out.next_act.extend_from_slice(&episode.act[end * ad..(end + 1) * ad]);
        out.next_act_valid.push(1.0);
    } else {
        out.next_act.extend(std::iter::repeat_n(0.0, ad));
        out.next_act_valid.push(0.0);
    }
    out.dt.push(table.key().dt_seconds() as f32);
    out.gamma.push(gamma as f32);
    out.n.push(n);
    out.window.push(window as u32);
    out.actor_id.push(episode.actor_id);
    out.episode_id.push(episode.episode_id);
    out.step_index.push(episode.first_step + t as u64);
    out.table_index.push(table_index);
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng as _;
    use stride_proto::horizon::{HorizonRule, Rounding, StepsDraw};
    use stride_proto::sample_plan::TablePlan;

    use super::*;

    fn plan(mix: MixRule, shares: &[f64], batch_size: usize) -> SamplePlan {
        let steps = StepsDraw::new(HorizonRule::OneStep, 0.01, Rounding::Bernoulli);
        let tables = shares
            .iter()
            .enumerate()
            .map(|(table, &share)| TablePlan { table, steps, gamma: 0.99, reference_dt: 0.02, share })
            .collect();
        SamplePlan { tables, mix, batch_size, horizon_seconds: 0.02, finest_dt: 0.01, waiting: Vec::new() }
    }

    #[test]
    fn rows_follow_the_plans_shares() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        // Equal per δt: 10 rows over 3 tables are 3 or 4 each, 10 in all.
        let equal = split_rows(&plan(MixRule::EqualPerDt, &[1.0 / 3.0; 3], 10), &mut rng);
        assert!(equal.iter().sum::<usize>() == 10 && equal.iter().all(|&r| r == 3 || r == 4), "{equal:?}");
        // Proportional: 20 000 rows by shares 0.1 / 0.3 / 0.6, binomial within 5 standard deviations.
        let shares = [0.1, 0.3, 0.6];
        let rows = split_rows(&plan(MixRule::Proportional, &shares, 20_000), &mut rng);
        assert_eq!(rows.iter().sum::<usize>(), 20_000);
        for (got, p) in rows.iter().zip(shares) {
            let sd = (20_000.0 * p * (1.0 - p)).sqrt();
            assert!((*got as f64 - 20_000.0 * p).abs() < 5.0 * sd, "{rows:?}");
        }
    }
}
