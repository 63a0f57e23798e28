//! `stride bench`: the data-plane benchmarks of `docs/BENCHMARKS.md`.
//!
//! - ingest: 3 publisher threads send 64-step chunks of 8 floats per transition
//!   (obs 6, act 1, reward 1) over iceoryx2 with the replay's zero-loss QoS; the
//!   replay's real ingest stores them. Next to it, in the same run, a bare
//!   subscriber that only receives the same chunks.
//! - sample: adaptive-N batches of 256 rows over loopback gRPC from a real
//!   replay server, unary and streamed.
//! - memory: bytes held per stored pendulum transition against the raw payload.
//!
//! Measurements are wall-clock over `--seconds`; the report states the machine's
//! CPU count and the CPU steal seen during the run (the machine is shared).

use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use iceoryx2::prelude::*;
use stride_actor::{ChunkPublisher, PublisherSettings};
use stride_proto::chunk_channel::{ChannelNames, open_chunk_service};
use stride_proto::pb::{self, Chunk, replay_service_client::ReplayServiceClient};
use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkView};
use stride_replay::core::ReplayCore;
use stride_replay::rate_limiter::RateLimiter;
use stride_replay::shm_ingest::ShmIngest;
use stride_replay::{Origin, ReplayConfig, ReplayStore, SampleLimits};
use tokio_stream::StreamExt;

use crate::cli::{BenchArgs, BenchKind};
use crate::commands::emit;

const CHUNK_STEPS: u32 = 64;
const BENCH_OBS: u32 = 6;
const BENCH_ACT: u32 = 1;
const PUBLISHERS: u32 = 3;

/// Steal ticks and total ticks from /proc/stat, for the steal share of a run.
fn cpu_ticks() -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let line = stat.lines().next()?;
    let fields: Vec<u64> = line.split_whitespace().skip(1).filter_map(|f| f.parse().ok()).collect();
    Some((*fields.get(7)?, fields.iter().take(8).sum()))
}

fn steal_since(start: Option<(u64, u64)>) -> String {
    match (start, cpu_ticks()) {
        (Some((s0, t0)), Some((s1, t1))) if t1 > t0 => {
            format!("{:.1} %", 100.0 * (s1 - s0) as f64 / (t1 - t0) as f64)
        }
        _ => "n/a".into(),
    }
}

fn bench_chunk(actor: u32, seq: u64, dt: f64) -> Chunk {
    let s = CHUNK_STEPS as usize;
    let ends = seq % 8 == 7;
    Chunk {
        schema_version: CHUNK_SCHEMA_VERSION,
        actor_id: actor,
        sequence: seq,
        episode_id: seq / 8,
        first_step: (seq % 8) * u64::from(CHUNK_STEPS),
        env_id: "bench".into(),
        dt,
        obs_dim: BENCH_OBS,
        act_dim: BENCH_ACT,
        step_count: CHUNK_STEPS,
        episode_start: seq.is_multiple_of(8),
        terminal: false,
        truncated: ends,
        obs: (0..s * BENCH_OBS as usize).map(|i| (i % 97) as f32 * 0.01).collect(),
        act: vec![0.1; s],
        reward: vec![0.5; s],
        final_obs: if ends { vec![0.0; BENCH_OBS as usize] } else { vec![] },
    }
}

