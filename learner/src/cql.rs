//! One CQL(H) update on an n-step batch, as in the paper and its public code
//! (young-geng/JaxCQL as used by stanford-iris-lab/offline_rl_at_multiple_freqs).
//!
//! Every loss uses the parameters from before the update; then all optimiser
//! steps run; then the target networks move by Polyak averaging.
//!
//! - α: `L_α = −log α · mean(log π(ã|s) + H̄)`, H̄ = −|A|.
//! - Policy: `L_π = mean(α · log π(ã|s) − min(Q₁, Q₂)(s, ã)) + w_mse · mean((ã − a)²)`,
//!   ã ~ π(s) reparameterised; the second term ([`CqlConfig::policy_mse_weight`],
//!   the public code's `mse_loss`, 0 by default) pulls the sampled action to the
//!   data action, the mean running over rows and action dimensions.
//! - Target (no gradient, no entropy backup): `y = r + discount · min(Q̄₁, Q̄₂)(s′, a′)`,
//!   a′ ~ π(s′), with the batch's `discount` = γ_δt^n (0 at terminals).
//! - Critics: `mean((Qᵢ(s, a) − y)²)` plus `w · mean(T · logsumexp(cat / T) − Qᵢ(s_c, a_c))`,
//!   where `cat` holds, for 10 actions each, `Qᵢ(s_c, a_rand) − log 0.5^|A|`,
//!   `Qᵢ(s_c, a_π) − log π(a_π|·)` and `Qᵢ(s_c, a_π′) − log π(a_π′|·)`: the
//!   importance-sampled logsumexp of CQL(H). `(s_c, a_c)` is the bootstrap state
//!   with its data action (`s_{t+n}`, `a_{t+n}`: the paper's objective; rows
//!   without a data action there are left out of the term) or the first state
//!   with the batch action (the public code), see [`RegulariserState`].
//!
//! - Behaviour cloning ([`CqlConfig::bc_only`]): the policy loss is
//!   `mean((tanh(μ(s)) − a)²)` over rows and action dimensions, d3rlpy's `BC`;
//!   no critic and no α is trained.
//! - BC warm-up (the first [`CqlConfig::bc_warmup_updates`] updates of CQL,
//!   the reference's `bc_steps`): the policy loss is
//!   `mean(α·log π(ã|s) − log π(a|s))`, the data action's likelihood with the
//!   entropy term kept; critics and α train as usual.
//!
//! # Layout
//! - [`CqlConfig`], [`RegulariserState`] — settings, with the paper's defaults.
//! - [`Batch`] — the columns of one n-step batch.
//! - [`Cql`] — networks, optimisers and the reusable buffers of an update.
//! - [`UpdateMetrics`] — what one update reports.

// Index loops over row-major buffers read closer to the formulas than iterator chains.
#![allow(clippy::needless_range_loop)]

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::adam::{Adam, AdamConfig};
use crate::second_core::SecondCore;
use stride_policy::grouped::GroupedInput;
use stride_policy::linear::Init;
use stride_policy::mlp::{Mlp, MlpCache, MlpGrads};
use stride_policy::tanh_gaussian::{HeadCache, TanhGaussianHead, standard_normal};

/// The [`BcBuffers`] of a `&mut Scratch` for behaviour cloning
/// (`bc_only`), borrowed field by field so that the policy outputs in its
/// `pi_cache` stay readable.
macro_rules! bc_buffers {
    ($s:expr) => {
        BcBuffers {
            cache: &mut $s.head_aux_cache,
            action: &mut $s.a_aux,
            log_prob: &mut $s.logp_aux,
            d_action: &mut $s.d_a_new,
            d_log_prob: &mut $s.d_logp_new,
            d_net_out: &mut $s.d_pi_out,
        }
    };
}

/// Where the CQL regulariser is evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RegulariserState {
    /// At the bootstrap state `s_{t+n}` with the data action `a_{t+n}` (the
    /// paper's complete objective). The policy actions of the logsumexp are two
    /// independent sets drawn at `s_{t+n}` (the batch holds no later state).
    Bootstrap,
    /// At the first state `s_t` with the batch action (the public code); policy
    /// actions are drawn at `s_t` and at `s_{t+n}`.
    First,
}

/// CQL settings; [`CqlConfig::paper`] gives the pendulum defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct CqlConfig {
    /// Observation features (δt feature included, if used).
    pub obs_dim: usize,
    /// Action dimensions (actions live in [−1, 1]).
    pub act_dim: usize,
    /// Hidden widths of every network.
    pub hidden: Vec<usize>,
    /// Critic learning rate.
    pub q_lr: f32,
    /// Policy learning rate.
    pub policy_lr: f32,
    /// α learning rate.
    pub alpha_lr: f32,
    /// Behaviour cloning only: the policy regresses onto the data actions;
    /// critics, targets and α stay as initialised.
    pub bc_only: bool,
    /// The first this many updates train the policy by behaviour cloning
    /// instead of SAC's loss (critics and α train as usual).
    pub bc_warmup_updates: u64,
    /// Weight of `mean((ã − a)²)` in the policy loss after the warm-up (the
    /// public code's `mse_loss`); 0 leaves SAC's loss as it is.
    pub policy_mse_weight: f32,
    /// Polyak rate of the target critics.
    pub tau: f32,
    /// Weight of the CQL regulariser.
    pub cql_weight: f32,
    /// Sampled actions per set (three sets: random, π, π′).
    pub cql_actions: usize,
    /// logsumexp temperature.
    pub cql_temperature: f32,
    /// Entropy target; `None` means −|A|.
    pub target_entropy: Option<f32>,
    /// Where the regulariser is evaluated.
    pub regulariser_state: RegulariserState,
    /// Seed of initialisation and every draw.
    pub seed: u64,
    /// Run the two critics' passes on two threads (one learner per machine);
    /// off when several learners share the cores (an experiment's scheduler).
    pub parallel_critics: bool,
    /// Operands of the networks' products (resolved for this CPU).
    pub precision: stride_policy::gemm::Precision,
}

impl CqlConfig {
    /// The paper's pendulum settings at these sizes.
    pub fn paper(obs_dim: usize, act_dim: usize, hidden: Vec<usize>) -> Self {
        Self {
            obs_dim,
            act_dim,
            hidden,
            q_lr: 3e-4,
            policy_lr: 3e-4,
            alpha_lr: 3e-4,
            bc_only: false,
            bc_warmup_updates: 0,
            policy_mse_weight: 0.0,
            tau: 5e-3,
            cql_weight: 5.0,
            cql_actions: 10,
            cql_temperature: 1.0,
            target_entropy: None,
            regulariser_state: RegulariserState::Bootstrap,
            seed: 0,
            parallel_critics: true,
            precision: stride_policy::gemm::Precision::F32,
        }
    }
}

/// The columns of one n-step batch (row-major, `rows` rows).
#[derive(Debug, Clone, Copy)]
pub struct Batch<'a> {
    /// Rows.
    pub rows: usize,
    /// `[rows, obs_dim]` s_t.
    pub obs: &'a [f32],
    /// `[rows, act_dim]` a_t.
    pub act: &'a [f32],
    /// `[rows]` n-step discounted reward.
    pub reward: &'a [f32],
    /// `[rows]` γ_δt^n, 0 at terminals.
    pub discount: &'a [f32],
    /// `[rows, obs_dim]` s_{t+n}.
    pub next_obs: &'a [f32],
    /// `[rows, act_dim]` a_{t+n} (zeros where invalid).
    pub next_act: &'a [f32],
    /// `[rows]` 1 where a_{t+n} exists.
    pub next_act_valid: &'a [f32],
}

/// What one update reports (all computed before the parameters moved).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateMetrics {
    /// TD loss of each critic.
    pub td_loss: [f32; 2],
    /// CQL regulariser of each critic (weighted).
    pub cql_loss: [f32; 2],
    /// Policy loss.
    pub policy_loss: f32,
    /// α loss.
    pub alpha_loss: f32,
    /// α = exp(log α).
    pub alpha: f32,
    /// Mean of Q₁(s, a) over the batch.
    pub mean_q: f32,
    /// Mean log π(ã|s).
    pub mean_log_pi: f32,
}

