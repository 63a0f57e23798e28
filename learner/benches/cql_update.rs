//! One CQL update (obs 4, act 1, batch 256, 10 CQL actions) at the two network
//! sizes of `docs/BENCHMARKS.md`, with the critics on two threads (a `stride
//! run` learner) and on one (an experiment's learner, one per core).
//!
//! ```sh
//! cargo bench -p stride-learner --bench cql_update
//! ```

use stride_learner::batch_decode::OwnedBatch;
use stride_learner::cql::{Cql, CqlConfig};

fn main() {
    divan::main();
}

#[divan::bench(args = [256, 64], consts = [true, false], sample_count = 20)]
fn update<const PARALLEL_CRITICS: bool>(bencher: divan::Bencher, hidden: usize) {
    let batch = OwnedBatch::uniform(256, 4, 1, 0);
    let config = CqlConfig { parallel_critics: PARALLEL_CRITICS, ..CqlConfig::paper(4, 1, vec![hidden, hidden]) };
    let mut cql = Cql::new(config);
    // Warm-up: buffers sized, thread pool started.
    for _ in 0..10 {
        cql.update(&batch.view());
    }
    bencher.bench_local(|| cql.update(&batch.view()));
}
