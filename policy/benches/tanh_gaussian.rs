//! The tanh-Gaussian head's sampled forward and backward on a CQL update's
//! rows at door-open's action dimension: per update the head samples π(s),
//! π(s′) and 10 CQL actions at s and s′ (22 × 256 = 5 632 rows of 4 actions).
//! Items are action elements.
//!
//! ```sh
//! cargo bench -p stride-policy --bench tanh_gaussian --profile dev
//! ```

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use stride_policy::tanh_gaussian::{HeadCache, TanhGaussianHead, standard_normal};

fn main() {
    divan::main();
}

const ROWS: usize = 22 * 256;
const ACT: usize = 4;

/// Network outputs spread like a trained policy's: means across and beyond the
/// squash's knee, log-stds from −5 to 1.
fn net_out() -> Vec<f32> {
    (0..ROWS * 2 * ACT)
        .map(|i| {
            let x = ((i * 7919) % 1000) as f32 / 1000.0;
            if (i / ACT).is_multiple_of(2) { 8.0 * x - 4.0 } else { 6.0 * x - 4.0 }
        })
        .collect()
}

/// A head, its inputs and its output buffers, after one forward pass.
struct Pass {
    head: TanhGaussianHead,
    net: Vec<f32>,
    eps: Vec<f32>,
    cache: HeadCache,
    act: Vec<f32>,
    lp: Vec<f32>,
}

fn pass() -> Pass {
    let mut eps = vec![0.0f32; ROWS * ACT];
    standard_normal(&mut Pcg64Mcg::seed_from_u64(7), &mut eps);
    let mut p = Pass {
        head: TanhGaussianHead::new(ACT),
        net: net_out(),
        eps,
        cache: HeadCache::new(ROWS, ACT),
        act: vec![0.0f32; ROWS * ACT],
        lp: vec![0.0f32; ROWS],
    };
    p.head.forward(&p.net, &p.eps, ROWS, false, &mut p.cache, &mut p.act, &mut p.lp);
    p
}

#[divan::bench]
fn forward(bencher: divan::Bencher) {
    let Pass { head, net, eps, mut cache, mut act, mut lp } = pass();
    bencher.counter(divan::counter::ItemsCount::new(ROWS * ACT)).bench_local(|| {
        head.forward(&net, &eps, ROWS, false, &mut cache, divan::black_box(&mut act), &mut lp);
    });
}

#[divan::bench]
fn backward(bencher: divan::Bencher) {
    let Pass { head, net, cache, act, lp, .. } = pass();
    let mut d = vec![0.0f32; ROWS * 2 * ACT];
    bencher.counter(divan::counter::ItemsCount::new(ROWS * ACT)).bench_local(|| {
        divan::black_box(head.backward(&net, ROWS, &cache, &act, &lp, divan::black_box(&mut d)));
    });
}