impl UpdateMetrics {
    /// The names of [`Self::values`], in order.
    pub const NAMES: [&'static str; 9] = [
        "td_loss[0]",
        "td_loss[1]",
        "cql_loss[0]",
        "cql_loss[1]",
        "policy_loss",
        "alpha_loss",
        "alpha",
        "mean_q",
        "mean_log_pi",
    ];

    /// Every figure as one array (for comparing runs update by update).
    pub fn values(&self) -> [f32; 9] {
        [
            self.td_loss[0],
            self.td_loss[1],
            self.cql_loss[0],
            self.cql_loss[1],
            self.policy_loss,
            self.alpha_loss,
            self.alpha,
            self.mean_q,
            self.mean_log_pi,
        ]
    }
}

/// Networks, optimisers and the buffers one update reuses.
#[derive(Debug, Clone)]
pub struct Cql {
    /// Settings.
    pub config: CqlConfig,
    /// Online critics.
    pub q: [Mlp; 2],
    /// Target critics.
    pub q_target: [Mlp; 2],
    /// Policy network (outputs mean and raw log-std).
    pub policy: Mlp,
    /// Policy head (tanh-squashed Gaussian with learned log-std scale and offset).
    pub head: TanhGaussianHead,
    /// log α.
    pub log_alpha: f32,
    /// Updates done.
    pub step: u64,
    /// Critic optimisers.
    pub q_opt: [Adam; 2],
    /// Policy network optimiser.
    pub policy_opt: Adam,
    /// Optimiser of the head's two scalars.
    pub head_opt: Adam,
    /// Optimiser of log α.
    pub alpha_opt: Adam,
    /// The update's random draws (policy samples, CQL actions); checkpointed.
    pub(crate) rng: Pcg64Mcg,
    s: Scratch,
    /// Runs half of each two-core section when `config.parallel_critics`.
    second_core: SecondCore,
    /// Rows of one chunk of the critic pass ([`chunk_rows`]; tests set fewer).
    critic_chunk_rows: usize,
}

/// Buffers sized on the first update and reused.
#[derive(Debug, Clone)]
struct Scratch {
    /// The critic rows: their distinct states (`[s_t; s_c]`), each row's
    /// action, and the local state indices of a chunk ([`CriticInputs`]).
    q_states: Vec<f32>,
    q_actions: Vec<f32>,
    one_each: Vec<u32>,
    n_each: Vec<u32>,
    /// (rows per chunk, rows per state) that `one_each` and `n_each` were built for.
    chunk_shape: (usize, usize),
    /// Each critic's values at the data rows `(s_c, a_c)`.
    data_q: [Vec<f32>; 2],
    q_pi_in: Vec<f32>,
    q_t_in: Vec<f32>,
    q_cache: [MlpCache; 2],
    q_pi_cache: [MlpCache; 2],
    q_t_cache: [MlpCache; 2],
    q_grads: Vec<MlpGrads>,
    d_q: [Vec<f32>; 2],
    d_q_pi: [Vec<f32>; 2],
    d_q_pi_in: [Vec<f32>; 2],
    pi_cache: MlpCache,
    pi_next_cache: MlpCache,
    pi_grads: Vec<MlpGrads>,
    head_cache: HeadCache,
    head_aux_cache: HeadCache,
    eps: Vec<f32>,
    eps_aux: Vec<f32>,
    a_new: Vec<f32>,
    logp_new: Vec<f32>,
    d_a_new: Vec<f32>,
    d_logp_new: Vec<f32>,
    d_pi_out: Vec<f32>,
    a_aux: Vec<f32>,
    logp_aux: Vec<f32>,
    /// The CQL policy-action sets at s_c and at s′.
    cql_sets: [PolicyActionSet; 2],
    cql_logp: Vec<f32>,
    cql_act: Vec<f32>,
    target: Vec<f32>,
}

/// One CQL policy-action set's buffers: its noise (drawn by the update, in
/// order), each state's policy output repeated k times, and the sampled
/// actions with their log-probabilities.
#[derive(Debug, Clone)]
struct PolicyActionSet {
    net_rep: Vec<f32>,
    eps: Vec<f32>,
    action: Vec<f32>,
    log_prob: Vec<f32>,
    cache: HeadCache,
}

impl PolicyActionSet {
    fn new(act_dim: usize) -> Self {
        Self {
            net_rep: Vec::new(),
            eps: Vec::new(),
            action: Vec::new(),
            log_prob: Vec::new(),
            cache: HeadCache::new(0, act_dim),
        }
    }

    /// `k` actions per state through `head` from the policy outputs
    /// `out[states, 2 · ad]` and the noise already in `eps`, row `state · k + j`.
    fn sample(&mut self, head: &TanhGaussianHead, out: &[f32], (states, k, ad): (usize, usize, usize)) {
        self.net_rep.resize(states * k * 2 * ad, 0.0);
        for (st, src) in out.chunks_exact(2 * ad).take(states).enumerate() {
            for j in 0..k {
                let dst = (st * k + j) * 2 * ad;
                self.net_rep[dst..dst + 2 * ad].copy_from_slice(src);
            }
        }
        self.action.resize(states * k * ad, 0.0);
        self.log_prob.resize(states * k, 0.0);
        head.forward(
            &self.net_rep,
            &self.eps,
            states * k,
            false,
            &mut self.cache,
            &mut self.action,
            &mut self.log_prob,
        );
    }
}

/// What both critic passes read.
struct CriticInputs<'a> {
    /// The critic rows' distinct states (`[s_t; s_c]`, `[2b, od]`) and each
    /// row's action (`[rows, ad]`): TD rows, then data rows, then the CQL rows.
    states: &'a [f32],
    obs_dim: usize,
    actions: &'a [f32],
    act_dim: usize,
    /// Local state indices of one chunk: `0, 1, 2, …` (TD and data rows, one
    /// state each) and `0 × n, 1 × n, …` (CQL rows, `n` per state).
    one_each: &'a [u32],
    n_each: &'a [u32],
    /// Rows of one chunk ([`chunk_rows`]).
    chunk_rows: usize,
    rows: usize,
    batch_rows: usize,
    actions_per_state: usize,
    target: &'a [f32],
    cql_logp: &'a [f32],
    valid: Option<&'a [f32]>,
    valid_count: f32,
    weight: f32,
    temperature: f32,
}

/// Floats of one hidden activation buffer in a chunk of the critic pass
/// (1 024 rows at width 64, 256 at 256). A chunk's activations and deltas
/// then stay in cache from its forward through its backward, where the whole
/// batch (8 192 rows: 2 MiB per buffer at width 64, 8 MiB at 256) streamed
/// every element-wise pass through memory. Measured on 16 384 to 2 097 152
/// floats: 65 536 and 131 072 were the fastest (docs/BENCHMARKS.md).
const CHUNK_FLOATS: usize = 64 * 1024;

/// Rows of a chunk of the critic pass for these hidden widths.
fn chunk_rows(hidden: &[usize]) -> usize {
    (CHUNK_FLOATS / hidden.iter().copied().max().unwrap_or(1).max(1)).max(1)
}

/// Row ranges of the critic pass's chunks and the local state indices each
/// reads: `(first row, rows, first state, one state per n rows)`. TD and data
/// rows come first; CQL chunks hold whole states, so each state's logsumexp
/// is complete inside its chunk.
fn critic_chunks(b: usize, n: usize, chunk: usize) -> impl Iterator<Item = (usize, usize, usize, bool)> {
    let plain_rows = if n > 0 { 2 * b } else { b };
    let states = (chunk / n.max(1)).max(1);
    let plain = (0..plain_rows).step_by(chunk).map(move |r| (r, chunk.min(plain_rows - r), r, false));
    let cql = (0..if n > 0 { b } else { 0 })
        .step_by(states)
        .map(move |st| (2 * b + st * n, states.min(b - st) * n, b + st, true));
    plain.chain(cql)
}

#[derive(Debug, Clone, Copy)]
struct CriticResult {
    td: f32,
    cql: f32,
    mean_q: f32,
}

