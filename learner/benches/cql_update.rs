//! One CQL update (batch 256, 10 CQL actions) at the two network sizes of
//! `docs/BENCHMARKS.md`, with the critics on two threads (a `stride run`
//! learner) and on one (an experiment's learner, one per core), at the
//! pendulum's shapes (obs 4, act 1); then one thread at 64-64 with each task's
//! shapes (pendulum; Meta-World door-open, obs 39, act 4; FrankaKitchen, obs
//! 59, act 9), the experiments' learners.
//!
//! ```sh
//! cargo bench -p stride-learner --bench cql_update
//! ```

use stride_learner::batch_decode::OwnedBatch;
use stride_learner::cql::{Cql, CqlConfig};

fn main() {
    divan::main();
}

/// A warmed-up learner (buffers sized, threads started) timed on one fixed batch.
fn time_updates(bencher: divan::Bencher, obs: usize, act: usize, hidden: usize, parallel_critics: bool) {
    let batch = OwnedBatch::uniform(256, obs, act, 0);
    let config = CqlConfig { parallel_critics, ..CqlConfig::paper(obs, act, vec![hidden, hidden]) };
    let mut cql = Cql::new(config);
    for _ in 0..10 {
        cql.update(&batch.view());
    }
    bencher.bench_local(|| cql.update(&batch.view()));
}

#[divan::bench(args = [256, 64], consts = [true, false], sample_count = 20)]
fn update<const PARALLEL_CRITICS: bool>(bencher: divan::Bencher, hidden: usize) {
    time_updates(bencher, 4, 1, hidden, PARALLEL_CRITICS);
}

/// `(obs, act)` of pendulum, door-open and kitchen.
#[divan::bench(args = [(4, 1), (39, 4), (59, 9)], sample_count = 100)]
fn task_shapes_64_one_thread(bencher: divan::Bencher, (obs, act): (usize, usize)) {
    time_updates(bencher, obs, act, 64, false);
}