/// Publishes pre-built chunks from `PUBLISHERS` threads until `stop`.
/// `await_receipt`: wait for the replay's receipt of the last chunk before the
/// publisher is dropped (a bare subscriber sends none).
fn publishers(
    prefix: &str,
    stop: &Arc<AtomicBool>,
    await_receipt: bool,
) -> Vec<std::thread::JoinHandle<anyhow::Result<u64>>> {
    (0..PUBLISHERS)
        .map(|actor| {
            let prefix = prefix.to_owned();
            let stop = Arc::clone(stop);
            std::thread::spawn(move || {
                let dt = [0.02, 0.01, 0.005][actor as usize % 3];
                let chunks: Vec<Chunk> = (0..8).map(|seq| bench_chunk(actor, seq, dt)).collect();
                let mut publisher = ChunkPublisher::new(&PublisherSettings {
                    actor_id: actor,
                    service_prefix: prefix,
                    max_payload_len: (CHUNK_STEPS * (BENCH_OBS + BENCH_ACT + 1) + BENCH_OBS) as usize,
                    notify_interval: Duration::from_millis(1),
                })?;
                // The bare subscriber sends no receipts: keep no copies for re-sending.
                publisher.set_keep_unconfirmed(await_receipt);
                publisher.wait_for_subscriber(Duration::from_secs(10), &stop)?;
                let mut seq = 0u64;
                let mut payload = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    let template = &chunks[(seq % 8) as usize];
                    let view = ChunkView::from_proto(template)?;
                    let mut header = view.header().context("env id fits")?;
                    header.sequence = seq;
                    header.episode_id = seq / 8;
                    view.write_payload(&mut payload);
                    publisher.publish_raw(&header, &payload)?;
                    seq += 1;
                }
                if await_receipt {
                    publisher.wait_for_receipt(Duration::from_secs(10), &AtomicBool::new(false))?;
                }
                Ok(seq * u64::from(CHUNK_STEPS))
            })
        })
        .collect()
}

fn unique_prefix(kind: &str) -> String {
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
    format!("stride/bench-{kind}-{}-{nanos}", std::process::id())
}

/// Transitions per second received by a bare subscriber.
fn bare_pubsub(seconds: f64) -> anyhow::Result<f64> {
    let prefix = unique_prefix("bare");
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let service = open_chunk_service(&node, &ChannelNames::new(&prefix))?;
    let subscriber = service.subscriber_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let threads = publishers(&prefix, &stop, false);
    let mut received = 0u64;
    let mut started = None;
    let deadline = Instant::now() + Duration::from_secs_f64(seconds + 10.0);
    while Instant::now() < deadline {
        match subscriber.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            Some(sample) => {
                let start = *started.get_or_insert_with(Instant::now);
                received += u64::from(sample.user_header().step_count);
                if start.elapsed().as_secs_f64() >= seconds {
                    break;
                }
            }
            None => std::hint::spin_loop(),
        }
    }
    let elapsed = started.map_or(0.0, |s| s.elapsed().as_secs_f64());
    stop.store(true, Ordering::Relaxed);
    // Keep draining so blocked publishers can see the stop flag.
    while threads.iter().any(|t| !t.is_finished()) {
        while let Ok(Some(_)) = subscriber.receive() {}
        std::thread::yield_now();
    }
    for t in threads {
        t.join().map_err(|_| anyhow::anyhow!("publisher panicked"))??;
    }
    Ok(received as f64 / elapsed.max(1e-9))
}

/// Transitions per second stored by the replay's iceoryx2 ingest.
fn replay_ingest(seconds: f64, record: Option<&str>) -> anyhow::Result<(f64, usize)> {
    let prefix = unique_prefix("ingest");
    let limits = SampleLimits { max_batch_size: 65536, max_n: 256, min_size: 1 };
    let core = Arc::new(ReplayCore::new(
        ReplayStore::new(20_000_000, stride_replay::ingest_limits::IngestLimits::default()),
        RateLimiter::new(None, 1),
        limits,
    ));
    let record_dir = std::env::temp_dir().join(prefix.replace('/', "-"));
    if let Some(compression) = record {
        let config = stride_replay::config::RecordConfig {
            dir: record_dir.clone(),
            segment_bytes: 1 << 30,
            compression: compression.into(),
            ..Default::default()
        };
        core.set_recorder(stride_replay::recorder::Recorder::start(&config, "bench")?);
    }
    let ingest = ShmIngest::start(Arc::clone(&core), &prefix, Duration::from_millis(20))?;
    let stop = Arc::new(AtomicBool::new(false));
    let threads = publishers(&prefix, &stop, true);
    // Start timing at the first stored transition.
    let wait_start = Instant::now();
    while core.store.read().inserted_transitions() == 0 && wait_start.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(1));
    }
    let (t0, n0) = (Instant::now(), core.store.read().inserted_transitions());
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let (t1, n1) = (Instant::now(), core.store.read().inserted_transitions());
    stop.store(true, Ordering::Relaxed);
    for t in threads {
        t.join().map_err(|_| anyhow::anyhow!("publisher panicked"))??;
    }
    core.shutdown.store(true, Ordering::Relaxed);
    ingest.join();
    if let Some(recorder) = core.take_recorder() {
        recorder.finish()?;
        let _ = std::fs::remove_dir_all(&record_dir);
    }
    let rejected: u64 = core.store.read().rejected().values().sum();
    anyhow::ensure!(rejected == 0, "bench chunks were rejected: {:?}", core.store.read().rejected());
    let tables = core.store.read().tables().len();
    Ok(((n1 - n0) as f64 / (t1 - t0).as_secs_f64(), tables))
}

