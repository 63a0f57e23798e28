//! Every sampled row against a brute-force n-step computation over the original
//! trajectories, in every mode, over random episodes with terminals,
//! truncations, abandoned and still-open episodes, chunked at random.

use std::collections::HashMap;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use stride_proto::pb::{self, Chunk, DiscountScaling, Mix, SampleMode};
use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkView};
use stride_replay::{BatchBuffers, Origin, ReplayStore, SampleLimits, SampleSpec, sample_into};

const OBS: usize = 2;
const ACT: usize = 1;

#[derive(Clone, Copy, PartialEq, Debug)]
enum End {
    Terminal,
    Truncated,
    Open,
}

/// One generated episode, as the brute force sees it.
struct Trajectory {
    dt: f64,
    obs: Vec<[f32; OBS]>,
    act: Vec<f32>,
    reward: Vec<f32>,
    end: End,
}

fn generate(rng: &mut Pcg64Mcg) -> (ReplayStore, HashMap<(u32, u64), Trajectory>) {
    let mut store = ReplayStore::new(u64::MAX, stride_replay::ingest_limits::IngestLimits::default());
    let mut trajectories = HashMap::new();
    let dts = [0.02, 0.01, 0.005, 0.06];
    for actor in 0..8u32 {
        let dt = dts[actor as usize % dts.len()];
        let mut seq = 0u64;
        for episode in 0..12u64 {
            let len = rng.random_range(1..40usize);
            let end = match (episode, rng.random_range(0..3)) {
                (11, _) => End::Open,
                (_, 0) => End::Terminal,
                _ => End::Truncated,
            };
            let obs: Vec<[f32; OBS]> =
                (0..=len).map(|_| [rng.random_range(-1.0..1.0), rng.random_range(-8.0..8.0)]).collect();
            let act: Vec<f32> = (0..len).map(|_| rng.random_range(-2.0..2.0)).collect();
            let reward: Vec<f32> = (0..len).map(|_| rng.random_range(0.0..2.0)).collect();
            let mut first = 0;
            while first < len {
                let steps = rng.random_range(1..=9).min(len - first);
                let last = first + steps == len;
                let ends = last && end != End::Open;
                let chunk = Chunk {
                    schema_version: CHUNK_SCHEMA_VERSION,
                    incarnation: 1,
                    actor_id: actor,
                    sequence: seq,
                    episode_id: episode,
                    first_step: first as u64,
                    env_id: "toy".into(),
                    dt,
                    obs_dim: OBS as u32,
                    act_dim: ACT as u32,
                    step_count: steps as u32,
                    episode_start: first == 0,
                    terminal: ends && end == End::Terminal,
                    truncated: ends && end == End::Truncated,
                    obs: obs[first..first + steps].iter().flatten().copied().collect(),
                    act: act[first..first + steps].to_vec(),
                    reward: reward[first..first + steps].to_vec(),
                    final_obs: if ends { obs[len].to_vec() } else { vec![] },
                    episode_record: Vec::new(),
                };
                seq += 1;
                let out = store.ingest(&Origin::Live, &ChunkView::from_proto(&chunk).expect("layout"));
                assert!(matches!(out, stride_replay::IngestOutcome::Stored { .. }), "{out:?}");
                first += steps;
            }
            // An open episode followed by a new one is abandoned: its last state
            // becomes a truncation point. Only the actor's last episode stays open.
            let (obs, act, reward, end) = if end == End::Open && episode < 11 {
                (obs[..len].to_vec(), act[..len - 1].to_vec(), reward[..len - 1].to_vec(), End::Truncated)
            } else if end == End::Open {
                (obs[..len].to_vec(), act, reward, End::Open)
            } else {
                (obs, act, reward, end)
            };
            trajectories.insert((actor, episode), Trajectory { dt, obs, act, reward, end });
        }
    }
    (store, trajectories)
}

