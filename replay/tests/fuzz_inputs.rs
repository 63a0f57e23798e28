//! Property-based fuzzing (proptest, stable Rust) of every place where bytes
//! from outside reach the replay: the iceoryx2 chunk view over a header and a
//! payload, validation and the store behind it, `Insert`'s protobuf decoding,
//! and the MCAP loader. Whatever the input: no panic, nothing invalid stored,
//! every bound of `IngestLimits` held, every refusal counted.
//!
//! Bounded here (`PROPTEST_CASES`, default 256 per property, a few seconds in
//! CI); a longer run: `PROPTEST_CASES=100000 cargo test -p stride-replay --test
//! fuzz_inputs --release` (docs/DATA_PLANE.md has the result).

use proptest::prelude::*;
use prost::Message as _;
use stride_proto::chunk_layout::{ENV_ID_BYTES, encode_env_id};
use stride_proto::pb::Chunk;
use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkHeader, ChunkView};
use stride_replay::dataset::{LoadStats, for_each_chunk};
use stride_replay::ingest_limits::IngestLimits;
use stride_replay::{IngestOutcome, Origin, ReplayStore};

/// Floats that matter to validation: ordinary, zero, huge, NaN, ∞.
fn float() -> impl Strategy<Value = f32> {
    prop_oneof![8 => -10.0f32..10.0, 1 => Just(0.0), 1 => Just(f32::NAN), 1 => Just(f32::INFINITY), 1 => Just(3.0e38)]
}

fn dt() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => prop::sample::select(vec![0.02, 0.01, 0.005]),
        1 => Just(5e-324),
        1 => Just(1e300),
        1 => Just(f64::NAN),
        1 => Just(-0.01),
        1 => any::<f64>(),
    ]
}

fn env_id() -> impl Strategy<Value = String> {
    prop_oneof![
        6 => Just("pendulum".to_owned()),
        1 => "[a-z./]{0,12}",
        1 => Just("../../x".to_owned()),
        1 => ".{0,40}",
    ]
}

/// Chunks that are often well formed, and broken in every way otherwise.
fn chunk() -> impl Strategy<Value = Chunk> {
    (
        (prop_oneof![9 => Just(CHUNK_SCHEMA_VERSION), 1 => any::<u32>()], 0u32..6, 0u64..40, 0u64..4, 0u64..200),
        (env_id(), dt(), prop_oneof![9 => Just(3u32), 1 => 0u32..20_000], 1u32..3, 0u32..40),
        (any::<bool>(), any::<bool>(), any::<bool>(), 0usize..3),
        prop::collection::vec(float(), 0..400),
        (0u8..4, prop::collection::vec(any::<u8>(), 0..64)),
    )
        .prop_map(
            |((schema, actor, seq, episode, first), (env, dt, obs_dim, act_dim, steps), flags, pool, record)| {
                let (start, terminal, truncated, shape) = flags;
                let s = steps as usize;
                let take = |n: usize, skew: usize| -> Vec<f32> {
                    // shape 0: the right lengths; 1, 2: off by some.
                    let n = match shape {
                        0 => n,
                        1 => n.saturating_sub(skew),
                        _ => n + skew,
                    };
                    (0..n).map(|i| pool.get(i % pool.len().max(1)).copied().unwrap_or(0.5)).collect()
                };
                let ends = terminal || truncated;
                Chunk {
                    schema_version: schema,
                    actor_id: actor,
                    // Mostly the right incarnation for the schema, sometimes not.
                    incarnation: if schema >= 2 || seq % 5 == 0 { u64::from(actor % 3) } else { 0 },
                    sequence: seq,
                    episode_id: episode,
                    first_step: first,
                    env_id: env,
                    dt,
                    obs_dim,
                    act_dim,
                    step_count: steps,
                    episode_start: start,
                    terminal,
                    truncated,
                    obs: take(s * obs_dim.min(64) as usize, 1),
                    act: take(s * act_dim as usize, 1),
                    reward: take(s, 2),
                    final_obs: if ends { take(obs_dim.min(64) as usize, 1) } else { Vec::new() },
                    // None, a valid record, random bytes, or a valid record cut short.
                    episode_record: match record.0 {
                        0 => Vec::new(),
                        1 => valid_record(actor, episode),
                        2 => record.1,
                        _ => {
                            let mut r = valid_record(actor, episode);
                            r.truncate(record.1.len());
                            r
                        }
                    },
                }
            },
        )
}