/// A store of pendulum-shaped episodes: 3 tables, 500-step episodes.
fn pendulum_store(episodes_per_table: u64) -> ReplayStore {
    let mut store = ReplayStore::new(u64::MAX, stride_replay::ingest_limits::IngestLimits::default());
    for (actor, dt) in [(0u32, 0.02), (1, 0.01), (2, 0.005)] {
        for episode in 0..episodes_per_table {
            let steps = 500usize;
            let chunk = Chunk {
                schema_version: CHUNK_SCHEMA_VERSION,
                actor_id: actor,
                sequence: episode,
                episode_id: episode,
                env_id: "pendulum".into(),
                dt,
                obs_dim: 3,
                act_dim: 1,
                step_count: steps as u32,
                episode_start: true,
                truncated: true,
                obs: (0..steps * 3).map(|i| (i % 7) as f32).collect(),
                act: vec![0.5; steps],
                reward: (0..steps).map(|i| if i % 3 == 0 { 1.0 } else { 0.0 }).collect(),
                final_obs: vec![1.0, 0.0, 0.0],
                ..Chunk::default()
            };
            store.ingest(&Origin::Live, &ChunkView::from_proto(&chunk).expect("valid bench chunk"));
        }
    }
    store
}

/// The same tensor as packed `repeated float` (the alternative wire format).
#[derive(Clone, PartialEq, prost::Message)]
struct PackedTensor {
    #[prost(uint32, repeated, tag = "1")]
    shape: Vec<u32>,
    #[prost(float, repeated, tag = "2")]
    data: Vec<f32>,
}

/// Encode + decode time per 256-row pendulum batch: tensors as little-endian
/// bytes (what stride uses) against packed repeated floats.
fn wire_format(seconds: f64) -> anyhow::Result<(f64, f64)> {
    use prost::Message as _;
    let store = pendulum_store(20);
    let request = pb::SampleRequest {
        batch_size: 256,
        mode: pb::SampleMode::Adaptive as i32,
        seed: Some(1),
        ..Default::default()
    };
    let limits = SampleLimits { max_batch_size: 256, max_n: 16, min_size: 1 };
    let plan = stride_replay::SampleSpec::from_request(&request, &limits)?
        .plan(&store, &limits)
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut buffers = stride_replay::BatchBuffers::default();
    let mut rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(1);
    stride_replay::sample_into(&store, &plan, &mut rng, &mut buffers)?;
    let columns: Vec<(Vec<u32>, &[f32])> = vec![
        (vec![256, 3], &buffers.obs),
        (vec![256, 1], &buffers.act),
        (vec![256], &buffers.reward),
        (vec![256], &buffers.discount),
        (vec![256, 3], &buffers.next_obs),
        (vec![256, 1], &buffers.next_act),
        (vec![256], &buffers.next_act_valid),
        (vec![256], &buffers.dt),
        (vec![256], &buffers.gamma),
    ];
    let time = |f: &mut dyn FnMut() -> anyhow::Result<()>| -> anyhow::Result<f64> {
        let start = Instant::now();
        let mut iterations = 0u64;
        while start.elapsed().as_secs_f64() < seconds / 4.0 {
            f()?;
            iterations += 1;
        }
        Ok(start.elapsed().as_secs_f64() * 1e6 / iterations as f64)
    };
    // Both variants carry the same nine f32 columns (provenance fields are
    // identical in both formats and left out).
    let bytes_us = time(&mut || {
        let mut encoded = Vec::new();
        for (shape, data) in &columns {
            stride_proto::tensor::from_f32(shape, data).encode_length_delimited(&mut encoded)?;
        }
        let mut cursor = encoded.as_slice();
        while !cursor.is_empty() {
            let t = pb::Tensor::decode_length_delimited(&mut cursor)?;
            std::hint::black_box(stride_proto::tensor::to_f32("t", &t)?);
        }
        Ok(())
    })?;
    let packed_us = time(&mut || {
        let mut encoded = Vec::new();
        for (shape, data) in &columns {
            PackedTensor { shape: shape.clone(), data: data.to_vec() }.encode_length_delimited(&mut encoded)?;
        }
        let mut cursor = encoded.as_slice();
        while !cursor.is_empty() {
            std::hint::black_box(PackedTensor::decode_length_delimited(&mut cursor)?);
        }
        Ok(())
    })?;
    Ok((bytes_us, packed_us))
}

