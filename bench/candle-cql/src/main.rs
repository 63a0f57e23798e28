//! One full CQL(H) update in candle (CPU), the same algorithm and shapes as
//! `learner/src/cql.rs` (the regulariser at the bootstrap state, the learner's
//! default), timed at hidden 256-256 and 64-64 for the learner library
//! comparison in `docs/BENCHMARKS.md`.
//!
//! Per update, with batch B = 256, obs 4 (3 pendulum obs + δt feature), act 1,
//! k = 10 actions per CQL set:
//! - π(s) reparameterised (gradient to the policy); π(s′) without gradient.
//! - Target `y = r + discount · min(Q̄₁, Q̄₂)(s′, a′)`, a′ ~ π(s′), no entropy backup.
//! - Critic rows `[0, B)` (s, a) for TD; `[B, 2B)` (s′, a′_data) for the data term;
//!   then 3k rows per state at s′: k uniform, k π(s′), k π(s′) (two independent
//!   draws, as the learner does at the bootstrap state): 32 · B = 8192 rows, one
//!   matmul per layer per critic (`--critics separate`), one batched matmul per
//!   layer for both (`--critics ensemble`), or each critic on its own OS thread
//!   (`--critics threads`, the learner's scheme).
//! - CQL: `5 · mean(valid · (logsumexp(Q − log q) − Q(s′, a′_data)))` with the
//!   importance weights `log 0.5^|A|` and the detached `log π`.
//! - Policy `mean(α · log π − min(Q₁, Q₂)(s, π(s)))` through detached critic
//!   weights; α loss `−log α · mean(log π + H̄)`, H̄ = −1.
//! - One backward over the sum of all losses (their parameter sets are
//!   disjoint; with `threads`, one per critic and one for policy + α), then
//!   Adam (lr 3e-4) on both critics, policy (+ the learned log-std scale and
//!   offset) and log α, then Polyak (τ = 5e-3).
//! - A fresh batch per update: host `Vec<f32>` columns (a pool of 8 random
//!   batches) and the update's noise drawn on the host, uploaded with
//!   `Tensor::from_slice` / `from_vec`; the losses are read back every update.
//!
//! Usage (threads: `RAYON_NUM_THREADS`, read by candle for its matmuls and by
//! rayon for its global pool; unset = candle's default, the physical cores):
//! `cargo run --release -- --hidden 256 --warmup 5 --iters 20 --repeats 3 --critics separate`
//! `cargo run --release -- --check 200 --hidden 64`

use candle_core::backprop::GradStore;
use candle_core::{D, Device, Result, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use cql_bench_harness::{
    ACT, BATCH, CQL_WEIGHT, HALF_LN_2PI, HostBatch, K, Metrics, OBS, TARGET_ENTROPY, TAU, init_weights, parse_args, run,
};
use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::StandardNormal;

/// How the two critics are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Layout {
    /// Two MLPs, each one matmul per layer over all 8192 rows.
    Separate,
    /// Both critics stacked: weights `[2, in, out]`, one batched matmul per layer.
    Ensemble,
    /// Two MLPs as in `Separate`, each critic's forward, loss and backward on its
    /// own OS thread (the learner's scheme; meant for `RAYON_NUM_THREADS=1`).
    Threads,
}

/// Weights and biases of an MLP (or of a stack of MLPs) as tensors: either the
/// tensors of `Var`s (online, tracked) or plain tensors (targets, detached views).
#[derive(Clone)]
struct Net {
    w: Vec<Tensor>,
    b: Vec<Tensor>,
}

impl Net {
    fn detached(&self) -> Net {
        Net { w: self.w.iter().map(Tensor::detach).collect(), b: self.b.iter().map(Tensor::detach).collect() }
    }