/// Brute force: recompute a row from its provenance and n.
fn check_row(batch: &BatchBuffers, row: usize, traj: &Trajectory, gamma_dt: f64) {
    let t = batch.step_index[row] as usize;
    let n = batch.n[row] as usize;
    let steps = traj.reward.len();
    let window = n.min(steps - t);
    assert_eq!(batch.window[row] as usize, window, "row {row}");
    if traj.end == End::Open {
        assert!(t + n < traj.obs.len(), "open episode window must end at a stored state");
    }
    let mut expected_reward = 0.0f64;
    for i in 0..window {
        expected_reward += gamma_dt.powi(i as i32) * f64::from(traj.reward[t + i]);
    }
    let terminal = traj.end == End::Terminal && t + window == steps;
    let expected_discount = if terminal { 0.0 } else { gamma_dt.powi(window as i32) };
    assert!((f64::from(batch.reward[row]) - expected_reward).abs() < 1e-4, "reward row {row}");
    assert!((f64::from(batch.discount[row]) - expected_discount).abs() < 1e-5, "discount row {row}");
    assert_eq!(&batch.obs[row * OBS..(row + 1) * OBS], &traj.obs[t]);
    assert_eq!(batch.act[row], traj.act[t]);
    assert_eq!(&batch.next_obs[row * OBS..(row + 1) * OBS], &traj.obs[t + window]);
    if t + window < steps {
        assert_eq!((batch.next_act[row], batch.next_act_valid[row]), (traj.act[t + window], 1.0));
    } else {
        assert_eq!((batch.next_act[row], batch.next_act_valid[row]), (0.0, 0.0));
    }
    assert_eq!(f64::from(batch.dt[row]), f64::from(traj.dt as f32));
}

fn limits() -> SampleLimits {
    SampleLimits { max_batch_size: 4096, max_n: 64, min_size: 1 }
}

fn request(mode: SampleMode) -> pb::SampleRequest {
    pb::SampleRequest { batch_size: 999, mode: mode as i32, gamma: 0.9, seed: Some(3), ..pb::SampleRequest::default() }
}

#[test]
fn every_mode_matches_brute_force() {
    let mut rng = Pcg64Mcg::seed_from_u64(42);
    let (store, trajectories) = generate(&mut rng);
    let max_dt = 0.06;
    let min_dt = 0.005;
    let cases = [
        (request(SampleMode::OneStep), "one_step"),
        (request(SampleMode::Adaptive), "adaptive"),
        (pb::SampleRequest { horizon_seconds: 0.05, ..request(SampleMode::Adaptive) }, "adaptive_fractional"),
        (
            pb::SampleRequest {
                rounding: pb::Rounding::Floor as i32,
                horizon_seconds: 0.05,
                ..request(SampleMode::Adaptive)
            },
            "adaptive_floor",
        ),
        (request(SampleMode::MaxN), "max_n"),
        (pb::SampleRequest { fixed_n: 5, ..request(SampleMode::Fixed) }, "fixed"),
        (
            pb::SampleRequest { discount_scaling: DiscountScaling::Constant as i32, ..request(SampleMode::Adaptive) },
            "constant_gamma",
        ),
        (pb::SampleRequest { mix: Mix::Proportional as i32, ..request(SampleMode::Adaptive) }, "proportional"),
        (pb::SampleRequest { dt_filter: vec![0.01], ..request(SampleMode::Adaptive) }, "filtered"),
    ];
    for (req, name) in cases {
        let spec = SampleSpec::from_request(&req, &limits()).expect("valid request");
        let plan = spec.plan(store.tables(), &limits()).expect("plannable");
        let mut batch = BatchBuffers::default();
        let mut draw_rng = Pcg64Mcg::seed_from_u64(9);
        sample_into(&store, &plan, &mut draw_rng, &mut batch).expect("windows fit");
        assert_eq!(batch.len(), 999, "{name}");
        for row in 0..batch.len() {
            let traj = &trajectories[&(batch.actor_id[row], batch.episode_id[row])];
            let per_dt = req.discount_scaling != DiscountScaling::Constant as i32;
            let gamma_dt = if per_dt { 0.9f64.powf(traj.dt / max_dt) } else { 0.9 };
            check_row(&batch, row, traj, gamma_dt);
            let horizon = if req.horizon_seconds > 0.0 {
                req.horizon_seconds
            } else if name == "filtered" {
                0.01
            } else {
                max_dt
            };
            let real_n = match name {
                "one_step" => 1.0,
                "max_n" => horizon / min_dt,
                "fixed" => 5.0,
                _ => horizon / traj.dt,
            };
            let n = f64::from(batch.n[row]);
            let ok = if name == "adaptive_floor" {
                n == real_n.floor().max(1.0)
            } else {
                (n - real_n).abs() < 1e-9 || n == real_n.floor().max(1.0) || n == real_n.ceil()
            };
            assert!(ok, "{name}: n {n} for real n {real_n}");
        }
        if name == "filtered" {
            assert!(batch.dt.iter().all(|&dt| dt == 0.01), "filter keeps one table");
        }
        if name != "proportional" && name != "filtered" {
            // EQUAL_PER_DT: 999 rows over 4 tables → 249 or 250 each.
            let mut per_dt: HashMap<u32, usize> = HashMap::new();
            for dt in &batch.dt {
                *per_dt.entry(dt.to_bits()).or_default() += 1;
            }
            assert_eq!(per_dt.len(), 4, "{name}");
            assert!(per_dt.values().all(|&c| c == 249 || c == 250), "{name}: {per_dt:?}");
        }
    }
}