/// Forward, losses and backward of one critic over every critic row: TD rows
/// `[0, b)`, data rows of the regulariser `[b, 2b)`, then `actions_per_state`
/// sampled actions per state. The rows go through in chunks
/// ([`critic_chunks`]), each forward, loss and backward in turn, the weight
/// gradients summed over the chunks: the losses and gradients are those of
/// the whole batch, up to the order of the f32 sums.
fn critic_pass(
    q: &Mlp,
    x: &CriticInputs<'_>,
    cache: &mut MlpCache,
    d_q: &mut Vec<f32>,
    data_q: &mut Vec<f32>,
    grads: &mut MlpGrads,
) -> CriticResult {
    let (b, n, temp) = (x.batch_rows, x.actions_per_state, x.temperature);
    let (od, ad) = (x.obs_dim, x.act_dim);
    d_q.resize(x.rows, 0.0);
    data_q.resize(b, 0.0);
    let (mut td, mut cql, mut q_sum) = (0.0f64, 0.0f64, 0.0f32);
    for (index, (r0, rows, state0, repeated)) in critic_chunks(b, n, x.chunk_rows).enumerate() {
        let group = if repeated { &x.n_each[..rows] } else { &x.one_each[..rows] };
        let states = rows / if repeated { n } else { 1 };
        let input = GroupedInput::new(
            &x.states[state0 * od..(state0 + states) * od],
            od,
            &x.actions[r0 * ad..(r0 + rows) * ad],
            ad,
            group,
        );
        let qv = q.forward_grouped(&input, cache);
        let d = &mut d_q[r0..r0 + rows];
        if repeated {
            for local in 0..states {
                let st = state0 - b + local;
                let valid = x.valid.map_or(1.0, |v| v[st]);
                let (qs, ds) = (&qv[local * n..(local + 1) * n], &mut d[local * n..(local + 1) * n]);
                let logp = &x.cql_logp[st * n..(st + 1) * n];
                let cat = |j: usize| (qs[j] - logp[j]) / temp;
                let max = (0..n).map(cat).fold(f32::NEG_INFINITY, f32::max);
                // Each exponential once (libm-free, so the loop vectorises), kept in
                // d_q and scaled into the softmax below.
                let mut sum = 0.0f32;
                for j in 0..n {
                    let w = stride_policy::vector_math::exp(cat(j) - max);
                    ds[j] = w;
                    sum += w;
                }
                let lse = temp * (max + sum.ln());
                cql += f64::from(valid * (lse - data_q[st]));
                // d(T · lse)/dq_j = softmax_j.
                let per_weight = x.weight * valid / x.valid_count / sum;
                ds.iter_mut().for_each(|v| *v *= per_weight);
            }
        } else {
            for (i, (&qv, d)) in qv.iter().zip(d.iter_mut()).enumerate() {
                let r = r0 + i;
                if r < b {
                    let err = qv - x.target[r];
                    td += f64::from(err * err);
                    *d = 2.0 * err / b as f32;
                    q_sum += qv;
                } else {
                    // The data term: d/dq(s_c, a_c) = −1, its value read by the CQL chunks.
                    let st = r - b;
                    data_q[st] = qv;
                    *d = -x.weight * x.valid.map_or(1.0, |v| v[st]) / x.valid_count;
                }
            }
        }
        q.backward_grouped(&input, cache, d, grads, index > 0);
    }
    CriticResult {
        td: (td / b as f64) as f32,
        cql: (f64::from(x.weight) * cql / f64::from(x.valid_count)) as f32,
        mean_q: q_sum / b as f32,
    }
}

impl Scratch {
    fn new(act_dim: usize) -> Self {
        Self {
            q_states: Vec::new(),
            q_actions: Vec::new(),
            one_each: Vec::new(),
            n_each: Vec::new(),
            chunk_shape: (0, 0),
            data_q: Default::default(),
            q_pi_in: Vec::new(),
            q_t_in: Vec::new(),
            q_cache: Default::default(),
            q_pi_cache: Default::default(),
            q_t_cache: Default::default(),
            q_grads: Vec::new(),
            d_q: Default::default(),
            d_q_pi: Default::default(),
            d_q_pi_in: Default::default(),
            pi_cache: MlpCache::default(),
            pi_next_cache: MlpCache::default(),
            pi_grads: Vec::new(),
            head_cache: HeadCache::new(0, act_dim),
            head_aux_cache: HeadCache::new(0, act_dim),
            eps: Vec::new(),
            eps_aux: Vec::new(),
            a_new: Vec::new(),
            logp_new: Vec::new(),
            d_a_new: Vec::new(),
            d_logp_new: Vec::new(),
            d_pi_out: Vec::new(),
            a_aux: Vec::new(),
            logp_aux: Vec::new(),
            cql_sets: [PolicyActionSet::new(act_dim), PolicyActionSet::new(act_dim)],
            cql_logp: Vec::new(),
            cql_act: Vec::new(),
            target: Vec::new(),
        }
    }
}

fn concat_rows(out: &mut Vec<f32>, start_row: usize, obs: &[f32], od: usize, act: &[f32], ad: usize, rows: usize) {
    let w = od + ad;
    out.resize(out.len().max((start_row + rows) * w), 0.0);
    for r in 0..rows {
        let dst = &mut out[(start_row + r) * w..(start_row + r + 1) * w];
        dst[..od].copy_from_slice(&obs[r * od..(r + 1) * od]);
        dst[od..].copy_from_slice(&act[r * ad..(r + 1) * ad]);
    }
}

impl Cql {
    /// Fresh networks initialised as the reference code does (hidden layers
    /// LeCun normal, last layers variance scaling 1e-2, zero biases).
    pub fn new(config: CqlConfig) -> Self {
        let mut rng = Pcg64Mcg::seed_from_u64(config.seed);
        let (od, ad) = (config.obs_dim, config.act_dim);
        let mut q_widths = vec![od + ad];
        q_widths.extend(&config.hidden);
        q_widths.push(1);
        let mut pi_widths = vec![od];
        pi_widths.extend(&config.hidden);
        pi_widths.push(2 * ad);
        let last = Init::VarianceScalingUniform(1e-2);
        let q = [
            Mlp::new(&q_widths, Init::LecunNormal, last, &mut rng),
            Mlp::new(&q_widths, Init::LecunNormal, last, &mut rng),
        ];
        let policy = Mlp::new(&pi_widths, Init::LecunNormal, last, &mut rng);
        let q_cfg = AdamConfig::with_lr(config.q_lr);
        let pi_cfg = AdamConfig::with_lr(config.policy_lr);
        Self {
            q_target: q.clone(),
            q_opt: [Adam::for_mlp(q_cfg, &q[0]), Adam::for_mlp(q_cfg, &q[1])],
            policy_opt: Adam::for_mlp(pi_cfg, &policy),
            head_opt: Adam::new(pi_cfg, &[2]),
            alpha_opt: Adam::new(AdamConfig::with_lr(config.alpha_lr), &[1]),
            head: TanhGaussianHead::new(ad),
            log_alpha: 0.0,
            step: 0,
            q,
            policy,
            rng,
            s: Scratch::new(ad),
            second_core: SecondCore::default(),
            critic_chunk_rows: chunk_rows(&config.hidden),
            config,
        }
    }

    fn target_entropy(&self) -> f32 {
        self.config.target_entropy.unwrap_or(-(self.config.act_dim as f32))
    }

    /// Q₁(s, a) for the batch's rows (monitoring: mean Q per δt).
    pub fn q_values(&self, batch: &Batch<'_>) -> Vec<f32> {
        let (od, ad) = (self.config.obs_dim, self.config.act_dim);
        let mut input = Vec::new();
        concat_rows(&mut input, 0, batch.obs, od, batch.act, ad, batch.rows);
        let mut cache = MlpCache::default();
        self.q[0].forward(&input, batch.rows, &mut cache).to_vec()
    }

    /// Mean |tanh(μ(s)) − a| over the action dimensions, per row: how far the
    /// deterministic policy is from the data action (policy units).
    pub fn policy_gaps(&self, batch: &Batch<'_>) -> Vec<f32> {
        let ad = self.config.act_dim;
        let mut cache = MlpCache::default();
        let out = self.policy.forward(batch.obs, batch.rows, &mut cache);
        (0..batch.rows)
            .map(|r| {
                let mean = &out[r * 2 * ad..r * 2 * ad + ad];
                let data = &batch.act[r * ad..(r + 1) * ad];
                mean.iter().zip(data).map(|(m, a)| (m.tanh() - a).abs()).sum::<f32>() / ad as f32
            })
            .collect()
    }

