//! Sampling from a sharded replay over loopback: four pendulum-shaped δt
//! tables (0.04 / 0.02 / 0.01 / 0.005 s, 100 episodes of 500 steps each)
//! placed on 1, 2 or 4 real replay servers (table `t` on shard `t mod k`),
//! and the learner's own batch feed (`stride_learner::shards`: one
//! `SampleStream` per shard, the shards' batches merged into 256-row
//! adaptive-N batches and decoded with the δt feature) draining them as fast
//! as it can. The rate is
//! merged rows per second, as the learner's update thread would receive them.
//!
//! All shards share this machine's cores, so the figure is the cost of
//! sharding (more streams, smaller batches per stream) rather than the gain of
//! spreading shards over hosts.

use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use stride_learner::LearnerConfig;
use stride_learner::metrics::LearnerStats;
use stride_learner::shards::{self, FeedContext};
use stride_policy::weights::DtFeature;
use stride_replay::ReplayConfig;
use stride_replay::config::RecordConfig;
use stride_replay::recorder::Recorder;

use super::local_replay::LocalReplay;
use super::machine::{CpuTicks, steal_since, unique_prefix};

const DTS: [f64; 4] = [0.04, 0.02, 0.01, 0.005];
const EPISODES_PER_TABLE: u64 = 100;
const STEPS: usize = 500;
const BATCH: u32 = 256;

/// One MCAP directory per table.
fn record_tables(root: &std::path::Path) -> anyhow::Result<Vec<std::path::PathBuf>> {
    let mut dirs = Vec::new();
    for (actor, dt) in (0u32..).zip(DTS) {
        let dir = root.join(format!("table-{actor}"));
        let recorder = Recorder::start(&RecordConfig { dir: dir.clone(), ..RecordConfig::default() }, "bench")?;
        for e in 0..EPISODES_PER_TABLE {
            recorder.record(stride_proto::synthetic::whole_episode("pendulum", actor, e, dt, (3, 1), STEPS))?;
        }
        recorder.finish()?;
        dirs.push(dir);
    }
    Ok(dirs)
}

/// Merged rows per second from `k` shards.
fn rows_per_second(tables: &[std::path::PathBuf], k: usize, seconds: f64) -> anyhow::Result<f64> {
    let mut replays = Vec::with_capacity(k);
    for shard in 0..k {
        let load = (0..tables.len()).filter(|t| t % k == shard).map(|t| format!("{}/*.mcap", tables[t].display()));
        let config = ReplayConfig { ingest_shm: false, load: load.collect(), ..ReplayConfig::default() };
        replays.push(LocalReplay::start(config)?);
    }
    let config = LearnerConfig {
        replay: replays.iter().map(|r| format!("http://{}", r.addr())).collect(),
        batch_size: BATCH,
        ..LearnerConfig::default()
    };
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::sync_channel(config.sampler.prefetch.max(1) as usize);
    let feed = runtime.block_on(async {
        let mut clients = shards::connect(&config, &stop).await?;
        let plan = shards::discover(&mut clients, &config, &stop).await?;
        let context = FeedContext {
            action_scale: config.action_scale,
            reward_transform: stride_learner::batch_decode::RewardTransform::IDENTITY,
            feature: Some(DtFeature::new(&plan.dts)),
            addresses: config.replay.clone(),
            shard_timeout: Duration::from_secs(10),
            stats: Arc::new(LearnerStats::new(&config.replay)),
            seed: config.seed,
        };
        anyhow::Ok(shards::spawn_feed(clients, &plan, context, tx, Arc::clone(&stop)).await?)
    })?;
    // Warm up, then count.
    for _ in 0..8 {
        rx.recv()??;
    }
    let (start, mut rows) = (Instant::now(), 0u64);
    while start.elapsed() < Duration::from_secs_f64(seconds) {
        let batch = rx.recv()??;
        anyhow::ensure!(batch.rows == BATCH as usize, "a merged batch of {} rows", batch.rows);
        rows += batch.rows as u64;
    }
    let rate = rows as f64 / start.elapsed().as_secs_f64();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    drop(rx);
    feed.abort();
    drop(runtime);
    for replay in replays {
        replay.stop()?;
    }
    Ok(rate)
}

/// The shard block of the report.
pub fn report(seconds: f64, out: &mut String) -> anyhow::Result<()> {
    let root = std::env::temp_dir().join(unique_prefix("shards").replace('/', "-"));
    let tables = record_tables(&root)?;
    let t = CpuTicks::now();
    let mut rates = Vec::new();
    for k in [1, 2, 4] {
        rates.push((k, rows_per_second(&tables, k, seconds)?));
    }
    let _ = std::fs::remove_dir_all(&root);
    let _ = writeln!(
        out,
        "\n| sharded replay, loopback: the learner's feed, {BATCH}-row adaptive-N batches over 4 δt tables | rows/s | vs 1 shard |\n|---|---|---|"
    );
    let base = rates[0].1;
    for (k, rate) in &rates {
        let _ = writeln!(out, "| {k} shard{} | {rate:.0} | {:.2}× |", if *k == 1 { "" } else { "s" }, rate / base);
    }
    let _ = writeln!(out, "steal during the shard benchmark: {}", steal_since(t));
    Ok(())
}
