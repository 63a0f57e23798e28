//! One full CQL(H) update in burn 0.22 (Flex CPU backend + autodiff), the same
//! algorithm and shapes as `learner/src/cql.rs` and `bench/candle-cql` (its
//! `separate` layout): batch 256, obs 4, act 1, 32 · 256 critic rows per update
//! in one matmul per layer per critic, policy loss through detached critic
//! weights, one backward over the sum of all losses, Adam (lr 3e-4, ε 1e-8) on
//! both critics, policy (+ log-std scale and offset) and log α, then Polyak
//! targets (τ 5e-3). Threads: burn-flex runs its matmuls (`gemm`) and many
//! element-wise ops on rayon's global pool, sized by `RAYON_NUM_THREADS`.
//!
//! `cargo run --release -- --hidden 256 --warmup 5 --iters 20 --repeats 3`
//! `cargo run --release -- --check 200 --hidden 64`

use std::convert::Infallible;

use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::module::linear;
use burn::tensor::{Device, Tensor, TensorData};
use cql_bench_harness::in_f32::{CQL_WEIGHT, HALF_LN_2PI, TARGET_ENTROPY, TAU};
use cql_bench_harness::{ACT, BATCH, HostBatch, K, Metrics, OBS, init_weights, parse_args, run};
use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::StandardNormal;

/// An MLP with `[in, out]` weights, ReLU between layers.
#[derive(Module, Debug)]
struct Mlp {
    w: Vec<Param<Tensor<2>>>,
    b: Vec<Param<Tensor<1>>>,
}

impl Mlp {
    /// LeCun-normal hidden layers, variance-scaling (1e-2) last layer, zero biases.
    fn new(widths: &[usize], rng: &mut StdRng, dev: &Device) -> Self {
        let (mut w, mut b) = (Vec::new(), Vec::new());
        for l in 0..widths.len() - 1 {
            let (fi, fo) = (widths[l], widths[l + 1]);
            let last = l == widths.len() - 2;
            let data = init_weights(fi, fi * fo, last, rng);
            w.push(Param::from_data(TensorData::new(data, [fi, fo]), dev));
            b.push(Param::from_data(TensorData::new(vec![0f32; fo], [fo]), dev));
        }
        Mlp { w, b }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.w.len() - 1;
        let mut h = x;
        for l in 0..=last {
            h = linear(h, self.w[l].val(), Some(self.b[l].val()));
            if l < last {
                h = relu(h);
            }
        }
        h
    }

    /// The same function with the weights cut from the graph (gradients reach `x` only).
    fn forward_detached(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.w.len() - 1;
        let mut h = x;
        for l in 0..=last {
            h = linear(h, self.w[l].val().detach(), Some(self.b[l].val().detach()));
            if l < last {
                h = relu(h);
            }
        }
        h
    }
}

/// A target critic: plain tensors without autodiff.
struct Target {
    w: Vec<Tensor<2>>,
    b: Vec<Tensor<1>>,
}

impl Target {
    fn of(online: &Mlp) -> Self {
        Target {
            w: online.w.iter().map(|p| p.val().inner()).collect(),
            b: online.b.iter().map(|p| p.val().inner()).collect(),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.w.len() - 1;
        let mut h = x;
        for l in 0..=last {
            h = linear(h, self.w[l].clone(), Some(self.b[l].clone()));
            if l < last {
                h = relu(h);
            }
        }
        h
    }

    fn polyak(self, online: &Mlp) -> Self {
        let w =
            self.w.into_iter().zip(&online.w).map(|(t, o)| t.mul_scalar(1.0 - TAU) + o.val().inner().mul_scalar(TAU));
        let b =
            self.b.into_iter().zip(&online.b).map(|(t, o)| t.mul_scalar(1.0 - TAU) + o.val().inner().mul_scalar(TAU));
        Target { w: w.collect(), b: b.collect() }
    }
}

#[derive(Module, Debug)]
struct Policy {
    net: Mlp,
    log_std_mult: Param<Tensor<1>>,
    log_std_off: Param<Tensor<1>>,
}

#[derive(Module, Debug)]
struct Alpha {
    log_alpha: Param<Tensor<1>>,
}

/// Reparameterised tanh-Gaussian sample: `net_out [rows, 2A]`, `eps [rows, A]`
/// → `(action [rows, A], log π [rows])`, the stable `ln(1 − tanh²)` of the learner.
fn sample(net_out: Tensor<2>, eps: Tensor<2>, mult: Tensor<1>, off: Tensor<1>) -> (Tensor<2>, Tensor<1>) {
    let mean = net_out.clone().narrow(1, 0, ACT);
    let raw = net_out.narrow(1, ACT, ACT);
    let log_std = (raw * mult.unsqueeze::<2>() + off.unsqueeze::<2>()).clamp(-20.0, 2.0);
    let u = mean + log_std.clone().exp() * eps.clone();
    let action = u.clone().tanh();
    let gauss = eps.square().mul_scalar(-0.5).add_scalar(-HALF_LN_2PI) - log_std;
    let abs_u = u.abs();
    // ln(1 − tanh(u)²) = 2 · (ln 2 − |u| − softplus(−2|u|))
    let softplus = abs_u.clone().mul_scalar(-2.0).exp().add_scalar(1.0).log();
    let log_jac = (abs_u + softplus).mul_scalar(-2.0).add_scalar(2.0 * std::f32::consts::LN_2);
    let log_prob = (gauss - log_jac).sum_dim(1).squeeze_dim::<1>(1);
    (action, log_prob)
}

struct Cql {
    dev: Device,
    q: [Mlp; 2],
    q_target: [Target; 2],
    policy: Policy,
    alpha: Alpha,
    q_opt: [ModuleOptimizer; 2],
    pi_opt: ModuleOptimizer,
    alpha_opt: ModuleOptimizer,
    lr: f64,
    rng: StdRng,
}

fn t2(v: &[f32], shape: [usize; 2], dev: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), shape), dev)
}

