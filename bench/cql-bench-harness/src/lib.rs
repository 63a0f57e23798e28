//! The library-independent parts of the CQL(H) update benchmarks
//! `bench/candle-cql` and `bench/burn-cql`, so that both time the same thing
//! the same way: the shapes and constants of the update, the synthetic host
//! batches (same seed, same data), the command line, and the measurement
//! protocol with its printed lines. The networks, the update itself and all
//! tensors stay in each bench crate.
//!
//! # Layout
//!
//! - Shapes [`OBS`], [`ACT`], [`BATCH`], [`K`] and the update's constants
//!   [`TAU`], [`CQL_WEIGHT`], [`TARGET_ENTROPY`], [`HALF_LN_2PI`] as `f64`
//!   (candle's `affine` and scalar ops take `f64`); the same as `f32` in
//!   [`in_f32`] (burn's scalar ops on `f32` tensors).
//! - [`HostBatch`]: one n-step batch of host `Vec<f32>` columns, as the learner
//!   receives it, drawn in the ranges of `stride bench learner`.
//! - [`init_weights`]: the host-side initial weights of one layer (the same
//!   draws for candle's `Var`s and burn's `Param`s).
//! - [`Metrics`]: the losses of one update, as each crate's update returns them.
//! - [`Args`] and [`parse_args`]: the shared flags (`--hidden`, `--warmup`,
//!   `--iters`, `--repeats`, `--check`, `--lr`, `--help`), with a hook for a
//!   crate's own flags (candle's `--critics`).
//! - [`run`]: seeds the data (seed 1) and goes to [`check`] (a fixed batch,
//!   losses printed every quarter) or [`timed`] (a pool of 8 batches, warm-up,
//!   repeats of timed updates, the median and the CPU steal from [`cpu_ticks`]).

use std::time::Instant;

use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::Normal;

/// Observation width: 3 pendulum observations + the δt feature.
pub const OBS: usize = 4;
/// Action width.
pub const ACT: usize = 1;
/// Batch size B.
pub const BATCH: usize = 256;
/// Actions per CQL set (k uniform, k π(s′), k π(s′)).
pub const K: usize = 10;
/// Polyak rate of the target critics.
pub const TAU: f64 = 5e-3;
/// Weight of the CQL regulariser.
pub const CQL_WEIGHT: f64 = 5.0;
/// Target entropy of the α loss, `−|A|`.
pub const TARGET_ENTROPY: f64 = -(ACT as f64);
/// `ln(2π) / 2`, of the Gaussian log-density.
pub const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// The constants above as `f32`.
pub mod in_f32 {
    /// [`super::TAU`].
    pub const TAU: f32 = super::TAU as f32;
    /// [`super::CQL_WEIGHT`].
    pub const CQL_WEIGHT: f32 = super::CQL_WEIGHT as f32;
    /// [`super::TARGET_ENTROPY`].
    pub const TARGET_ENTROPY: f32 = super::TARGET_ENTROPY as f32;
    /// [`super::HALF_LN_2PI`].
    pub const HALF_LN_2PI: f32 = super::HALF_LN_2PI as f32;
}

/// One n-step batch on the host, as the learner receives it (the columns of
/// `stride_learner::batch_decode::OwnedBatch`; this harness stays outside the
/// workspace, so it keeps its own copy).
pub struct HostBatch {
    pub obs: Vec<f32>,
    pub act: Vec<f32>,
    pub reward: Vec<f32>,
    pub discount: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub next_act: Vec<f32>,
    pub next_act_valid: Vec<f32>,
}

impl HostBatch {
    /// Random columns in the ranges of `stride bench learner`.
    pub fn random(rng: &mut StdRng) -> Self {
        let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-0.9f32..0.9)).collect() };
        HostBatch {
            obs: v(BATCH * OBS),
            act: v(BATCH * ACT),
            reward: v(BATCH),
            discount: vec![0.99; BATCH],
            next_obs: v(BATCH * OBS),
            next_act: v(BATCH * ACT),
            next_act_valid: vec![1.0; BATCH],
        }
    }
}

/// Host-side initial weights of one layer with fan-in `fan_in`, `n` values
/// (`fan_in · fan_out`, times the members of a stack) as the reference draws
/// them: LeCun normal for a hidden layer, variance scaling (uniform, scale
/// 1e-2) for the `last`. The biases start at zero.
pub fn init_weights(fan_in: usize, n: usize, last: bool, rng: &mut StdRng) -> Vec<f32> {
    (0..n)
        .map(|_| {
            if last {
                let limit = (3.0 * 1e-2 / fan_in as f32).sqrt();
                rng.random_range(-limit..limit)
            } else {
                rng.sample::<f32, _>(Normal::new(0.0, 1.0 / (fan_in as f32).sqrt()).expect("std > 0"))
            }
        })
        .collect()
}

