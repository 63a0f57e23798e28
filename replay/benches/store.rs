//! The replay's in-memory store: memory per stored transition, the cost of
//! ingesting an episode, and building an adaptive-N batch at request time.
//!
//! ```sh
//! cargo bench -p stride-replay --bench store
//! ```
//!
//! The memory figure is printed first (bytes the store holds per pendulum
//! transition against the raw f32 payload); divan then times the rest.

use stride_proto::ChunkView;
use stride_proto::pb::{self, Chunk};
use stride_replay::ingest_limits::IngestLimits;
use stride_replay::{BatchBuffers, Origin, ReplayStore, SampleLimits, SampleSpec, sample_into};

/// Pendulum: obs 3, act 1, 500-step episodes, at the three δts of the default run.
const STEPS: usize = 500;
const DTS: [f64; 3] = [0.02, 0.01, 0.005];

fn episode(actor: u32, episode: u64, dt: f64) -> Chunk {
    stride_proto::synthetic::whole_episode("pendulum", actor, episode, dt, (3, 1), STEPS)
}

/// `episodes` episodes per δt table.
fn store(episodes: u64) -> ReplayStore {
    let mut store = ReplayStore::new(u64::MAX, IngestLimits::default());
    for (actor, dt) in (0u32..).zip(DTS) {
        for e in 0..episodes {
            store.ingest(&Origin::Live, &ChunkView::from_proto(&episode(actor, e, dt)).expect("valid chunk"));
        }
    }
    store
}

fn main() {
    let store = store(400);
    let transitions: u64 = store.tables().iter().map(|t| t.transitions()).sum();
    let raw = (3 + 1 + 1) * 4;
    eprintln!(
        "memory, pendulum (obs 3, act 1), {STEPS}-step episodes: {:.2} bytes held per transition \
         (raw payload obs + act + reward: {raw} bytes)",
        store.memory_bytes() as f64 / transitions as f64
    );
    divan::main();
}

/// One 500-step episode into a store that already holds 100 per table.
#[divan::bench(sample_count = 50)]
fn ingest_episode(bencher: divan::Bencher) {
    let chunk = episode(9, 0, 0.01);
    bencher.counter(divan::counter::ItemsCount::new(STEPS)).with_inputs(|| store(100)).bench_local_values(
        |mut store| {
            store.ingest(&Origin::Live, &ChunkView::from_proto(&chunk).expect("valid chunk"));
            store
        },
    );
}

/// A 256-row adaptive-N batch (n = N/δt, Bernoulli-rounded) over 3 × 200 episodes.
#[divan::bench]
fn adaptive_batch_256(bencher: divan::Bencher) {
    let store = store(200);
    let limits = SampleLimits { max_batch_size: 256, max_n: 16, min_size: 1 };
    let request = pb::SampleRequest { batch_size: 256, mode: pb::SampleMode::Adaptive as i32, ..Default::default() };
    let plan =
        SampleSpec::from_request(&request, &limits).expect("valid").plan(store.tables(), &limits).expect("plannable");
    let mut buffers = BatchBuffers::default();
    let mut rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(1);
    bencher
        .counter(divan::counter::ItemsCount::new(256usize))
        .bench_local(|| sample_into(&store, &plan, &mut rng, &mut buffers).expect("samples"));
}