/// CQL updates per second on a fixed random batch (obs 4, act 1, batch 256,
/// 10 actions per CQL set), after 10 warm-up updates; the critics on two
/// threads or (as in an experiment, one learner per core) on one.
fn learner_updates(hidden: usize, seconds: f64, parallel_critics: bool) -> f64 {
    use rand::Rng as _;
    use stride_learner::cql::{Batch, Cql, CqlConfig};
    let (od, ad, rows) = (4usize, 1usize, 256usize);
    let mut rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(0);
    let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-0.9f32..0.9)).collect() };
    let (obs, act, reward, next_obs, next_act) = (v(rows * od), v(rows * ad), v(rows), v(rows * od), v(rows * ad));
    let discount = vec![0.99f32; rows];
    let valid = vec![1.0f32; rows];
    let batch = Batch {
        rows,
        obs: &obs,
        act: &act,
        reward: &reward,
        discount: &discount,
        next_obs: &next_obs,
        next_act: &next_act,
        next_act_valid: &valid,
    };
    let mut cql = Cql::new(CqlConfig { parallel_critics, ..CqlConfig::paper(od, ad, vec![hidden, hidden]) });
    for _ in 0..10 {
        cql.update(&batch);
    }
    let start = Instant::now();
    let mut updates = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        cql.update(&batch);
        updates += 1;
    }
    updates as f64 / start.elapsed().as_secs_f64()
}

/// GFLOP/s of the learner's GEMM on the shape that dominates a 256-256 update
/// (7936 × 256 · 256 × 256: the critics' second layer over B·31 rows).
fn gemm_gflops(seconds: f64) -> f64 {
    use stride_policy::gemm::{Mat, gemm};
    let (m, k, n) = (7936usize, 256usize, 256usize);
    let a: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.01).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i % 7) as f32 * 0.01).collect();
    let mut c = vec![0.0f32; m * n];
    let start = Instant::now();
    let mut calls = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        gemm(1.0, Mat::new(&a, m, k), Mat::new(&b, k, n), 0.0, &mut c);
        calls += 1;
    }
    std::hint::black_box(&c);
    2.0 * (m * k * n) as f64 * calls as f64 / start.elapsed().as_secs_f64() / 1e9
}

/// p50 µs, p99 µs, requests/s.
type Latency = (f64, f64, f64);