#[test]
fn starts_are_uniform_over_transitions() {
    // Episodes of very different lengths: a length-biased sampler would show here.
    let mut store = ReplayStore::new(u64::MAX, stride_replay::ingest_limits::IngestLimits::default());
    let lens = [2usize, 50, 5, 200];
    for (episode, &len) in lens.iter().enumerate() {
        let chunk = Chunk {
            schema_version: CHUNK_SCHEMA_VERSION,
            incarnation: 1,
            actor_id: 0,
            sequence: episode as u64,
            episode_id: episode as u64,
            env_id: "toy".into(),
            dt: 0.01,
            obs_dim: 1,
            act_dim: 1,
            step_count: len as u32,
            episode_start: true,
            truncated: true,
            obs: vec![0.0; len],
            act: vec![0.0; len],
            reward: vec![0.0; len],
            final_obs: vec![0.0],
            ..Chunk::default()
        };
        store.ingest(&Origin::Live, &ChunkView::from_proto(&chunk).unwrap());
    }
    let req = pb::SampleRequest { batch_size: 4096, mode: SampleMode::OneStep as i32, ..Default::default() };
    let spec = SampleSpec::from_request(&req, &limits()).unwrap();
    let plan = spec.plan(store.tables(), &limits()).unwrap();
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let mut counts = [0usize; 4];
    let mut batch = BatchBuffers::default();
    for _ in 0..20 {
        sample_into(&store, &plan, &mut rng, &mut batch).unwrap();
        for &e in &batch.episode_id {
            counts[e as usize] += 1;
        }
    }
    let total: usize = counts.iter().sum();
    let all: usize = lens.iter().sum();
    for (i, &len) in lens.iter().enumerate() {
        let p = len as f64 / all as f64;
        let expected = total as f64 * p;
        let sd = (total as f64 * p * (1.0 - p)).sqrt();
        assert!((counts[i] as f64 - expected).abs() < 5.0 * sd, "episode {i}: {} vs {expected}", counts[i]);
    }
}

#[test]
fn requests_are_checked_field_by_field() {
    let (store, _) = generate(&mut Pcg64Mcg::seed_from_u64(1));
    let bad = |req: pb::SampleRequest| -> String {
        match SampleSpec::from_request(&req, &limits()) {
            Err(e) => e.to_string(),
            Ok(spec) => match spec.plan(store.tables(), &limits()) {
                Err(stride_replay::PlanError::Invalid(e)) => e.to_string(),
                other => format!("{other:?}"),
            },
        }
    };
    let base = request(SampleMode::Adaptive);
    assert!(bad(pb::SampleRequest { batch_size: 0, ..base.clone() }).contains("`batch_size`"));
    assert!(bad(pb::SampleRequest { batch_size: 5000, ..base.clone() }).contains("`batch_size`"));
    assert!(bad(pb::SampleRequest { mode: 42, ..base.clone() }).contains("`mode`"));
    assert!(bad(pb::SampleRequest { dt_filter: vec![0.3], ..base.clone() }).contains("`dt_filter`"));
    assert!(bad(pb::SampleRequest { dt_filter: vec![-1.0], ..base.clone() }).contains("`dt_filter`"));
    assert!(bad(pb::SampleRequest { horizon_seconds: 10.0, ..base.clone() }).contains("`horizon_seconds`"));
    assert!(bad(pb::SampleRequest { fixed_n: 65, ..request(SampleMode::Fixed) }).contains("`fixed_n`"));
    assert!(bad(pb::SampleRequest { gamma: 1.5, ..base.clone() }).contains("`gamma`"));
    assert!(bad(pb::SampleRequest { env_id: "nope".into(), ..base }).contains("`env_id`"));
}