/// Losses of one update (before the parameters moved).
#[derive(Debug, Clone, Copy)]
pub struct Metrics {
    pub td: [f32; 2],
    pub cql: [f32; 2],
    pub policy: f32,
    pub alpha: f32,
}

/// `(steal, total)` jiffies of the `cpu` line of /proc/stat.
pub fn cpu_ticks() -> (u64, u64) {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let line = stat.lines().next().unwrap_or_default();
    let v: Vec<u64> = line.split_whitespace().skip(1).take(8).filter_map(|x| x.parse().ok()).collect();
    if v.len() < 8 { (0, 0) } else { (v[7], v.iter().sum()) }
}

/// The flags both benchmarks take.
#[derive(Debug, Clone, PartialEq)]
pub struct Args {
    pub hidden: usize,
    pub warmup: usize,
    pub iters: usize,
    pub repeats: usize,
    pub check: usize,
    pub lr: f64,
}

impl Default for Args {
    fn default() -> Self {
        Args { hidden: 256, warmup: 5, iters: 20, repeats: 3, check: 0, lr: 3e-4 }
    }
}

/// The process's arguments; see [`parse_from`]. `--help` / `-h` prints the
/// usage of program `name` (with `extra_usage`, e.g. `"[--critics a|b] "`,
/// before `[--check UPDATES]`) and exits.
pub fn parse_args(name: &str, extra_usage: &str, extra: impl FnMut(&str, &mut dyn FnMut() -> String) -> bool) -> Args {
    let usage = format!(
        "{name} [--hidden N] [--warmup N] [--iters N] [--repeats N] {extra_usage}[--check UPDATES] \
         [--lr LR (default 3e-4)]\nthreads: RAYON_NUM_THREADS"
    );
    parse_from(std::env::args().skip(1), &usage, extra)
}

/// Parses `argv` (without the program name). A flag that is not one of
/// [`Args`] goes to `extra` with a function that takes its value; `extra`
/// returns whether it knew the flag. Panics on an unknown flag, a missing value
/// or a malformed number.
pub fn parse_from(
    argv: impl IntoIterator<Item = String>,
    usage: &str,
    mut extra: impl FnMut(&str, &mut dyn FnMut() -> String) -> bool,
) -> Args {
    let mut a = Args::default();
    let argv: Vec<String> = argv.into_iter().collect();
    let mut it = argv.iter();
    while let Some(flag) = it.next() {
        let mut value = || it.next().unwrap_or_else(|| panic!("{flag} needs a value")).clone();
        let num = |s: String| s.parse::<usize>().unwrap_or_else(|_| panic!("{flag}: not a number: {s}"));
        match flag.as_str() {
            "--hidden" => a.hidden = num(value()),
            "--warmup" => a.warmup = num(value()),
            "--iters" => a.iters = num(value()),
            "--repeats" => a.repeats = num(value()),
            "--check" => a.check = num(value()),
            "--lr" => a.lr = value().parse().unwrap_or_else(|_| panic!("--lr: not a number")),
            "--help" | "-h" => {
                println!("{usage}");
                std::process::exit(0);
            }
            other => {
                if !extra(other, &mut value) {
                    panic!("unknown flag {other}")
                }
            }
        }
    }
    a
}

/// With `--check N`, [`check`]; otherwise [`timed`]. The host data come from
/// seed 1; `config` starts every printed line.
pub fn run<E>(args: &Args, config: &str, update: impl FnMut(&HostBatch) -> Result<Metrics, E>) -> Result<(), E> {
    let mut data_rng = StdRng::seed_from_u64(1);
    if args.check > 0 { check(args, config, &mut data_rng, update) } else { timed(args, config, &mut data_rng, update) }
}