    /// `x [rows, in]` (or `[2, rows, in]`) → last layer's output; ReLU between layers.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let last = self.w.len() - 1;
        let mut h = x.clone();
        for (l, (w, b)) in self.w.iter().zip(&self.b).enumerate() {
            let z = if h.rank() == w.rank() { h.matmul(w)? } else { h.broadcast_matmul(w)? };
            h = z.broadcast_add(b)?;
            if l < last {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// `(1 − τ) · self + τ · online`.
    fn polyak(&self, online: &Net) -> Result<Net> {
        let mix =
            |t: &Tensor, o: &Tensor| -> Result<Tensor> { t.affine(1.0 - TAU, 0.0)? + o.detach().affine(TAU, 0.0)? };
        Ok(Net {
            w: self.w.iter().zip(&online.w).map(|(t, o)| mix(t, o)).collect::<Result<_>>()?,
            b: self.b.iter().zip(&online.b).map(|(t, o)| mix(t, o)).collect::<Result<_>>()?,
        })
    }
}

/// Host-side initial parameters as the reference does: hidden layers LeCun
/// normal, last layer variance scaling (uniform, scale 1e-2), zero biases.
/// `stack` > 1 prepends a leading dimension (independent draws per member).
fn init_vars(widths: &[usize], stack: usize, rng: &mut StdRng, dev: &Device) -> Result<(Vec<Var>, Net)> {
    let mut vars = Vec::new();
    let (mut w, mut b) = (Vec::new(), Vec::new());
    for l in 0..widths.len() - 1 {
        let (fi, fo) = (widths[l], widths[l + 1]);
        let last = l == widths.len() - 2;
        let data = init_weights(fi, stack * fi * fo, last, rng);
        let (wv, bv) = if stack == 1 {
            (Var::from_vec(data, (fi, fo), dev)?, Var::zeros(fo, candle_core::DType::F32, dev)?)
        } else {
            (Var::from_vec(data, (stack, fi, fo), dev)?, Var::zeros((stack, 1, fo), candle_core::DType::F32, dev)?)
        };
        w.push(wv.as_tensor().clone());
        b.push(bv.as_tensor().clone());
        vars.push(wv);
        vars.push(bv);
    }
    Ok((vars, Net { w, b }))
}

/// Both critics, in either layout.
#[derive(Clone)]
enum Critics {
    Separate([Net; 2]),
    Ensemble(Net),
}

impl Critics {
    /// `x [rows, obs + act]` → `[2, rows]`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        match self {
            Critics::Separate([a, b]) => {
                let rows = x.dim(0)?;
                Tensor::cat(&[a.forward(x)?.reshape((1, rows))?, b.forward(x)?.reshape((1, rows))?], 0)
            }
            Critics::Ensemble(n) => n.forward(x)?.squeeze(2),
        }
    }

    fn detached(&self) -> Critics {
        match self {
            Critics::Separate([a, b]) => Critics::Separate([a.detached(), b.detached()]),
            Critics::Ensemble(n) => Critics::Ensemble(n.detached()),
        }
    }

    fn polyak(&self, online: &Critics) -> Result<Critics> {
        Ok(match (self, online) {
            (Critics::Separate([t0, t1]), Critics::Separate([o0, o1])) => {
                Critics::Separate([t0.polyak(o0)?, t1.polyak(o1)?])
            }
            (Critics::Ensemble(t), Critics::Ensemble(o)) => Critics::Ensemble(t.polyak(o)?),
            _ => unreachable!("same layout"),
        })
    }
}

/// What the critic losses read besides the critics' outputs.
struct CriticLosses<'a> {
    /// `[1, B]` TD target.
    y: &'a Tensor,
    /// `[1, B, 3k]` log-densities of the CQL actions.
    logp_cat: &'a Tensor,
    /// `[1, B]` 1 where the data action at s′ exists.
    valid: &'a Tensor,
    valid_count: f64,
}

impl CriticLosses<'_> {
    /// `qv [c, 32·B]` (c critics) → per-critic `(TD [c], weighted CQL [c])`.
    fn of(&self, qv: &Tensor) -> Result<(Tensor, Tensor)> {
        let (c, b) = (qv.dim(0)?, BATCH);
        let td = qv.narrow(1, 0, b)?.broadcast_sub(self.y)?.sqr()?.mean(1)?;
        let q_data = qv.narrow(1, b, b)?;
        let lse = qv
            .narrow(1, 2 * b, 3 * K * b)?
            .reshape((c, b, 3 * K))?
            .broadcast_sub(self.logp_cat)?
            .log_sum_exp(D::Minus1)?;
        let cql = ((lse - q_data)?.broadcast_mul(self.valid)?.sum(1)? * (CQL_WEIGHT / self.valid_count))?;
        Ok((td, cql))
    }
}