/// p50, p99 (µs) and sequential requests/s of `call` over `n` calls.
async fn latencies<F, Fut>(n: usize, mut call: F) -> anyhow::Result<Latency>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<()>>,
{
    for _ in 0..n / 10 {
        call().await?;
    }
    let mut us = Vec::with_capacity(n);
    let start = Instant::now();
    for _ in 0..n {
        let t = Instant::now();
        call().await?;
        us.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let rate = n as f64 / start.elapsed().as_secs_f64();
    us.sort_by(f64::total_cmp);
    Ok((us[n / 2], us[(n * 99) / 100], rate))
}

/// `Act` (one pendulum observation, 256-256 policy with the δt feature) against
/// the gRPC health `Check` of the same server as the bare unary ping.
fn act_latency(calls: usize) -> anyhow::Result<(Latency, Latency)> {
    use stride_learner::policy_service::{PolicyGrpc, PolicyHub};
    use stride_policy::weights::{DtFeature, PolicyWeights};
    use stride_proto::pb::ActRequest;
    use stride_proto::pb::policy_service_client::PolicyServiceClient;
    use stride_proto::pb::policy_service_server::PolicyServiceServer;
    use stride_proto::tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    runtime.block_on(async {
        let cql = stride_learner::cql::Cql::new(stride_learner::cql::CqlConfig::paper(4, 1, vec![256, 256]));
        let hub = Arc::new(PolicyHub::default());
        hub.publish(PolicyWeights {
            net: cql.policy.clone(),
            head: cql.head,
            obs_dim: 3,
            dt: Some(DtFeature::new(&[0.02, 0.01, 0.005])),
            action_scale: 2.0,
            version: 1,
            step: 0,
        })?;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let (_reporter, health) = stride_proto::tonic_health::server::health_reporter();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(
            stride_proto::tonic::transport::Server::builder()
                .add_service(health)
                .add_service(PolicyServiceServer::new(PolicyGrpc::new(hub)))
                .serve_with_incoming_shutdown(
                    stride_proto::tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
                    async {
                        let _ = stop_rx.await;
                    },
                ),
        );
        let channel = stride_proto::tonic::transport::Channel::from_shared(format!("http://{addr}"))?.connect().await?;
        let health_client = HealthClient::new(channel.clone());
        let policy = PolicyServiceClient::new(channel);
        let ping = latencies(calls, || {
            let mut c = health_client.clone();
            async move {
                c.check(HealthCheckRequest { service: String::new() }).await?;
                Ok(())
            }
        })
        .await?;
        let act = latencies(calls, || {
            let mut c = policy.clone();
            async move {
                c.act(ActRequest { obs: vec![1.0, 0.0, 0.3], dt: 0.01, deterministic: true, seed: None }).await?;
                Ok(())
            }
        })
        .await?;
        drop(health_client);
        drop(policy);
        let _ = stop_tx.send(());
        let _ = server.await;
        anyhow::Ok((ping, act))
    })
}

fn memory() -> (f64, f64) {
    let store = pendulum_store(400);
    let transitions: u64 = store.tables().iter().map(|t| t.transitions()).sum();
    let raw = (3 + 1 + 1) as f64 * 4.0;
    (store.memory_bytes() as f64 / transitions as f64, raw)
}

/// Rows per second over loopback gRPC: unary Sample and SampleStream.
fn sample_grpc(seconds: f64) -> anyhow::Result<(f64, f64)> {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    runtime.block_on(async {
        let dir = std::env::temp_dir().join(unique_prefix("sample").replace('/', "-"));
        std::fs::create_dir_all(&dir)?;
        // Serve a recorded dataset, like an offline learner would see it.
        let store = pendulum_store(200);
        let path = dir.join("bench.mcap");
        write_store_mcap(&store, &path)?;
        let config = ReplayConfig {
            listen: "127.0.0.1:0".into(),
            ingest_shm: false,
            load: vec![path.display().to_string()],
            ..ReplayConfig::default()
        };
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
        let server = tokio::spawn(stride_replay::run(
            config,
            listener,
            move |_| {
                let _ = ready_tx.send(());
            },
            async {
                let _ = stop_rx.await;
            },
        ));
        ready_rx.await.context("replay did not start")?;
        let mut client = ReplayServiceClient::connect(format!("http://{addr}")).await?;
        let request =
            pb::SampleRequest { batch_size: 256, mode: pb::SampleMode::Adaptive as i32, ..Default::default() };
        let window = Duration::from_secs_f64(seconds);
        let start = Instant::now();
        let mut rows = 0u64;
        while start.elapsed() < window {
            rows += u64::from(client.sample(request.clone()).await?.into_inner().reward.map_or(0, |t| t.shape[0]));
        }
        let unary = rows as f64 / start.elapsed().as_secs_f64();
        let mut stream = client.sample_stream(pb::SampleRequest { prefetch: 8, ..request }).await?.into_inner();
        let start = Instant::now();
        let mut rows = 0u64;
        while start.elapsed() < window {
            let batch = stream.next().await.context("stream ended")??;
            rows += u64::from(batch.reward.map_or(0, |t| t.shape[0]));
        }
        let streamed = rows as f64 / start.elapsed().as_secs_f64();
        drop(stream);
        let _ = stop_tx.send(());
        server.await??;
        let _ = std::fs::remove_dir_all(&dir);
        anyhow::Ok((unary, streamed))
    })
}

fn write_store_mcap(store: &ReplayStore, path: &std::path::Path) -> anyhow::Result<()> {
    use prost::Message as _;
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut writer = mcap::Writer::new(file)?;
    let schema = writer.add_schema(stride_proto::CHUNK_MESSAGE_NAME, "protobuf", stride_proto::FILE_DESCRIPTOR_SET)?;
    let channel = writer.add_channel(schema, "/stride/bench", "protobuf", &Default::default())?;
    let mut seq = 0u32;
    for table in store.tables() {
        for e in table.episodes() {
            let chunk = Chunk {
                schema_version: CHUNK_SCHEMA_VERSION,
                actor_id: e.actor_id,
                sequence: e.episode_id,
                episode_id: e.episode_id,
                env_id: table.key().env_id.clone(),
                dt: table.key().dt,
                obs_dim: table.obs_dim() as u32,
                act_dim: table.act_dim() as u32,
                step_count: e.steps() as u32,
                episode_start: true,
                truncated: true,
                obs: e.obs[..e.steps() * table.obs_dim()].to_vec(),
                act: e.act.clone(),
                reward: e.reward.clone(),
                final_obs: e.obs[e.steps() * table.obs_dim()..].to_vec(),
                ..Chunk::default()
            };
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: seq,
                log_time: u64::from(seq),
                publish_time: u64::from(seq),
            };
            writer.write_to_known_channel(&header, &chunk.encode_to_vec())?;
            seq += 1;
        }
    }
    writer.finish()?;
    Ok(())
}