    /// The squared TD error (Q₁(s, a) − y)² of every row of the last update
    /// (or [`Self::gradients`]), from before the parameters moved; empty
    /// before the first update and in behaviour cloning.
    pub fn last_td_errors(&self) -> Vec<f32> {
        // critic_pass leaves d_q[r] = 2 (Q − y) / b on the TD rows.
        let d = &self.s.d_q[0];
        let b = self.s.target.len().min(d.len());
        d[..b].iter().map(|g| (g * b as f32 / 2.0).powi(2)).collect()
    }

    /// One update on `batch`, its products in the configured precision.
    pub fn update(&mut self, batch: &Batch<'_>) -> UpdateMetrics {
        self.config.precision.run(|| self.update_in_precision(batch))
    }

    fn update_in_precision(&mut self, batch: &Batch<'_>) -> UpdateMetrics {
        if self.config.bc_only {
            let metrics = self.compute_bc(batch);
            self.policy_opt.step_mlp(&mut self.policy, &self.s.pi_grads[0]);
            self.step += 1;
            return metrics;
        }
        // The network gradients stay in the scratch buffers: no copy per update.
        let small = self.compute(batch);
        let s = &self.s;
        let (q0, q1, pi) = (&s.q_grads[0], &s.q_grads[1], &s.pi_grads[0]);
        step_all(&mut self.q_opt, &mut self.q, [q0, q1], (&mut self.policy_opt, &mut self.policy, pi));
        self.finish_step(&small);
        small.metrics
    }

    /// Every gradient of one update, with the current parameters (a copy, for
    /// inspection and tests; [`Self::update`] does not copy).
    pub fn gradients(&mut self, batch: &Batch<'_>) -> Gradients {
        if self.config.bc_only {
            let metrics = self.compute_bc(batch);
            return Gradients {
                q: [self.q[0].zero_grads(), self.q[1].zero_grads()],
                policy: self.s.pi_grads[0].clone(),
                head: [0.0; 2],
                log_alpha: 0.0,
                metrics,
            };
        }
        let small = self.compute(batch);
        Gradients {
            q: [self.s.q_grads[0].clone(), self.s.q_grads[1].clone()],
            policy: self.s.pi_grads[0].clone(),
            head: small.head,
            log_alpha: small.log_alpha,
            metrics: small.metrics,
        }
    }

    /// Behaviour cloning only: the MSE policy gradient into the scratch
    /// buffers; the loss is reported as `policy_loss`.
    fn compute_bc(&mut self, batch: &Batch<'_>) -> UpdateMetrics {
        let b = batch.rows;
        let s = &mut self.s;
        let pi_out = self.policy.forward(batch.obs, b, &mut s.pi_cache);
        let loss = bc_gradient(&self.head, pi_out, batch, bc_buffers!(s));
        s.pi_grads.resize_with(1, || self.policy.zero_grads());
        self.policy.backward(batch.obs, &mut s.pi_cache, &s.d_pi_out, &mut s.pi_grads[0], false, None);
        UpdateMetrics { policy_loss: loss, alpha: self.log_alpha.exp(), ..UpdateMetrics::default() }
    }