struct Cql {
    dev: Device,
    q: Critics,
    q_target: Critics,
    policy: Net,
    log_std_mult: Var,
    log_std_off: Var,
    log_alpha: Var,
    /// One optimiser per critic (`Separate`, `Threads`) or one for the stack.
    q_opt: Vec<AdamW>,
    layout: Layout,
    pi_opt: AdamW,
    alpha_opt: AdamW,
    rng: StdRng,
}

fn adam(vars: Vec<Var>, lr: f64) -> Result<AdamW> {
    AdamW::new(vars, ParamsAdamW { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 })
}

/// Reparameterised tanh-Gaussian sample: `net_out [rows, 2A]`, `eps [rows, A]`
/// → `(action [rows, A], log π [rows])`, the stable `ln(1 − tanh²)` of the learner.
fn sample(net_out: &Tensor, eps: &Tensor, mult: &Tensor, off: &Tensor) -> Result<(Tensor, Tensor)> {
    let mean = net_out.narrow(1, 0, ACT)?;
    let raw = net_out.narrow(1, ACT, ACT)?;
    let log_std = raw.broadcast_mul(mult)?.broadcast_add(off)?.clamp(-20f32, 2f32)?;
    let u = (mean + log_std.exp()?.mul(eps)?)?;
    let action = u.tanh()?;
    let gauss = ((eps.sqr()?.affine(-0.5, -HALF_LN_2PI))? - &log_std)?;
    let abs_u = u.abs()?;
    // ln(1 − tanh(u)²) = 2 · (ln 2 − |u| − softplus(−2|u|))
    let softplus = (abs_u.affine(-2.0, 0.0)?.exp()? + 1.0)?.log()?;
    let log_jac = (abs_u + softplus)?.affine(-2.0, 2.0 * std::f64::consts::LN_2)?;
    let log_prob = (gauss - log_jac)?.sum(1)?;
    Ok((action, log_prob))
}

impl Cql {
    fn new(hidden: usize, layout: Layout, lr: f64, seed: u64, dev: &Device) -> Result<Self> {
        let mut rng = StdRng::seed_from_u64(seed);
        let q_widths = [OBS + ACT, hidden, hidden, 1];
        let (q_vars, q) = match layout {
            Layout::Separate | Layout::Threads => {
                let (v0, n0) = init_vars(&q_widths, 1, &mut rng, dev)?;
                let (v1, n1) = init_vars(&q_widths, 1, &mut rng, dev)?;
                (vec![v0, v1], Critics::Separate([n0, n1]))
            }
            Layout::Ensemble => {
                let (v, n) = init_vars(&q_widths, 2, &mut rng, dev)?;
                (vec![v], Critics::Ensemble(n))
            }
        };
        // Targets start as copies (own storage, no gradient).
        let q_target = q.detached().deep_copy()?;
        let (mut pi_vars, policy) = init_vars(&[OBS, hidden, hidden, 2 * ACT], 1, &mut rng, dev)?;
        let log_std_mult = Var::from_vec(vec![1f32], 1, dev)?;
        let log_std_off = Var::from_vec(vec![-1f32], 1, dev)?;
        let log_alpha = Var::from_vec(vec![0f32], 1, dev)?;
        pi_vars.push(log_std_mult.clone());
        pi_vars.push(log_std_off.clone());
        Ok(Cql {
            dev: dev.clone(),
            q_opt: q_vars.into_iter().map(|v| adam(v, lr)).collect::<Result<_>>()?,
            layout,
            pi_opt: adam(pi_vars, lr)?,
            alpha_opt: adam(vec![log_alpha.clone()], lr)?,
            q,
            q_target,
            policy,
            log_std_mult,
            log_std_off,
            log_alpha,
            rng: StdRng::seed_from_u64(seed ^ 0x5eed),
        })
    }