/// Runs the selected benchmarks and prints a Markdown report.
pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    let mut report = String::new();
    let which = clap::ValueEnum::to_possible_value(&args.which).map(|v| v.get_name().to_owned()).unwrap_or_default();
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    // Which cargo profile built this binary: the README's `cargo run` is the
    // dev profile (optimised, with this workspace's debug assertions).
    let profile = if cfg!(debug_assertions) { "dev profile" } else { "release profile" };
    let _ = writeln!(
        report,
        "machine: {cpus} CPUs ({model}); command: `stride bench {which} --seconds {}` ({profile} build)",
        args.seconds
    );
    let all = args.which == BenchKind::All;
    if all || args.which == BenchKind::Ingest {
        let t = cpu_ticks();
        let bare = bare_pubsub(args.seconds)?;
        let (ingest, tables) = replay_ingest(args.seconds, None)?;
        let (recorded_none, _) = replay_ingest(args.seconds, Some("none"))?;
        let (recorded_zstd, _) = replay_ingest(args.seconds, Some("zstd"))?;
        let _ = writeln!(
            report,
            "\n| ingest, {PUBLISHERS} publishers, 64-step chunks, 8 floats/transition | transitions/s |\n|---|---|"
        );
        let _ = writeln!(report, "| bare iceoryx2 pub/sub (receive only) | {bare:.0} |");
        let _ = writeln!(report, "| replay ingest (validate + store, {tables} tables) | {ingest:.0} |");
        let _ = writeln!(report, "| ratio (target ≥ 50 %) | {:.1} % |", 100.0 * ingest / bare);
        let _ = writeln!(report, "| replay ingest + MCAP recording, uncompressed | {recorded_none:.0} |");
        let _ = writeln!(report, "| replay ingest + MCAP recording, zstd | {recorded_zstd:.0} |");
        let _ = writeln!(report, "steal during ingest benchmarks: {}", steal_since(t));
    }
    if all || args.which == BenchKind::Sample {
        let t = cpu_ticks();
        let (unary, streamed) = sample_grpc(args.seconds)?;
        let _ = writeln!(report, "\n| adaptive-N sampling over loopback gRPC, 256 rows | transitions/s |\n|---|---|");
        let _ = writeln!(report, "| unary `Sample` | {unary:.0} |");
        let _ = writeln!(report, "| `SampleStream` (prefetch 8) | {streamed:.0} |");
        let _ = writeln!(report, "steal during sampling benchmarks: {}", steal_since(t));
    }
    if all || args.which == BenchKind::Sample {
        let (bytes_us, packed_us) = wire_format(args.seconds)?;
        let _ =
            writeln!(report, "\n| wire format, 256-row pendulum batch, encode + decode | µs per batch |\n|---|---|");
        let _ = writeln!(report, "| f32 little-endian `bytes` tensors (used) | {bytes_us:.1} |");
        let _ = writeln!(report, "| packed `repeated float` | {packed_us:.1} |");
    }
    if all || args.which == BenchKind::Memory {
        let (per, raw) = memory();
        let _ =
            writeln!(report, "\n| memory, pendulum (obs 3, act 1), 500-step episodes | bytes/transition |\n|---|---|");
        let _ = writeln!(report, "| raw payload (obs + act + reward, f32) | {raw:.1} |");
        let _ = writeln!(report, "| stored (columns, final obs, bookkeeping) | {per:.2} |");
    }
    if all || args.which == BenchKind::Learner {
        let t = cpu_ticks();
        // STRIDE_BENCH_HIDDEN=64 (or 256) runs one size only, for profiling.
        let only: Option<usize> = std::env::var("STRIDE_BENCH_HIDDEN").ok().and_then(|v| v.parse().ok());
        let big = if only.is_none_or(|h| h == 256) { learner_updates(256, args.seconds, true) } else { f64::NAN };
        let small = if only.is_none_or(|h| h == 64) { learner_updates(64, args.seconds, true) } else { f64::NAN };
        let small_one = if only.is_none_or(|h| h == 64) { learner_updates(64, args.seconds, false) } else { f64::NAN };
        let gflops = gemm_gflops(args.seconds.min(3.0));
        let _ = writeln!(report, "\n| CQL update, obs 4, act 1, batch 256, 10 CQL actions | updates/s |\n|---|---|");
        let _ = writeln!(report, "| 256-256 (bar ≥ 24) | {big:.1} |");
        let _ = writeln!(report, "| 64-64 (bar ≥ 200) | {small:.1} |");
        let _ = writeln!(report, "| 64-64, critics on one thread (an experiment's learner) | {small_one:.1} |");
        let _ = writeln!(report, "GEMM 7936×256·256×256, one thread: {gflops:.1} GFLOP/s");
        let _ = writeln!(report, "steal during learner benchmarks: {}", steal_since(t));
    }
    if all || args.which == BenchKind::Act {
        let t = cpu_ticks();
        let ((ping50, ping99, ping_rate), (act50, act99, act_rate)) = act_latency(5000)?;
        let _ = writeln!(
            report,
            "\n| unary gRPC over loopback, sequential | p50 µs | p99 µs | requests/s |\n|---|---|---|---|"
        );
        let _ = writeln!(report, "| bare ping (health `Check`) | {ping50:.0} | {ping99:.0} | {ping_rate:.0} |");
        let _ = writeln!(
            report,
            "| `Act`, 1 pendulum observation, 256-256 policy | {act50:.0} | {act99:.0} | {act_rate:.0} |"
        );
        let _ = writeln!(report, "Act p50 / ping p50 = {:.2} (target ≤ 1.5); steal {}", act50 / ping50, steal_since(t));
    }
    if let Some(path) = &args.out {
        std::fs::write(path, &report).with_context(|| format!("writing {}", path.display()))?;
    }
    emit(&report)
}
