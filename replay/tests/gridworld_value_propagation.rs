//! The paper's value-propagation gridworld (figures 2 and 4), run through the
//! replay: episodes of a 1-D chain are stored as chunks, the sampler builds the
//! windows, and synchronous tabular value iteration runs on sampled rows.
//!
//! Chain: goal at cell 0 worth 10, γ = 0.9 per unit of time. Fine agent: Δt = 1,
//! moves one cell; coarse agent: Δt = 2, moves up to two cells. Arriving at the
//! goal pays 10·γ^Δt and ends the episode. Expected values after k = 3
//! iterations are from `shared/reference/PAPER_FACTS.md`:
//! fine 1-step `[9, 8.1, 7.29, 0, 0, 0, 0, 0]`, coarse
//! `[8.1, 8.1, 6.561, 6.561, 5.3144, 5.3144, 0, 0]`, fine with N = 2
//! `[9, 8.1, 7.29, 6.561, 5.9049, 5.3144, 0, 0]` (cells 1..8). The paper's quoted
//! 5.3 and 6.6 are 10·0.9⁶ and 10·0.9⁴.

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use stride_proto::pb::{self, SampleMode};
use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkView};
use stride_replay::{BatchBuffers, Origin, ReplayStore, SampleLimits, SampleSpec, sample_into};

const CELLS: usize = 8;
const GAMMA_PER_UNIT: f64 = 0.9;
const GOAL_VALUE: f64 = 10.0;

/// Episodes from every start cell walking left at `speed` cells per step.
fn store_chain(store: &mut ReplayStore, actor: u32, dt: f64, speed: usize) {
    for (seq, start) in (1..=CELLS).enumerate() {
        let mut cells = vec![start];
        while *cells.last().expect("non-empty") > 0 {
            let here = *cells.last().expect("non-empty");
            cells.push(here.saturating_sub(speed));
        }
        let steps = cells.len() - 1;
        let mut reward = vec![0.0f32; steps];
        reward[steps - 1] = (GOAL_VALUE * GAMMA_PER_UNIT.powf(dt)) as f32;
        let chunk = pb::Chunk {
            schema_version: CHUNK_SCHEMA_VERSION,
            incarnation: 1,
            actor_id: actor,
            sequence: seq as u64,
            episode_id: seq as u64,
            env_id: "chain".into(),
            dt,
            obs_dim: 1,
            act_dim: 1,
            step_count: steps as u32,
            episode_start: true,
            terminal: true,
            obs: cells[..steps].iter().map(|&c| c as f32).collect(),
            act: vec![-1.0; steps],
            reward,
            final_obs: vec![0.0],
            ..pb::Chunk::default()
        };
        let out = store.ingest(&Origin::Live, &ChunkView::from_proto(&chunk).expect("layout"));
        assert!(matches!(out, stride_replay::IngestOutcome::Stored { .. }));
    }
}

/// k synchronous sweeps of V_{k+1}(s) = max over sampled rows from s of
/// reward + discount · V_k(s'), with V(goal) = 0 after arrival (the arrival reward
/// already carries the goal's worth).
fn value_iteration(store: &ReplayStore, req: pb::SampleRequest, sweeps: usize) -> Vec<f64> {
    let limits = SampleLimits { max_batch_size: 1 << 16, max_n: 16, min_size: 1 };
    let spec = SampleSpec::from_request(&req, &limits).expect("valid");
    let plan = spec.plan(store.tables(), &limits).expect("plannable");
    let mut rng = Pcg64Mcg::seed_from_u64(0);
    let mut batch = BatchBuffers::default();
    // One large batch covers every start many times: the sampled rows are the
    // tabular model.
    sample_into(store, &plan, &mut rng, &mut batch).expect("windows fit");
    let mut v = vec![0.0f64; CELLS + 1];
    for _ in 0..sweeps {
        let mut next = vec![0.0f64; CELLS + 1];
        for row in 0..batch.len() {
            let s = batch.obs[row] as usize;
            let s2 = batch.next_obs[row] as usize;
            let target = f64::from(batch.reward[row]) + f64::from(batch.discount[row]) * v[s2];
            next[s] = next[s].max(target);
        }
        v = next;
    }
    v[1..].to_vec()
}

fn assert_values(name: &str, got: &[f64], expected: &[f64]) {
    for (cell, (g, e)) in got.iter().zip(expected).enumerate() {
        assert!((g - e).abs() < 1e-4, "{name}: cell {} is {g}, expected {e} ({got:?})", cell + 1);
    }
}

fn request(mode: SampleMode, dt: f64) -> pb::SampleRequest {
    pb::SampleRequest {
        batch_size: 1 << 14,
        mode: mode as i32,
        // γ per step of the coarsest table (Δt = 2): 0.9² = 0.81.
        gamma: GAMMA_PER_UNIT * GAMMA_PER_UNIT,
        dt_filter: vec![dt],
        horizon_seconds: 2.0,
        ..pb::SampleRequest::default()
    }
}

#[test]
fn paper_values_after_three_iterations() {
    let mut store = ReplayStore::new(u64::MAX, stride_replay::ingest_limits::IngestLimits::default());
    store_chain(&mut store, 0, 1.0, 1);
    store_chain(&mut store, 1, 2.0, 2);

    let fine_one_step = value_iteration(&store, request(SampleMode::OneStep, 1.0), 3);
    assert_values("fine 1-step", &fine_one_step, &[9.0, 8.1, 7.29, 0.0, 0.0, 0.0, 0.0, 0.0]);

    let coarse = value_iteration(&store, request(SampleMode::OneStep, 2.0), 3);
    assert_values("coarse", &coarse, &[8.1, 8.1, 6.561, 6.561, 5.3144, 5.3144, 0.0, 0.0]);

    let fine_adaptive = value_iteration(&store, request(SampleMode::Adaptive, 1.0), 3);
    assert_values("fine N=2", &fine_adaptive, &[9.0, 8.1, 7.29, 6.561, 5.9049, 5.3144, 0.0, 0.0]);

    // The paper's quoted figures.
    assert!((coarse[5] - 10.0 * 0.9f64.powi(6)).abs() < 1e-4 && (coarse[5] - 5.3).abs() < 0.05);
    assert!((coarse[3] - 10.0 * 0.9f64.powi(4)).abs() < 1e-4 && (coarse[3] - 6.6).abs() < 0.05);
}

#[test]
fn adaptive_fine_matches_coarse_on_even_cells_at_every_k() {
    let mut store = ReplayStore::new(u64::MAX, stride_replay::ingest_limits::IngestLimits::default());
    store_chain(&mut store, 0, 1.0, 1);
    store_chain(&mut store, 1, 2.0, 2);
    for k in 1..=5 {
        let fine = value_iteration(&store, request(SampleMode::Adaptive, 1.0), k);
        let coarse = value_iteration(&store, request(SampleMode::OneStep, 2.0), k);
        let naive = value_iteration(&store, request(SampleMode::OneStep, 1.0), k);
        for cell in (2..=CELLS).step_by(2) {
            assert!((fine[cell - 1] - coarse[cell - 1]).abs() < 1e-4, "k {k} cell {cell}: {fine:?} vs {coarse:?}");
        }
        // Naive 1-step fine data lags: at k iterations it reaches only k cells.
        if 2 * k <= CELLS {
            assert_eq!(naive[2 * k - 1], 0.0, "k {k}: 1-step value has not reached cell {}", 2 * k);
            assert!(coarse[2 * k - 1] > 0.0);
        }
    }
}