/// Fixed batch: `args.check + 1` updates, losses finite (panics otherwise),
/// critic loss (TD + CQL) printed every quarter.
pub fn check<E>(
    args: &Args,
    config: &str,
    data_rng: &mut StdRng,
    mut update: impl FnMut(&HostBatch) -> Result<Metrics, E>,
) -> Result<(), E> {
    let batch = HostBatch::random(data_rng);
    for i in 0..=args.check {
        let m = update(&batch)?;
        let all = [m.td[0], m.td[1], m.cql[0], m.cql[1], m.policy, m.alpha];
        assert!(all.iter().all(|v| v.is_finite()), "non-finite loss at update {i}: {m:?}");
        if i % (args.check / 4).max(1) == 0 {
            println!(
                "{config}: check update {i:4}: critic loss (TD + CQL) q1 {:.4} q2 {:.4} (TD {:.5} / {:.5}, CQL {:.4} / {:.4}), policy {:.4}, alpha {:.4}",
                m.td[0] + m.cql[0],
                m.td[1] + m.cql[1],
                m.td[0],
                m.td[1],
                m.cql[0],
                m.cql[1],
                m.policy,
                m.alpha
            );
        }
    }
    Ok(())
}

/// A pool of 8 host batches, one per update in turn (each uploaded afresh by
/// `update`): `args.warmup` untimed updates, then `args.repeats` × `args.iters`
/// timed ones; prints the median rate, every repeat's rate, the CPU steal over
/// the timed interval and the last losses.
pub fn timed<E>(
    args: &Args,
    config: &str,
    data_rng: &mut StdRng,
    mut update: impl FnMut(&HostBatch) -> Result<Metrics, E>,
) -> Result<(), E> {
    let pool: Vec<HostBatch> = (0..8).map(|_| HostBatch::random(data_rng)).collect();
    let mut n = 0usize;
    let mut step = || -> Result<Metrics, E> {
        n += 1;
        update(&pool[n % pool.len()])
    };
    for _ in 0..args.warmup {
        step()?;
    }
    let (s0, t0) = cpu_ticks();
    let mut rates = Vec::new();
    let mut last = None;
    for _ in 0..args.repeats {
        let start = Instant::now();
        for _ in 0..args.iters {
            last = Some(step()?);
        }
        rates.push(args.iters as f64 / start.elapsed().as_secs_f64());
    }
    let (s1, t1) = cpu_ticks();
    let steal = 100.0 * (s1 - s0) as f64 / (t1 - t0).max(1) as f64;
    let mut sorted = rates.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let m = last.expect("at least one timed update");
    let rates: Vec<String> = rates.iter().map(|r| format!("{r:.2}")).collect();
    println!(
        "{config}: {median:.2} updates/s (median of {}×{} after {} warm-up; repeats {}), steal {steal:.1} %, last losses td {:.4}/{:.4} cql {:.3}/{:.3}",
        args.repeats,
        args.iters,
        args.warmup,
        rates.join(" "),
        m.td[0],
        m.td[1],
        m.cql[0],
        m.cql[1]
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(argv: &[&str]) -> (Args, Option<String>) {
        let mut critics = None;
        let args = parse_from(argv.iter().map(|s| s.to_string()), "usage", |flag, value| match flag {
            "--critics" => {
                critics = Some(value());
                true
            }
            _ => false,
        });
        (args, critics)
    }

    #[test]
    fn f32_constants_are_the_former_literals() {
        assert_eq!(in_f32::TAU.to_bits(), 5e-3f32.to_bits());
        assert_eq!(in_f32::CQL_WEIGHT.to_bits(), 5.0f32.to_bits());
        assert_eq!(in_f32::TARGET_ENTROPY.to_bits(), (-1.0f32).to_bits());
        #[allow(clippy::excessive_precision)]
        let half_ln_2pi = 0.918_938_5f32;
        assert_eq!(in_f32::HALF_LN_2PI.to_bits(), half_ln_2pi.to_bits());
    }

    #[test]
    fn flags_and_defaults() {
        assert_eq!(parse(&[]), (Args::default(), None));
        let (a, critics) = parse(&["--hidden", "64", "--critics", "threads", "--check", "20", "--lr", "3e-3"]);
        assert_eq!(a, Args { hidden: 64, check: 20, lr: 3e-3, ..Args::default() });
        assert_eq!(critics.as_deref(), Some("threads"));
    }

    #[test]
    #[should_panic(expected = "unknown flag --nope")]
    fn unknown_flag_panics() {
        parse(&["--nope"]);
    }

    #[test]
    #[should_panic(expected = "--iters needs a value")]
    fn missing_value_panics() {
        parse(&["--iters"]);
    }

    #[test]
    fn batch_is_seeded() {
        let a = HostBatch::random(&mut StdRng::seed_from_u64(1));
        let b = HostBatch::random(&mut StdRng::seed_from_u64(1));
        assert_eq!(a.obs, b.obs);
        assert_eq!(a.obs.len(), BATCH * OBS);
        assert!(a.obs.iter().chain(&a.reward).all(|v| (-0.9..0.9).contains(v)));
    }
}