fn t1(v: &[f32], dev: &Device) -> Tensor<1> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), dev)
}

impl Cql {
    fn new(hidden: usize, lr: f64, seed: u64, dev: &Device) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let qw = [OBS + ACT, hidden, hidden, 1];
        let q = [Mlp::new(&qw, &mut rng, dev), Mlp::new(&qw, &mut rng, dev)];
        let q_target = [Target::of(&q[0]), Target::of(&q[1])];
        let policy = Policy {
            net: Mlp::new(&[OBS, hidden, hidden, 2 * ACT], &mut rng, dev),
            log_std_mult: Param::from_data(TensorData::new(vec![1f32], [1]), dev),
            log_std_off: Param::from_data(TensorData::new(vec![-1f32], [1]), dev),
        };
        let alpha = Alpha { log_alpha: Param::from_data(TensorData::new(vec![0f32], [1]), dev) };
        let adam = || AdamConfig::new().with_epsilon(1e-8).init();
        Cql {
            dev: dev.clone(),
            q,
            q_target,
            policy,
            alpha,
            q_opt: [adam(), adam()],
            pi_opt: adam(),
            alpha_opt: adam(),
            lr,
            rng: StdRng::seed_from_u64(seed ^ 0x5eed),
        }
    }

    fn normal(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.rng.sample(StandardNormal)).collect()
    }

    fn update(mut self, batch: &HostBatch) -> (Self, Metrics) {
        let (b, dev) = (BATCH, self.dev.clone());
        let obs = t2(&batch.obs, [b, OBS], &dev);
        let act = t2(&batch.act, [b, ACT], &dev);
        let reward = t1(&batch.reward, &dev);
        let discount = t1(&batch.discount, &dev);
        let next_obs = t2(&batch.next_obs, [b, OBS], &dev);
        let next_act = t2(&batch.next_act, [b, ACT], &dev);
        let valid = t1(&batch.next_act_valid, &dev);
        let eps_pi = t2(&self.normal(b * ACT), [b, ACT], &dev);
        let eps_target = t2(&self.normal(b * ACT), [b, ACT], &dev);
        let eps_c1 = t2(&self.normal(b * K * ACT), [b * K, ACT], &dev);
        let eps_c2 = t2(&self.normal(b * K * ACT), [b * K, ACT], &dev);
        let uniform: Vec<f32> = (0..b * K * ACT).map(|_| self.rng.random_range(-1f32..1.0)).collect();
        let a_rand: Tensor<3> = Tensor::from_data(TensorData::new(uniform, [b, K, ACT]), &dev);

        let alpha = self.alpha.log_alpha.val().detach().exp();
        let (mult, off) = (self.policy.log_std_mult.val(), self.policy.log_std_off.val());
        let (mult_d, off_d) = (mult.clone().detach(), off.clone().detach());

        // π(s) with gradient; π(s′) without.
        let pi_out = self.policy.net.forward(obs.clone());
        let (a_new, logp_new) = sample(pi_out, eps_pi, mult, off);
        let pi_next = self.policy.net.forward_detached(next_obs.clone());

        // TD target through the (autodiff-free) targets.
        let (a_next, _) = sample(pi_next.clone(), eps_target, mult_d.clone(), off_d.clone());
        let t_in = Tensor::cat(vec![next_obs.clone(), a_next], 1).inner();
        let q_bar = self.q_target[0].forward(t_in.clone()).min_pair(self.q_target[1].forward(t_in));
        let y = (reward.inner() + discount.inner() * q_bar.squeeze_dim::<1>(1)).autodiff();

        // CQL actions at s′: k uniform, then two independent sets of k from π(s′).
        let rep = pi_next.unsqueeze_dim::<3>(1).expand([b, K, 2 * ACT]).reshape([b * K, 2 * ACT]);
        let (a1, lp1) = sample(rep.clone(), eps_c1, mult_d.clone(), off_d.clone());
        let (a2, lp2) = sample(rep, eps_c2, mult_d, off_d);
        let acts = Tensor::cat(vec![a_rand, a1.reshape([b, K, ACT]), a2.reshape([b, K, ACT])], 1);
        let s_rep = next_obs.clone().unsqueeze_dim::<3>(1).expand([b, 3 * K, OBS]);
        let cql_in: Tensor<2> = Tensor::cat(vec![s_rep, acts], 2).reshape([b * 3 * K, OBS + ACT]);
        let q_in = Tensor::cat(
            vec![Tensor::cat(vec![obs.clone(), act], 1), Tensor::cat(vec![next_obs, next_act], 1), cql_in],
            0,
        )
        .detach();
        let random_logp: Tensor<2> = Tensor::full([b, K], (ACT as f32) * 0.5f32.ln(), &dev);
        let logp_cat = Tensor::cat(vec![random_logp, lp1.reshape([b, K]), lp2.reshape([b, K])], 1);
        let valid_count = batch.next_act_valid.iter().sum::<f32>().max(1.0);

        let rows = q_in.dims()[0];
        let mut td = Vec::new();
        let mut cql = Vec::new();
        for q in &self.q {
            let qv: Tensor<1> = q.forward(q_in.clone()).reshape([rows]);
            td.push((qv.clone().narrow(0, 0, b) - y.clone()).square().mean());
            let q_data = qv.clone().narrow(0, b, b);
            let x = qv.narrow(0, 2 * b, 3 * K * b).reshape([b, 3 * K]) - logp_cat.clone();
            let m = x.clone().max_dim(1).detach();
            let lse = ((x - m.clone()).exp().sum_dim(1).log() + m).squeeze_dim::<1>(1);
            cql.push(((lse - q_data) * valid.clone()).sum().mul_scalar(CQL_WEIGHT / valid_count));
        }

        // Policy through detached critics; α.
        let qp_in = Tensor::cat(vec![obs, a_new], 1);
        let min_q = self.q[0].forward_detached(qp_in.clone()).min_pair(self.q[1].forward_detached(qp_in));
        let policy_loss = (logp_new.clone() * alpha.clone() - min_q.squeeze_dim::<1>(1)).mean();
        let entropy_gap = logp_new.detach().mean().add_scalar(TARGET_ENTROPY);
        let alpha_loss = (self.alpha.log_alpha.val() * entropy_gap).neg();

        let total = td[0].clone() + cql[0].clone() + td[1].clone() + cql[1].clone() + policy_loss.clone() + alpha_loss;
        let mut grads = total.backward();
        let g_q0 = GradientsParams::from_module(&mut grads, &self.q[0]);
        let g_q1 = GradientsParams::from_module(&mut grads, &self.q[1]);
        let g_pi = GradientsParams::from_module(&mut grads, &self.policy);
        let g_alpha = GradientsParams::from_module(&mut grads, &self.alpha);
        let [q0, q1] = self.q;
        let q0 = self.q_opt[0].step(self.lr, q0, g_q0);
        let q1 = self.q_opt[1].step(self.lr, q1, g_q1);
        self.policy = self.pi_opt.step(self.lr, self.policy, g_pi);
        self.alpha = self.alpha_opt.step(self.lr, self.alpha, g_alpha);
        let [t0, t1] = self.q_target;
        self.q_target = [t0.polyak(&q0), t1.polyak(&q1)];
        self.q = [q0, q1];

        let s = |t: Tensor<1>| t.into_scalar::<f32>();
        let [td0, td1]: [Tensor<1>; 2] = td.try_into().expect("two critics");
        let [c0, c1]: [Tensor<1>; 2] = cql.try_into().expect("two critics");
        let metrics = Metrics { td: [s(td0), s(td1)], cql: [s(c0), s(c1)], policy: s(policy_loss), alpha: s(alpha) };
        (self, metrics)
    }
}

fn main() {
    let args = parse_args("burn-cql-bench", "", |_, _| false);
    let dev = Device::flex().autodiff();
    let threads = rayon::current_num_threads();
    let env = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into());
    let config = format!(
        "burn 0.22.1 flex, hidden {h}-{h}, lr {lr}, rayon threads {threads} (RAYON_NUM_THREADS={env})",
        h = args.hidden,
        lr = args.lr
    );
    // `update` takes the modules by value (burn's optimisers do); hand them back each time.
    let mut cql = Some(Cql::new(args.hidden, args.lr, 0, &dev));
    let Ok(()) = run(&args, &config, |batch| {
        let (next, m) = cql.take().expect("put back after every update").update(batch);
        cql = Some(next);
        Ok::<_, Infallible>(m)
    });
}
