//! Adaptive-N sampling over loopback gRPC: a real replay server serving
//! 3 tables × 200 episodes of 500 pendulum steps, recorded to MCAP by the
//! replay's own `Recorder` and loaded back (as an offline learner would use
//! it); 256-row batches, unary `Sample` and `SampleStream`.

use std::fmt::Write as _;
use std::time::{Duration, Instant};

use anyhow::Context;
use stride_proto::pb::{self, Chunk};
use stride_replay::ReplayConfig;
use stride_replay::config::RecordConfig;
use stride_replay::recorder::Recorder;
use tokio_stream::StreamExt as _;

use super::local_replay::LocalReplay;
use super::machine::{CpuTicks, steal_since, unique_prefix};

const EPISODES_PER_TABLE: u64 = 200;
const STEPS: usize = 500;

/// One 500-step pendulum-shaped episode (obs 3, act 1) as one chunk.
fn episode(actor: u32, episode: u64, dt: f64) -> Chunk {
    stride_proto::synthetic::whole_episode("pendulum", actor, episode, dt, (3, 1), STEPS)
}

/// Rows per second: unary `Sample`, then `SampleStream` (prefetch 8).
fn sample_grpc(seconds: f64) -> anyhow::Result<(f64, f64)> {
    let dir = std::env::temp_dir().join(unique_prefix("sample").replace('/', "-"));
    let recorder = Recorder::start(&RecordConfig { dir: dir.clone(), ..RecordConfig::default() }, "bench")?;
    for (actor, dt) in (0u32..).zip([0.02, 0.01, 0.005]) {
        for e in 0..EPISODES_PER_TABLE {
            recorder.record(episode(actor, e, dt))?;
        }
    }
    recorder.finish()?;
    let config =
        ReplayConfig { ingest_shm: false, load: vec![format!("{}/*.mcap", dir.display())], ..ReplayConfig::default() };
    let mut replay = LocalReplay::start(config)?;
    let window = Duration::from_secs_f64(seconds);
    let rates = replay.with_client(async |client| {
        let request =
            pb::SampleRequest { batch_size: 256, mode: pb::SampleMode::Adaptive as i32, ..Default::default() };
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
        anyhow::Ok((unary, rows as f64 / start.elapsed().as_secs_f64()))
    });
    let stopped = replay.stop();
    let _ = std::fs::remove_dir_all(&dir);
    let loaded = stopped?.loaded;
    anyhow::ensure!(loaded.chunks == 3 * EPISODES_PER_TABLE, "loaded {loaded:?}");
    rates
}

/// The sampling block of the report.
pub fn report(seconds: f64, out: &mut String) -> anyhow::Result<()> {
    let t = CpuTicks::now();
    let (unary, streamed) = sample_grpc(seconds)?;
    let _ = writeln!(out, "\n| adaptive-N sampling over loopback gRPC, 256 rows | transitions/s |\n|---|---|");
    let _ = writeln!(out, "| unary `Sample` | {unary:.0} |");
    let _ = writeln!(out, "| `SampleStream` (prefetch 8) | {streamed:.0} |");
    let _ = writeln!(out, "steal during sampling benchmarks: {}", steal_since(t));
    Ok(())
}