    fn normal(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.rng.sample(StandardNormal)).collect()
    }

    fn update(&mut self, batch: &HostBatch) -> Result<Metrics> {
        let (b, dev) = (BATCH, &self.dev.clone());
        // Upload the batch and this update's random draws (host RNG, as the learner).
        let obs = Tensor::from_slice(&batch.obs, (b, OBS), dev)?;
        let act = Tensor::from_slice(&batch.act, (b, ACT), dev)?;
        let reward = Tensor::from_slice(&batch.reward, b, dev)?;
        let discount = Tensor::from_slice(&batch.discount, b, dev)?;
        let next_obs = Tensor::from_slice(&batch.next_obs, (b, OBS), dev)?;
        let next_act = Tensor::from_slice(&batch.next_act, (b, ACT), dev)?;
        let valid = Tensor::from_slice(&batch.next_act_valid, (1, b), dev)?;
        let eps_pi = Tensor::from_vec(self.normal(b * ACT), (b, ACT), dev)?;
        let eps_target = Tensor::from_vec(self.normal(b * ACT), (b, ACT), dev)?;
        let eps_c1 = Tensor::from_vec(self.normal(b * K * ACT), (b * K, ACT), dev)?;
        let eps_c2 = Tensor::from_vec(self.normal(b * K * ACT), (b * K, ACT), dev)?;
        let uniform: Vec<f32> = (0..b * K * ACT).map(|_| self.rng.random_range(-1f32..1.0)).collect();
        let a_rand = Tensor::from_vec(uniform, (b, K, ACT), dev)?;

        let (mult, off) = (self.log_std_mult.as_tensor(), self.log_std_off.as_tensor());
        let alpha = self.log_alpha.as_tensor().exp()?.detach();

        // π(s) with gradient; π(s′) without.
        let pi_out = self.policy.forward(&obs)?;
        let (a_new, logp_new) = sample(&pi_out, &eps_pi, mult, off)?;
        let pi_next = self.policy.forward(&next_obs)?.detach();
        let (mult_d, off_d) = (mult.detach(), off.detach());

        // TD target.
        let (a_next, _) = sample(&pi_next, &eps_target, &mult_d, &off_d)?;
        let t_in = Tensor::cat(&[&next_obs, &a_next], 1)?;
        let y = (reward + (discount * self.q_target.forward(&t_in)?.min(0)?)?)?.reshape((1, b))?;

        // CQL actions at s′: k uniform, then two independent sets of k from π(s′).
        let rep = pi_next.unsqueeze(1)?.broadcast_as((b, K, 2 * ACT))?.reshape((b * K, 2 * ACT))?;
        let (a1, lp1) = sample(&rep, &eps_c1, &mult_d, &off_d)?;
        let (a2, lp2) = sample(&rep, &eps_c2, &mult_d, &off_d)?;
        let acts = Tensor::cat(&[a_rand, a1.reshape((b, K, ACT))?, a2.reshape((b, K, ACT))?], 1)?;
        let s_rep = next_obs.unsqueeze(1)?.broadcast_as((b, 3 * K, OBS))?;
        let cql_in = Tensor::cat(&[&s_rep, &acts], 2)?.reshape((b * 3 * K, OBS + ACT))?;
        let q_in =
            Tensor::cat(&[&Tensor::cat(&[&obs, &act], 1)?, &Tensor::cat(&[&next_obs, &next_act], 1)?, &cql_in], 0)?;
        let random_logp = Tensor::full((ACT as f32) * 0.5f32.ln(), (b, K), dev)?;
        let logp_cat = Tensor::cat(&[random_logp, lp1.reshape((b, K))?, lp2.reshape((b, K))?], 1)?.unsqueeze(0)?;

        let valid_count = f64::from(batch.next_act_valid.iter().sum::<f32>().max(1.0));
        let losses = CriticLosses { y: &y, logp_cat: &logp_cat, valid: &valid, valid_count };

        // Policy through detached critics; α.
        let qp_in = Tensor::cat(&[&obs, &a_new], 1)?;
        let min_q = self.q.detached().forward(&qp_in)?.min(0)?;
        let policy_loss = (logp_new.broadcast_mul(&alpha)? - min_q)?.mean_all()?;
        let entropy_gap = (logp_new.detach().mean_all()? + TARGET_ENTROPY)?;
        let alpha_loss = (self.log_alpha.as_tensor().sum_all()? * entropy_gap)?.neg()?;
        let actor_loss = (&policy_loss + &alpha_loss)?;

        let (td, cql, grads) = match (&self.q, self.layout) {
            (Critics::Separate([q0, q1]), Layout::Threads) => {
                // Each critic's loss and backward on its own thread; the policy's
                // and α's backward on this one.
                let one = |q: &Net| -> Result<(Tensor, Tensor, GradStore)> {
                    let (td, cql) = losses.of(&q.forward(&q_in)?.reshape((1, q_in.dim(0)?))?)?;
                    let grads = (&td + &cql)?.sum_all()?.backward()?;
                    Ok((td, cql, grads))
                };
                let (r0, r1) = std::thread::scope(|scope| {
                    let second = scope.spawn(|| one(q1));
                    let first = one(q0);
                    (first, second.join().expect("critic thread panicked"))
                });
                let ((td0, cql0, g0), (td1, cql1, g1)) = (r0?, r1?);
                self.q_opt[0].step(&g0)?;
                self.q_opt[1].step(&g1)?;
                (Tensor::cat(&[td0, td1], 0)?, Tensor::cat(&[cql0, cql1], 0)?, actor_loss.backward()?)
            }
            _ => {
                // Both critics over all 32·B rows: [2, rows]; one backward over the
                // sum of every loss (their parameter sets are disjoint).
                let (td, cql) = losses.of(&self.q.forward(&q_in)?)?;
                let total = ((&td + &cql)?.sum_all()? + &actor_loss)?;
                let grads = total.backward()?;
                for opt in &mut self.q_opt {
                    opt.step(&grads)?;
                }
                (td, cql, grads)
            }
        };
        self.pi_opt.step(&grads)?;
        self.alpha_opt.step(&grads)?;
        self.q_target = self.q_target.polyak(&self.q)?;

        let td = td.to_vec1::<f32>()?;
        let cql = cql.to_vec1::<f32>()?;
        Ok(Metrics {
            td: [td[0], td[1]],
            cql: [cql[0], cql[1]],
            policy: policy_loss.to_vec0()?,
            alpha: alpha.squeeze(0)?.to_vec0()?,
        })
    }
}

