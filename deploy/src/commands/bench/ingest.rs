//! Ingest over iceoryx2: 3 publisher threads (the actors' `ChunkPublisher`,
//! zero-loss QoS) send pre-built 64-step chunks of 8 floats per transition
//! (obs 6, act 1, reward 1) as fast as they can, to a real replay server's
//! ingest (validate, track sequences, store 3 tables, optionally record MCAP);
//! next to it, in the same run, a bare subscriber that only receives them.

use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use iceoryx2::prelude::*;
use stride_actor::{ChunkPublisher, PublisherSettings};
use stride_proto::chunk_channel::{ChannelNames, open_chunk_service};
use stride_proto::pb::Chunk;
use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkView};
use stride_replay::ReplayConfig;
use stride_replay::config::RecordConfig;

use super::local_replay::LocalReplay;
use super::machine::{CpuTicks, steal_since, unique_prefix};

const CHUNK_STEPS: u32 = 64;
const BENCH_OBS: u32 = 6;
const BENCH_ACT: u32 = 1;
const PUBLISHERS: u32 = 3;

fn bench_chunk(actor: u32, seq: u64, dt: f64) -> Chunk {
    let s = CHUNK_STEPS as usize;
    let ends = seq % 8 == 7;
    Chunk {
        schema_version: CHUNK_SCHEMA_VERSION,
        incarnation: 1,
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
        // Every episode's first chunk carries its record, as actors send them.
        episode_record: if seq.is_multiple_of(8) {
            stride_proto::synthetic::episode_record("bench", actor, seq / 8, dt).to_json().unwrap_or_default()
        } else {
            Vec::new()
        },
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

fn join(threads: Vec<std::thread::JoinHandle<anyhow::Result<u64>>>) -> anyhow::Result<()> {
    for t in threads {
        t.join().map_err(|_| anyhow::anyhow!("publisher panicked"))??;
    }
    Ok(())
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
    join(threads)?;
    Ok(received as f64 / elapsed.max(1e-9))
}

/// Transitions per second stored by a replay server's iceoryx2 ingest, read
/// from its `Info` (`inserted_transitions`), and the tables it made.
fn replay_ingest(seconds: f64, compression: Option<&str>) -> anyhow::Result<(f64, usize)> {
    let prefix = unique_prefix("ingest");
    let record_dir = std::env::temp_dir().join(prefix.replace('/', "-"));
    let config = ReplayConfig {
        service_prefix: prefix.clone(),
        ingest_shm: true,
        capacity_per_table: 20_000_000,
        min_size: 1,
        record: compression.map(|c| RecordConfig {
            dir: record_dir.clone(),
            segment_bytes: 1 << 30,
            compression: c.into(),
            ..RecordConfig::default()
        }),
        ..ReplayConfig::default()
    };
    let mut replay = LocalReplay::start(config)?;
    let stop = Arc::new(AtomicBool::new(false));
    let threads = publishers(&prefix, &stop, true);
    // Start timing at the first stored transition.
    let wait_start = Instant::now();
    while replay.info()?.inserted_transitions == 0 && wait_start.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(1));
    }
    let (t0, n0) = (Instant::now(), replay.info()?.inserted_transitions);
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let (t1, n1) = (Instant::now(), replay.info()?.inserted_transitions);
    stop.store(true, Ordering::Relaxed);
    join(threads)?;
    let info = replay.stop()?.info;
    let _ = std::fs::remove_dir_all(&record_dir);
    let rejected: u64 = info.rejected.iter().map(|r| r.count).sum();
    anyhow::ensure!(rejected == 0, "bench chunks were rejected: {:?}", info.rejected);
    Ok(((n1 - n0) as f64 / (t1 - t0).as_secs_f64(), info.tables.len()))
}

/// The ingest block of the report.
pub fn report(seconds: f64, out: &mut String) -> anyhow::Result<()> {
    let t = CpuTicks::now();
    let bare = bare_pubsub(seconds)?;
    let (ingest, tables) = replay_ingest(seconds, None)?;
    let (recorded_none, _) = replay_ingest(seconds, Some("none"))?;
    let (recorded_zstd, _) = replay_ingest(seconds, Some("zstd"))?;
    let _ = writeln!(
        out,
        "\n| ingest, {PUBLISHERS} publishers, 64-step chunks, 8 floats/transition | transitions/s |\n|---|---|"
    );
    let _ = writeln!(out, "| bare iceoryx2 pub/sub (receive only) | {bare:.0} |");
    let _ = writeln!(out, "| replay ingest (validate + store, {tables} tables) | {ingest:.0} |");
    let _ = writeln!(out, "| ratio (target ≥ 50 %) | {:.1} % |", 100.0 * ingest / bare);
    let _ = writeln!(out, "| replay ingest + MCAP recording, uncompressed | {recorded_none:.0} |");
    let _ = writeln!(out, "| replay ingest + MCAP recording, zstd | {recorded_zstd:.0} |");
    let _ = writeln!(out, "steal during ingest benchmarks: {}", steal_since(t));
    Ok(())
}