    /// Computes every gradient into the scratch buffers; returns the scalar ones.
    fn compute(&mut self, batch: &Batch<'_>) -> ScalarGrads {
        let (od, ad, b) = (self.config.obs_dim, self.config.act_dim, batch.rows);
        // Weight 0 (SAC critics, e.g. an online agent): no regulariser rows at all,
        // which makes the update several times cheaper.
        let regularised = self.config.cql_weight > 0.0;
        let k = if regularised { self.config.cql_actions } else { 0 };
        let temp = self.config.cql_temperature;
        let target_entropy = self.target_entropy();
        let s = &mut self.s;
        let alpha = self.log_alpha.exp();

        // π(s): reparameterised actions for the policy and α losses.
        s.eps.resize(b * ad, 0.0);
        standard_normal(&mut self.rng, &mut s.eps);
        s.a_new.resize(b * ad, 0.0);
        s.logp_new.resize(b, 0.0);
        // Network outputs stay in their caches (borrowed, not copied): each
        // cache is written only by its own forward pass. π(s) and π(s′) (for
        // the target and the CQL sets) are independent: one per core.
        let parallel = self.config.parallel_critics;
        let second_core = &self.second_core;
        let policy = &self.policy;
        let (pi_out, pi_next_out) = second_core.join(
            parallel,
            || policy.forward(batch.obs, b, &mut s.pi_cache),
            || policy.forward(batch.next_obs, b, &mut s.pi_next_cache),
        );
        self.head.forward(pi_out, &s.eps, b, false, &mut s.head_cache, &mut s.a_new, &mut s.logp_new);

        // Target: y = r + discount · min(Q̄₁, Q̄₂)(s′, a′).
        s.eps_aux.resize(b * ad, 0.0);
        standard_normal(&mut self.rng, &mut s.eps_aux);
        s.a_aux.resize(b * ad, 0.0);
        s.logp_aux.resize(b, 0.0);
        self.head.forward(pi_next_out, &s.eps_aux, b, false, &mut s.head_aux_cache, &mut s.a_aux, &mut s.logp_aux);
        s.q_t_in.clear();
        concat_rows(&mut s.q_t_in, 0, batch.next_obs, od, &s.a_aux, ad, b);
        // The policy loss's critic inputs (s, π(s)): the critics are not trained
        // by it, so their values at the current parameters can come now.
        s.q_pi_in.clear();
        concat_rows(&mut s.q_pi_in, 0, batch.obs, od, &s.a_new, ad, b);
        // The regulariser's state s_c: s_{t+n} (bootstrap) or s_t.
        let bootstrap = self.config.regulariser_state == RegulariserState::Bootstrap;
        let cur_out: &[f32] = if bootstrap { pi_next_out } else { pi_out };
        let next_out: &[f32] = pi_next_out;
        // CQL actions: row (2b + state·3k + j): k uniform, k from π(·|s_c),
        // k from π(·|s′). Every draw comes here, in one order, so one core or
        // two give the same actions; pushing the policy sets' noise through
        // the head is shared out below.
        s.cql_act.resize(b * 3 * k * ad, 0.0);
        s.cql_logp.resize(b * 3 * k, 0.0);
        if regularised {
            let random_logp = (ad as f32) * 0.5f32.ln();
            for row in (0..b).flat_map(|st| (0..k).map(move |j| st * 3 * k + j)) {
                for d in 0..ad {
                    s.cql_act[row * ad + d] = self.rng.random_range(-1.0f32..1.0);
                }
                s.cql_logp[row] = random_logp;
            }
            for set in &mut s.cql_sets {
                set.eps.resize(b * k * ad, 0.0);
                standard_normal(&mut self.rng, &mut set.eps);
            }
        }
        let [set_cur, set_next] = &mut s.cql_sets;
        let head = &self.head;
        // Per critic: its target network at (s′, a′) and itself at (s, π(s)),
        // one critic per core, each core drawing one of the CQL policy sets.
        let (q_t_in, q_pi_in) = (&s.q_t_in, &s.q_pi_in);
        let [t_cache1, t_cache2] = &mut s.q_t_cache;
        let [qp_cache1, qp_cache2] = &mut s.q_pi_cache;
        let (q, q_target) = (&self.q, &self.q_target);
        let ((t1, qp1), (t2, qp2)) = second_core.join(
            parallel,
            || {
                if regularised {
                    set_cur.sample(head, cur_out, (b, k, ad));
                }
                (q_target[0].forward(q_t_in, b, t_cache1), q[0].forward(q_pi_in, b, qp_cache1))
            },
            || {
                if regularised {
                    set_next.sample(head, next_out, (b, k, ad));
                }
                (q_target[1].forward(q_t_in, b, t_cache2), q[1].forward(q_pi_in, b, qp_cache2))
            },
        );
        s.target.resize(b, 0.0);
        for r in 0..b {
            s.target[r] = batch.reward[r] + batch.discount[r] * t1[r].min(t2[r]);
        }
        // The policy loss and its gradient with respect to each critic's value.
        s.d_logp_new.resize(b, 0.0);
        let mut policy_loss = 0.0f64;
        let mut logp_sum = 0.0f64;
        for i in 0..2 {
            s.d_q_pi[i].resize(b, 0.0);
        }
        for r in 0..b {
            let min = qp1[r].min(qp2[r]);
            policy_loss += f64::from(alpha * s.logp_new[r] - min);
            logp_sum += f64::from(s.logp_new[r]);
            s.d_logp_new[r] = alpha / b as f32;
            // d(−min)/dQ goes to the smaller critic.
            let first = qp1[r] <= qp2[r];
            s.d_q_pi[0][r] = if first { -1.0 / b as f32 } else { 0.0 };
            s.d_q_pi[1][r] = if first { 0.0 } else { -1.0 / b as f32 };
        }

        // Critic rows: [0, b) TD at (s, a); [b, 2b) data term at (s_c, a_c);
        // then 3k actions per state at s_c: k random, k π(·), k π′(·). The
        // critics read them grouped: each distinct state once ([s; s_c]), so
        // the first layer multiplies the 3k repeats of a state's features
        // once (`stride_policy::grouped`).
        let (sc_obs, sc_act) = if bootstrap { (batch.next_obs, batch.next_act) } else { (batch.obs, batch.act) };
        let sc_valid = bootstrap.then_some(batch.next_act_valid);
        let rows = if regularised { 2 * b + 3 * k * b } else { b };
        s.q_states.clear();
        s.q_states.extend_from_slice(&batch.obs[..b * od]);
        s.q_actions.clear();
        s.q_actions.extend_from_slice(&batch.act[..b * ad]);
        if regularised {
            s.q_states.extend_from_slice(&sc_obs[..b * od]);
            s.q_actions.extend_from_slice(&sc_act[..b * ad]);
        }
        // The chunks' local state indices depend only on the chunk size and k:
        // built on the first update (or when either changes), not every update.
        let chunk_rows = self.critic_chunk_rows;
        let per_state = (3 * k).max(1);
        let n_rows = (chunk_rows / per_state).max(1) * per_state;
        if s.chunk_shape != (chunk_rows, per_state) {
            s.chunk_shape = (chunk_rows, per_state);
            s.one_each.clear();
            s.one_each.extend(0..chunk_rows as u32);
            s.n_each.clear();
            s.n_each.extend((0..n_rows).map(|r| (r / per_state) as u32));
        }
        if regularised {
            // The policy sets into their rows, then every CQL action after the data rows'.
            for (set, draws) in [(1usize, &*set_cur), (2, &*set_next)] {
                for st in 0..b {
                    for j in 0..k {
                        let src = st * k + j;
                        let row = st * 3 * k + set * k + j;
                        s.cql_act[row * ad..(row + 1) * ad].copy_from_slice(&draws.action[src * ad..(src + 1) * ad]);
                        s.cql_logp[row] = draws.log_prob[src];
                    }
                }
            }
            s.q_actions.extend_from_slice(&s.cql_act);
        }
        let valid_count: f32 = sc_valid.map_or(b as f32, |v| v.iter().sum::<f32>()).max(1.0);

        let mut metrics = UpdateMetrics { alpha, ..UpdateMetrics::default() };
        s.q_grads.resize_with(2, || self.q[0].zero_grads());
        let shared = CriticInputs {
            states: &s.q_states,
            obs_dim: od,
            actions: &s.q_actions,
            act_dim: ad,
            one_each: &s.one_each,
            n_each: &s.n_each,
            chunk_rows,
            rows,
            batch_rows: b,
            actions_per_state: 3 * k,
            target: &s.target,
            cql_logp: &s.cql_logp,
            valid: sc_valid,
            valid_count,
            weight: self.config.cql_weight,
            temperature: temp,
        };
        // The two critics are independent and hold ~90 % of the FLOPs: one each
        // per core, every GEMM inside single-threaded (see docs/BENCHMARKS.md).
        // The second runs on a parked worker (`second_core`): a thread spawned
        // per section cost ~0.3 ms of a ~2.5 ms update at 64-64.
        // Each core then carries its critic's policy-loss gradient back to the action.
        let [q0, q1] = &self.q;
        let [c0, c1] = &mut s.q_cache;
        let [d0, d1] = &mut s.d_q;
        let [dq0, dq1] = &mut s.data_q;
        let (g0, g1) = s.q_grads.split_at_mut(1);
        let [qp_cache1, qp_cache2] = &mut s.q_pi_cache;
        let [d_qp1, d_qp2] = &s.d_q_pi;
        let [d_in1, d_in2] = &mut s.d_q_pi_in;
        let w = od + ad;
        d_in1.resize(b * w, 0.0);
        d_in2.resize(b * w, 0.0);
        let shared = &shared;
        let (r0, r1) = second_core.join(
            parallel,
            || {
                let result = critic_pass(q0, shared, c0, d0, dq0, &mut g0[0]);
                q0.backward_input(qp_cache1, d_qp1, d_in1);
                result
            },
            || {
                let result = critic_pass(q1, shared, c1, d1, dq1, &mut g1[0]);
                q1.backward_input(qp_cache2, d_qp2, d_in2);
                result
            },
        );
        for (i, r) in [r0, r1].into_iter().enumerate() {
            metrics.td_loss[i] = r.td;
            metrics.cql_loss[i] = r.cql;
        }
        metrics.mean_q = r0.mean_q;

        // Policy loss through both critics (their parameters are not trained by it).
        s.d_a_new.resize(b * ad, 0.0);
        s.d_a_new.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..2 {
            for r in 0..b {
                for d in 0..ad {
                    s.d_a_new[r * ad + d] += s.d_q_pi_in[i][r * w + od + d];
                }
            }
        }
        metrics.policy_loss = (policy_loss / b as f64) as f32;
        metrics.mean_log_pi = (logp_sum / b as f64) as f32;
        s.d_pi_out.resize(b * 2 * ad, 0.0);
        let (d_mult, d_off) = if self.step < self.config.bc_warmup_updates {
            // Warm-up, the reference's `bc_steps`: the data action's likelihood
            // with the entropy term kept, L = mean(α·log π(ã|s) − log π(a|s)).
            // Q is left out; the entropy term is what keeps α meaningful (an MSE
            // warm-up once let log π and with it α run away, α → 28 in 6 000
            // kitchen updates, and the first CQL steps then wiped the policy).
            s.d_a_new.iter_mut().for_each(|v| *v = 0.0);
            let (m_ent, b_ent) =
                self.head.backward(pi_out, b, &s.head_cache, &s.d_a_new, &s.d_logp_new, &mut s.d_pi_out);
            s.logp_aux.resize(b, 0.0);
            let (m_data, b_data) =
                self.head.log_prob_of(pi_out, batch.act, b, -1.0 / b as f32, &mut s.logp_aux, &mut s.d_pi_out);
            let data_log_prob = s.logp_aux.iter().map(|&l| f64::from(l)).sum::<f64>() / b as f64;
            metrics.policy_loss = (f64::from(alpha) * logp_sum / b as f64 - data_log_prob) as f32;
            (m_ent + m_data, b_ent + b_data)
        } else {
            let weight = self.config.policy_mse_weight;
            if weight != 0.0 {
                // + w · mean((ã − a)²) over the b · |A| elements, through ã.
                let n = (b * ad) as f32;
                let mut squared = 0.0f64;
                for ((d, &a_new), &a) in s.d_a_new.iter_mut().zip(&s.a_new).zip(batch.act) {
                    let err = a_new - a;
                    squared += f64::from(err * err);
                    *d += 2.0 * weight * err / n;
                }
                metrics.policy_loss += (f64::from(weight) * squared / f64::from(n)) as f32;
            }
            self.head.backward(pi_out, b, &s.head_cache, &s.d_a_new, &s.d_logp_new, &mut s.d_pi_out)
        };
        s.pi_grads.resize_with(1, || self.policy.zero_grads());
        self.policy.backward(batch.obs, &mut s.pi_cache, &s.d_pi_out, &mut s.pi_grads[0], false, None);

        // α: L = −log α · mean(log π + H̄).
        let entropy_gap = metrics.mean_log_pi + target_entropy;
        metrics.alpha_loss = -self.log_alpha * entropy_gap;

        ScalarGrads { head: [d_mult, d_off], log_alpha: -entropy_gap, metrics }
    }

    /// Optimiser steps with `grads`, then the Polyak update of the targets.
    pub fn apply(&mut self, grads: &Gradients) {
        if self.config.bc_only {
            self.policy_opt.step_mlp(&mut self.policy, &grads.policy);
            self.step += 1;
            return;
        }
        step_all(
            &mut self.q_opt,
            &mut self.q,
            [&grads.q[0], &grads.q[1]],
            (&mut self.policy_opt, &mut self.policy, &grads.policy),
        );
        self.finish_step(&ScalarGrads { head: grads.head, log_alpha: grads.log_alpha, metrics: grads.metrics });
    }