impl Critics {
    /// A copy with its own storage (the initial targets).
    fn deep_copy(&self) -> Result<Critics> {
        let copy = |n: &Net| -> Result<Net> {
            Ok(Net {
                w: n.w.iter().map(Tensor::copy).collect::<Result<_>>()?,
                b: n.b.iter().map(Tensor::copy).collect::<Result<_>>()?,
            })
        };
        Ok(match self {
            Critics::Separate([a, b]) => Critics::Separate([copy(a)?, copy(b)?]),
            Critics::Ensemble(n) => Critics::Ensemble(copy(n)?),
        })
    }
}

fn main() -> Result<()> {
    let mut layout = Layout::Separate;
    let args = parse_args("candle-cql-bench", "[--critics separate|ensemble|threads] ", |flag, value| match flag {
        "--critics" => {
            layout = match value().as_str() {
                "separate" => Layout::Separate,
                "ensemble" => Layout::Ensemble,
                "threads" => Layout::Threads,
                other => panic!("--critics separate|ensemble|threads, not {other}"),
            };
            true
        }
        _ => false,
    });
    let dev = Device::Cpu;
    let threads = candle_core::utils::get_num_threads();
    let env = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into());
    let layout_name = match layout {
        Layout::Separate => "separate",
        Layout::Ensemble => "ensemble",
        Layout::Threads => "threads",
    };
    let config = format!(
        "candle 0.11.1 cpu, hidden {h}-{h}, critics {layout_name}, lr {lr}, threads {threads} (RAYON_NUM_THREADS={env})",
        h = args.hidden,
        lr = args.lr
    );
    let mut cql = Cql::new(args.hidden, layout, args.lr, 0, &dev)?;
    run(&args, &config, |batch| cql.update(batch))
}