fn valid_record(actor: u32, episode: u64) -> Vec<u8> {
    stride_proto::synthetic::episode_record("pendulum", actor, episode, 0.01).to_json().unwrap_or_default()
}

/// Offers `chunks` to a small store and checks its invariants after each.
fn check_store(chunks: &[Chunk]) -> Result<(), TestCaseError> {
    let limits = IngestLimits {
        max_tables: 4,
        max_actors: 8,
        max_pending_tables: 3,
        max_tables_per_actor: 2,
        ..IngestLimits::default()
    };
    let capacity = 500;
    let mut store = ReplayStore::new(capacity, limits.clone());
    let (mut refused, mut stored) = (0u64, 0u64);
    for chunk in chunks {
        // Layout errors are refused before a view exists (counted by the service).
        let Ok(view) = ChunkView::from_proto(chunk) else { continue };
        match store.ingest(&Origin::Live, &view) {
            IngestOutcome::Stored { .. } => stored += 1,
            IngestOutcome::Rejected(r) => {
                prop_assert!(!r.field.is_empty() && !r.kind.is_empty());
                refused += 1;
            }
            IngestOutcome::Duplicate => {}
        }
        prop_assert!(store.tables().len() <= limits.max_tables);
        prop_assert!(store.pending_tables().count() <= limits.max_pending_tables);
        // One shape per env id, across tables and pending keys.
        let mut shapes = std::collections::HashMap::new();
        for table in store.tables() {
            let shape = (table.obs_dim(), table.act_dim());
            prop_assert_eq!(*shapes.entry(table.key().env_id.clone()).or_insert(shape), shape);
        }
        for table in store.tables() {
            prop_assert!(table.transitions() <= capacity + 64, "{} transitions", table.transitions());
            prop_assert!(
                limits.check(&table.key().env_id, table.key().dt_seconds(), 1, 1, 0).is_ok(),
                "{:?}",
                table.key()
            );
            for e in table.episodes() {
                prop_assert!(e.obs.iter().chain(&e.act).chain(&e.reward).all(|v| v.is_finite()));
            }
        }
    }
    let info = store.info();
    prop_assert!(info.actors.len() <= limits.max_actors);
    prop_assert_eq!(info.accepted_chunks, stored);
    let counted: u64 = store.rejected().values().sum();
    prop_assert_eq!(counted, refused, "every refusal counted under a reason");
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { failure_persistence: None, ..ProptestConfig::default() })]

    /// The iceoryx2 view: any header over any payload is a view with
    /// consistent blocks, or a layout error; never a panic.
    #[test]
    fn any_header_over_any_payload(
        obs_dim in any::<u32>(), act_dim in any::<u32>(), steps in any::<u32>(), flags in any::<u32>(),
        small in (0u32..8, 0u32..4, 0u32..8), use_small in any::<bool>(), record_bytes in prop_oneof![0u32..12, any::<u32>()],
        env in prop::collection::vec(any::<u8>(), ENV_ID_BYTES), payload in prop::collection::vec(float(), 0..256),
    ) {
        let (obs_dim, act_dim, steps) = if use_small { small } else { (obs_dim, act_dim, steps) };
        let header = ChunkHeader {
            schema_version: CHUNK_SCHEMA_VERSION, actor_id: 1, sequence: 0, episode_id: 0, first_step: 0, dt: 0.01,
            incarnation: 1, env_id: env.try_into().unwrap_or_else(|_| encode_env_id("pendulum").unwrap_or_default()),
            obs_dim, act_dim, step_count: steps, flags, record_bytes, reserved: 0,
        };
        if let Ok(view) = ChunkView::from_shm(&header, &payload) {
            let s = view.meta.step_count as usize;
            prop_assert_eq!(view.obs.len(), s * view.meta.obs_dim as usize);
            prop_assert_eq!(view.act.len(), s * view.meta.act_dim as usize);
            prop_assert_eq!(view.reward.len(), s);
            let record = view.episode_record.map_or(0, <[u8]>::len);
            prop_assert_eq!(record, record_bytes as usize);
            let total = view.obs.len() + view.act.len() + view.reward.len() + view.final_obs.map_or(0, <[f32]>::len)
                + stride_proto::chunk_layout::record_words(record);
            prop_assert_eq!(total, payload.len());
        }
    }

    /// Validation and the store behind it, on sequences of (mostly hostile) chunks.
    #[test]
    fn any_chunk_sequence_keeps_the_store_valid(chunks in prop::collection::vec(chunk(), 1..40)) {
        check_store(&chunks)?;
    }

    /// `Insert`'s wire form: arbitrary bytes decode to a chunk or an error;
    /// whatever decodes goes through the same checks.
    #[test]
    fn any_insert_bytes(bytes in prop::collection::vec(any::<u8>(), 0..512), good in chunk()) {
        let mut decoded = Vec::new();
        if let Ok(chunk) = Chunk::decode(bytes.as_slice()) {
            decoded.push(chunk);
        }
        // A valid encoding with bytes flipped in it.
        let mut encoded = good.encode_to_vec();
        for (i, b) in bytes.iter().enumerate().take(8) {
            if !encoded.is_empty() {
                let at = (usize::from(*b) * 31 + i) % encoded.len();
                encoded[at] ^= b;
            }
        }
        if let Ok(chunk) = Chunk::decode(encoded.as_slice()) {
            decoded.push(chunk);
        }
        check_store(&decoded)?;
    }

    /// The MCAP loader: any file, MCAP-looking or not, loads or is an error.
    #[test]
    fn any_dataset_file(bytes in prop::collection::vec(any::<u8>(), 0..2048), magic in any::<bool>(), cut in 0usize..4096) {
        let dir = tempfile::tempdir().map_err(|e| TestCaseError::fail(e.to_string()))?;
        let path = dir.path().join("fuzz.mcap");
        let mut content = if magic { b"\x89MCAP0\r\n".to_vec() } else { Vec::new() };
        content.extend(&bytes);
        std::fs::write(&path, &content).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let mut stats = LoadStats::default();
        let mut chunks = Vec::new();
        let _ = for_each_chunk(&path, &mut stats, |_, c| chunks.push(c.clone()));
        check_store(&chunks)?;
        // A real recording cut anywhere loads up to its last whole message.
        let real = recording();
        std::fs::write(&path, &real[..cut.min(real.len())]).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let mut stats = LoadStats::default();
        let mut loaded = 0u64;
        let _ = for_each_chunk(&path, &mut stats, |_, _| loaded += 1);
        prop_assert!(loaded <= 20);
    }
}

/// A small valid stride recording of 20 chunks, made once.
fn recording() -> Vec<u8> {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES
        .get_or_init(|| {
            let dir = tempfile::tempdir().expect("tempdir");
            let config = stride_replay::config::RecordConfig {
                dir: dir.path().to_owned(),
                compression: "none".into(),
                ..Default::default()
            };
            let recorder = stride_replay::recorder::Recorder::start(&config, "fuzz").expect("recorder");
            for seq in 0..20u64 {
                recorder
                    .record(Chunk {
                        schema_version: CHUNK_SCHEMA_VERSION,
                        incarnation: 1,
                        actor_id: 1,
                        sequence: seq,
                        first_step: seq * 4,
                        env_id: "pendulum".into(),
                        dt: 0.01,
                        obs_dim: 3,
                        act_dim: 1,
                        step_count: 4,
                        episode_start: seq == 0,
                        obs: vec![0.5; 12],
                        act: vec![0.1; 4],
                        reward: vec![1.0; 4],
                        ..Chunk::default()
                    })
                    .expect("record");
            }
            let stats = recorder.finish().expect("finish");
            std::fs::read(&stats.segments[0]).expect("segment")
        })
        .clone()
}