    /// The scalar optimiser steps, the Polyak update and the step count.
    fn finish_step(&mut self, small: &ScalarGrads) {
        let mut head = [self.head.log_std_multiplier, self.head.log_std_offset];
        self.head_opt.step([(&mut head[..], &small.head[..])]);
        self.head.log_std_multiplier = head[0];
        self.head.log_std_offset = head[1];
        let mut log_alpha = [self.log_alpha];
        self.alpha_opt.step([(&mut log_alpha[..], &[small.log_alpha][..])]);
        self.log_alpha = log_alpha[0];
        for i in 0..2 {
            self.q_target[i].polyak_from(&self.q[i], self.config.tau);
        }
        self.step += 1;
    }
}

/// The buffers behaviour cloning writes (disjoint from the policy's cache,
/// which holds the outputs it reads).
struct BcBuffers<'a> {
    cache: &'a mut HeadCache,
    action: &'a mut Vec<f32>,
    log_prob: &'a mut Vec<f32>,
    d_action: &'a mut Vec<f32>,
    d_log_prob: &'a mut Vec<f32>,
    d_net_out: &'a mut Vec<f32>,
}

/// `mean((tanh(μ) − a)²)` over rows and action dimensions of `batch`, with
/// its gradient w.r.t. the policy outputs written to `d_net_out` (zero on the
/// log-std half: the deterministic action does not depend on it).
fn bc_gradient(head: &TanhGaussianHead, pi_out: &[f32], batch: &Batch<'_>, buf: BcBuffers<'_>) -> f32 {
    let (b, ad) = (batch.rows, head.act_dim);
    buf.action.resize(b * ad, 0.0);
    buf.log_prob.resize(b, 0.0);
    head.forward(pi_out, &[], b, true, buf.cache, buf.action, buf.log_prob);
    buf.d_action.resize(b * ad, 0.0);
    let n = (b * ad) as f32;
    let mut loss = 0.0f64;
    for i in 0..b * ad {
        let err = buf.action[i] - batch.act[i];
        loss += f64::from(err * err);
        buf.d_action[i] = 2.0 * err / n;
    }
    buf.d_log_prob.clear();
    buf.d_log_prob.resize(b, 0.0);
    buf.d_net_out.resize(b * 2 * ad, 0.0);
    head.backward(pi_out, b, buf.cache, buf.d_action, buf.d_log_prob, buf.d_net_out);
    (loss / f64::from(n)) as f32
}

/// The gradients that are not network buffers, and the metrics.
struct ScalarGrads {
    head: [f32; 2],
    log_alpha: f32,
    metrics: UpdateMetrics,
}

/// Adam steps of both critics and the policy network.
fn step_all(
    opts: &mut [Adam; 2],
    nets: &mut [Mlp; 2],
    grads: [&MlpGrads; 2],
    policy: (&mut Adam, &mut Mlp, &MlpGrads),
) {
    for ((opt, net), grad) in opts.iter_mut().zip(nets.iter_mut()).zip(grads) {
        opt.step_mlp(net, grad);
    }
    policy.0.step_mlp(policy.1, policy.2);
}

/// Gradients of one update.
#[derive(Debug, Clone)]
pub struct Gradients {
    /// Critic gradients (TD + CQL).
    pub q: [MlpGrads; 2],
    /// Policy network gradient.
    pub policy: MlpGrads,
    /// d/d(log-std multiplier, log-std offset).
    pub head: [f32; 2],
    /// d L_α / d log α.
    pub log_alpha: f32,
    /// Losses and statistics.
    pub metrics: UpdateMetrics,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch_decode::OwnedBatch;

    /// A random batch in the learner's decoded form.
    fn random_batch(rows: usize, od: usize, ad: usize, seed: u64) -> OwnedBatch {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let mut v = |n: usize, lo: f32, hi: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(lo..hi)).collect() };
        let mut valid = v(rows, 0.0, 1.0);
        valid.iter_mut().for_each(|x| *x = if *x < 0.8 { 1.0 } else { 0.0 });
        OwnedBatch {
            rows,
            obs_dim: od,
            act_dim: ad,
            obs: v(rows * od, -1.0, 1.0),
            act: v(rows * ad, -0.99, 0.99),
            reward: v(rows, 0.0, 1.0),
            discount: v(rows, 0.9, 0.99),
            next_obs: v(rows * od, -1.0, 1.0),
            next_act: v(rows * ad, -0.99, 0.99),
            next_act_valid: valid,
            dt: vec![0.01; rows],
            shard: vec![0; rows],
        }
    }

    fn small(state: RegulariserState) -> Cql {
        let mut config = CqlConfig::paper(3, 2, vec![8, 8]);
        config.cql_actions = 3;
        config.regulariser_state = state;
        config.seed = 5;
        let mut cql = Cql::new(config);
        // Larger last layers than the 1e-2 init, so every term has a visible
        // gradient; hidden layers keep every ReLU well inside its active side
        // (|Σ w·x| ≤ 0.5 · max|x| < bias), so finite differences never straddle
        // a kink (ReLU masking has its own check in `mlp`).
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        for net in cql.q.iter_mut().chain(std::iter::once(&mut cql.policy)) {
            let last = net.layers.len() - 1;
            for (l, layer) in net.layers.iter_mut().enumerate() {
                let (w, b) = if l == last { (0.6, 0.2) } else { (0.5 / layer.in_dim as f32, 0.0) };
                layer.w.iter_mut().for_each(|x| *x = rng.random_range(-w..w));
                if l == last {
                    layer.b.iter_mut().for_each(|x| *x = rng.random_range(-b..b));
                } else {
                    layer.b.iter_mut().for_each(|x| *x = rng.random_range(1.5..2.5));
                }
            }
        }
        cql.q_target = cql.q.clone();
        cql
    }

    fn critic_loss(m: &UpdateMetrics, i: usize) -> f64 {
        f64::from(m.td_loss[i]) + f64::from(m.cql_loss[i])
    }

    /// Central differences of `loss` under `perturb(cql, +h / −h)`; each
    /// evaluation clones the learner, so every random draw is the same.
    fn fd(
        cql: &Cql,
        batch: &Batch<'_>,
        h: f32,
        perturb: &dyn Fn(&mut Cql, f32),
        loss: &dyn Fn(&UpdateMetrics) -> f64,
    ) -> f64 {
        let mut plus = cql.clone();
        perturb(&mut plus, h);
        let mut minus = cql.clone();
        perturb(&mut minus, -h);
        (loss(&plus.gradients(batch).metrics) - loss(&minus.gradients(batch).metrics)) / (2.0 * f64::from(h))
    }

    fn assert_close(analytic: f32, numeric: f64, what: &str) {
        // The losses are f32 sums of O(10) terms: at h = 1e-2 their rounding
        // moves a central difference by ~1e-4; curvature adds O(h²). Both are
        // far below a wrong factor or a missing term.
        let tol = 1e-2 * numeric.abs() + 3e-4;
        assert!(
            (f64::from(analytic) - numeric).abs() <= tol,
            "{what}: analytic {analytic}, finite difference {numeric}"
        );
    }

    #[test]
    fn every_loss_gradient_matches_finite_differences() {
        // Last: the critic rows in chunks of 4 (TD and data rows 4 at a time,
        // the CQL rows one state's 9 at a time).
        for (state, chunk) in [
            (RegulariserState::Bootstrap, None),
            (RegulariserState::First, None),
            (RegulariserState::Bootstrap, Some(4)),
        ] {
            let batch = random_batch(6, 3, 2, 1);
            let batch = batch.view();
            let mut cql = small(state);
            if let Some(rows) = chunk {
                cql.critic_chunk_rows = rows;
            }
            let grads = cql.clone().gradients(&batch);
            let h = 1e-2;
            for i in 0..2 {
                for (l, p) in [(0usize, 0usize), (0, 7), (1, 3), (1, 30), (2, 2), (2, 5)] {
                    let n = fd(&cql, &batch, h, &|c, d| c.q[i].layers[l].w[p] += d, &|m| critic_loss(m, i));
                    assert_close(grads.q[i].layers[l].w[p], n, &format!("{state:?} q{i} layer {l} w[{p}]"));
                }
                let n = fd(&cql, &batch, h, &|c, d| c.q[i].layers[2].b[0] += d, &|m| critic_loss(m, i));
                assert_close(grads.q[i].layers[2].b[0], n, &format!("{state:?} q{i} last bias"));
            }
            let policy_loss = |m: &UpdateMetrics| f64::from(m.policy_loss);
            for (l, p) in [(0usize, 1usize), (0, 11), (1, 5), (2, 0), (2, 9)] {
                let n = fd(&cql, &batch, h, &|c, d| c.policy.layers[l].w[p] += d, &policy_loss);
                assert_close(grads.policy.layers[l].w[p], n, &format!("{state:?} policy layer {l} w[{p}]"));
            }
            let n = fd(&cql, &batch, h, &|c, d| c.head.log_std_multiplier += d, &policy_loss);
            assert_close(grads.head[0], n, "log-std multiplier");
            let n = fd(&cql, &batch, h, &|c, d| c.head.log_std_offset += d, &policy_loss);
            assert_close(grads.head[1], n, "log-std offset");
            let n = fd(&cql, &batch, h, &|c, d| c.log_alpha += d, &|m| f64::from(m.alpha_loss));
            assert_close(grads.log_alpha, n, "log alpha");
        }
    }

    #[test]
    fn the_mse_term_adds_its_loss_and_its_gradient_to_the_policy() {
        let owned = random_batch(6, 3, 2, 9);
        let batch = owned.view();
        let mut cql = small(RegulariserState::Bootstrap);
        let plain = cql.clone().gradients(&batch);
        cql.config.policy_mse_weight = 0.7;
        let grads = cql.clone().gradients(&batch);
        let policy_loss = |m: &UpdateMetrics| f64::from(m.policy_loss);
        for (l, p) in [(0usize, 1usize), (0, 11), (1, 5), (2, 0), (2, 9)] {
            let n = fd(&cql, &batch, 1e-2, &|c, d| c.policy.layers[l].w[p] += d, &policy_loss);
            assert_close(grads.policy.layers[l].w[p], n, &format!("mse policy layer {l} w[{p}]"));
        }
        for (name, grad, perturb) in [
            (
                "log-std multiplier",
                grads.head[0],
                (|c: &mut Cql, d| c.head.log_std_multiplier += d) as fn(&mut Cql, f32),
            ),
            ("log-std offset", grads.head[1], |c: &mut Cql, d| c.head.log_std_offset += d),
        ] {
            assert_close(grad, fd(&cql, &batch, 1e-2, &perturb, &policy_loss), name);
        }
        // The term itself, by brute force from the sampled actions of the same draw.
        let mut mse = 0.0f64;
        let mut drawn = cql.clone();
        drawn.gradients(&batch);
        assert_eq!(drawn.s.a_new.len(), 12);
        for (a_new, a) in drawn.s.a_new.iter().zip(batch.act) {
            mse += f64::from((a_new - a).powi(2));
        }
        let want = f64::from(plain.metrics.policy_loss) + 0.7 * mse / 12.0;
        assert!((f64::from(grads.metrics.policy_loss) - want).abs() < 1e-5, "{want} {:?}", grads.metrics);
        assert_eq!(grads.q, plain.q, "the critics do not see it");
        assert_ne!(grads.policy, plain.policy);
    }

    #[test]
    fn terminal_rows_do_not_bootstrap_and_targets_trail_by_polyak() {
        let owned = random_batch(4, 3, 2, 2);
        let mut terminal = OwnedBatch { discount: vec![0.0; 4], ..owned };
        terminal.reward = vec![0.25; 4];
        let mut cql = small(RegulariserState::First);
        cql.config.cql_weight = 0.0;
        let before = cql.q_target[0].layers[0].w[0];
        let online_before = cql.q[0].layers[0].w[0];
        let grads = cql.clone().gradients(&terminal.view());
        // With discount 0 the TD target is the reward: the loss is mean((Q − r)²).
        let mut cache = MlpCache::default();
        let mut q_in = Vec::new();
        concat_rows(&mut q_in, 0, &terminal.obs, 3, &terminal.act, 2, 4);
        let q = cql.q[0].forward(&q_in, 4, &mut cache).to_vec();
        let want: f32 = q.iter().map(|v| (v - 0.25).powi(2)).sum::<f32>() / 4.0;
        assert!((grads.metrics.td_loss[0] - want).abs() < 1e-5);
        cql.update(&terminal.view());
        let after = cql.q_target[0].layers[0].w[0];
        let online_after = cql.q[0].layers[0].w[0];
        let expected = before + cql.config.tau * (online_after - before);
        assert!((after - expected).abs() < 1e-7, "target moves by τ towards the updated online network");
        assert_ne!(online_before, online_after);
    }

    #[test]
    fn update_equals_gradients_then_apply() {
        let owned = random_batch(6, 3, 2, 4);
        let mut a = small(RegulariserState::Bootstrap);
        let mut b = a.clone();
        let ma = a.update(&owned.view());
        let grads = b.gradients(&owned.view());
        b.apply(&grads);
        assert_eq!(ma, grads.metrics);
        assert_eq!((&a.q, &a.q_target, &a.policy), (&b.q, &b.q_target, &b.policy));
        assert_eq!((a.head, a.log_alpha, a.step), (b.head, b.log_alpha, b.step));
    }

    /// The second core changes where the work runs, not what it computes:
    /// every draw, loss and weight is bit-identical with it on and off, at
    /// both regulariser states and with and without CQL actions.
    #[test]
    fn one_core_or_two_train_the_same_learner() {
        let owned = random_batch(32, 3, 2, 7);
        for (state, weight) in
            [(RegulariserState::Bootstrap, 5.0), (RegulariserState::First, 5.0), (RegulariserState::Bootstrap, 0.0)]
        {
            let mut two = small(state);
            two.config.cql_weight = weight;
            let mut one = two.clone();
            two.config.parallel_critics = true;
            one.config.parallel_critics = false;
            for step in 0..5 {
                let (m2, m1) = (two.update(&owned.view()), one.update(&owned.view()));
                assert_eq!(m2, m1, "{state:?}, weight {weight}, update {step}: metrics");
            }
            assert_eq!((&two.q, &two.q_target, &two.policy), (&one.q, &one.q_target, &one.policy), "{state:?}");
            assert_eq!((two.head, two.log_alpha, two.step), (one.head, one.log_alpha, one.step), "{state:?}");
            assert!(format!("{:?}", two.second_core).contains("started: true"), "the worker ran");
        }
    }

    /// The critic pass in chunks computes the whole batch's losses and
    /// gradients: ragged chunks (7 rows; one or two states' CQL rows) against
    /// one chunk, at both regulariser states and without CQL actions, equal
    /// up to the order of the f32 sums.
    #[test]
    fn critic_chunks_give_the_whole_batchs_losses_and_gradients() {
        let owned = random_batch(32, 3, 2, 11);
        let close = |a: &[f32], b: &[f32], what: &str| {
            assert_eq!(a.len(), b.len(), "{what}");
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                assert!((x - y).abs() <= 1e-5 * (1.0 + y.abs()), "{what}[{i}]: chunked {x}, whole {y}");
            }
        };
        for (state, weight) in
            [(RegulariserState::Bootstrap, 5.0), (RegulariserState::First, 5.0), (RegulariserState::Bootstrap, 0.0)]
        {
            let mut whole = small(state);
            whole.config.cql_weight = weight;
            whole.critic_chunk_rows = 1 << 20;
            let fresh = whole.clone();
            let want = whole.gradients(&owned.view());
            for rows in [7, 20] {
                let mut chunked = fresh.clone();
                chunked.critic_chunk_rows = rows;
                let got = chunked.gradients(&owned.view());
                let what = format!("{state:?}, weight {weight}, {rows}-row chunks");
                close(&got.metrics.values(), &want.metrics.values(), &format!("{what}: metrics"));
                for (i, (g, w)) in got.q.iter().zip(&want.q).enumerate() {
                    for (l, (gl, wl)) in g.layers.iter().zip(&w.layers).enumerate() {
                        close(&gl.w, &wl.w, &format!("{what}: critic {i} layer {l} w"));
                        close(&gl.b, &wl.b, &format!("{what}: critic {i} layer {l} b"));
                    }
                }
                close(&chunked.last_td_errors(), &whole.last_td_errors(), &format!("{what}: TD errors"));
            }
        }
    }

    #[test]
    fn behaviour_cloning_gradients_match_finite_differences_and_touch_only_the_policy() {
        let batch = random_batch(6, 3, 2, 7);
        let batch = batch.view();
        let mut bc = small(RegulariserState::Bootstrap);
        bc.config.bc_only = true;
        let grads = bc.clone().gradients(&batch);
        let loss = |m: &UpdateMetrics| f64::from(m.policy_loss);
        for (l, p) in [(0usize, 1usize), (1, 5), (2, 0), (2, 3), (2, 9)] {
            let n = fd(&bc, &batch, 1e-2, &|c, d| c.policy.layers[l].w[p] += d, &loss);
            assert_close(grads.policy.layers[l].w[p], n, &format!("bc policy layer {l} w[{p}]"));
        }
        // The loss is the mean squared error of tanh(μ) to the data action, by brute force.
        let mut cache = MlpCache::default();
        let out = bc.policy.forward(batch.obs, 6, &mut cache).to_vec();
        let mut want = 0.0f64;
        for r in 0..6 {
            for d in 0..2 {
                want += f64::from((out[r * 4 + d].tanh() - batch.act[r * 2 + d]).powi(2));
            }
        }
        assert!((f64::from(grads.metrics.policy_loss) - want / 12.0).abs() < 1e-6);
        let (q, q_target, log_alpha, head) = (bc.q.clone(), bc.q_target.clone(), bc.log_alpha, bc.head);
        let first = bc.update(&batch);
        let last = (0..200).map(|_| bc.update(&batch)).last().expect("ran");
        assert!(last.policy_loss < 0.5 * first.policy_loss, "{first:?} → {last:?}");
        assert_eq!((&bc.q, &bc.q_target, bc.log_alpha, bc.head), (&q, &q_target, log_alpha, head));
        assert_eq!(bc.step, 201);
        assert!(bc.last_td_errors().is_empty(), "no critic pass in behaviour cloning");
    }

    #[test]
    fn warm_up_maximises_the_data_likelihood_with_the_entropy_term_then_hands_over_to_sac() {
        let owned = random_batch(6, 3, 2, 8);
        let batch = owned.view();
        let mut cql = small(RegulariserState::Bootstrap);
        cql.config.bc_warmup_updates = 1;
        let warm = cql.clone().gradients(&batch);
        // Its gradients are those of its loss, L = mean(α·log π(ã|s) − log π(a|s)).
        let loss = |m: &UpdateMetrics| f64::from(m.policy_loss);
        // A larger step than the other checks' 1e-2: the data term's log-
        // densities (~±10 per row, in f32) move a difference at h = 1e-2 by
        // ~2 %, at 3e-2 by < 0.5 %, while the curvature error stays below that
        // (measured: −0.0773 at 3e-2, −0.0755 at 1e-2, −0.0738 at 3e-3, against
        // −0.0776 analytic).
        const H: f32 = 3e-2;
        for (l, p) in [(0usize, 1usize), (1, 5), (2, 0), (2, 3), (2, 9)] {
            let n = fd(&cql, &batch, H, &|c, d| c.policy.layers[l].w[p] += d, &loss);
            assert_close(warm.policy.layers[l].w[p], n, &format!("warm-up policy layer {l} w[{p}]"));
        }
        let n = fd(&cql, &batch, H, &|c, d| c.head.log_std_multiplier += d, &loss);
        assert_close(warm.head[0], n, "warm-up log-std multiplier");
        let n = fd(&cql, &batch, H, &|c, d| c.head.log_std_offset += d, &loss);
        assert_close(warm.head[1], n, "warm-up log-std offset");
        // The data term by brute force: the Gaussian density of atanh(a) over 1 − a².
        let mut cache = MlpCache::default();
        let out = cql.policy.forward(batch.obs, 6, &mut cache).to_vec();
        let mut data_log_prob = 0.0f64;
        for r in 0..6 {
            for d in 0..2 {
                let (mean, raw) = (f64::from(out[r * 4 + d]), f64::from(out[r * 4 + 2 + d]));
                let (m, b) = (f64::from(cql.head.log_std_multiplier), f64::from(cql.head.log_std_offset));
                let std = (m * raw + b).clamp(-20.0, 2.0).exp();
                let a = f64::from(batch.act[r * 2 + d]);
                let u = 0.5 * ((1.0 + a) / (1.0 - a)).ln();
                let density = (-0.5 * ((u - mean) / std).powi(2)).exp() / (std * (2.0 * std::f64::consts::PI).sqrt());
                data_log_prob += (density / (1.0 - a * a)).ln();
            }
        }
        let alpha = f64::from(cql.log_alpha.exp());
        let want = alpha * f64::from(warm.metrics.mean_log_pi) - data_log_prob / 6.0;
        assert!((f64::from(warm.metrics.policy_loss) - want).abs() < 1e-4 * want.abs().max(1.0), "{want}");
        let plain = small(RegulariserState::Bootstrap).gradients(&batch);
        assert_eq!(warm.q, plain.q, "the critics train as without warm-up");
        assert_eq!(warm.log_alpha, plain.log_alpha, "α trains on the same entropy as without warm-up");
        cql.update(&batch);
        let after = cql.clone().gradients(&batch);
        let mut sac = cql.clone();
        sac.config.bc_warmup_updates = 0;
        assert_eq!(after.policy, sac.gradients(&batch).policy, "after the warm-up: SAC's loss");
    }

    #[test]
    fn last_td_errors_are_the_rows_of_the_td_loss() {
        let owned = random_batch(6, 3, 2, 9);
        let mut cql = small(RegulariserState::First);
        let grads = cql.gradients(&owned.view());
        let rows = cql.last_td_errors();
        assert_eq!(rows.len(), 6);
        let mean = rows.iter().sum::<f32>() / 6.0;
        assert!((mean - grads.metrics.td_loss[0]).abs() <= 1e-5 * grads.metrics.td_loss[0].max(1.0), "{rows:?}");
        let gaps = cql.policy_gaps(&owned.view());
        assert_eq!(gaps.len(), 6);
        assert!(gaps.iter().all(|g| (0.0..=2.0).contains(g)));
    }

    #[test]
    fn weight_zero_skips_the_regulariser_rows_and_keeps_the_td_gradient() {
        let owned = random_batch(6, 3, 2, 10);
        let mut sac = small(RegulariserState::Bootstrap);
        sac.config.cql_weight = 0.0;
        let mut tiny = sac.clone();
        tiny.config.cql_weight = 1e-30;
        let (fast, full) = (sac.gradients(&owned.view()), tiny.gradients(&owned.view()));
        assert_eq!(fast.metrics.cql_loss, [0.0; 2]);
        assert_eq!(fast.metrics.td_loss, full.metrics.td_loss, "the same target draws");
        for (a, b) in fast.q[0].layers.iter().zip(&full.q[0].layers) {
            for (x, y) in a.w.iter().zip(&b.w) {
                assert!((x - y).abs() <= 1e-6 * y.abs().max(1.0), "{x} vs {y}");
            }
        }
        assert_eq!(fast.policy, full.policy, "the policy loss does not see the regulariser");
    }

    #[test]
    fn a_fixed_batch_is_fit() {
        // Sanity of the whole step on one batch: without the regulariser the TD
        // loss falls; with it, the regulariser (OOD values above data values) falls.
        let owned = random_batch(32, 3, 2, 3);
        let mut config = CqlConfig::paper(3, 2, vec![32, 32]);
        config.q_lr = 3e-3;
        config.cql_weight = 0.0;
        let mut plain = Cql::new(config.clone());
        let first = plain.update(&owned.view());
        let last = (0..300).map(|_| plain.update(&owned.view())).last().expect("ran");
        assert!(last.td_loss[0] < 0.5 * first.td_loss[0], "{first:?} → {last:?}");
        assert!(last.alpha < 1.0, "α moves");

        config.cql_weight = 5.0;
        let mut cql = Cql::new(config);
        let first = cql.update(&owned.view());
        let last = (0..300).map(|_| cql.update(&owned.view())).last().expect("ran");
        assert!(last.cql_loss[0] < 0.5 * first.cql_loss[0], "{first:?} → {last:?}");
    }
}
