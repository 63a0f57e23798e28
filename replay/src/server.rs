//! `run`: the replay service from config to shutdown.
//!
//! Order matters: datasets load before the server reports SERVING, recording and
//! iceoryx2 ingest start before it too, and on shutdown ingest stops before the
//! recorder finishes, so every stored chunk is in a closed MCAP segment.
//!
//! # Layout
//! - [`run`] — start everything, serve until `shutdown`, stop in order.
//! - [`ReplayReport`] — what the run did.

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use stride_proto::ChunkView;
use stride_proto::pb::replay_service_server::ReplayServiceServer;
use tokio::net::TcpListener;
use tracing::{info, warn};

use crate::config::ReplayConfig;
use crate::core::ReplayCore;
use crate::dataset::{self, LoadStats};
use crate::error::{ReplayError, Result};
use crate::grpc::ReplayGrpc;
use crate::rate_limiter::RateLimiter;
use crate::recorder::{RecordStats, Recorder};
use crate::segment_repair;
use crate::shm_ingest::ShmIngest;
use crate::store::{Origin, ReplayStore};
use crate::validation::Rejection;
use stride_proto::sample_plan::SampleLimits;

/// How long open gRPC connections may take to close after shutdown.
const SHUTDOWN_GRACE: std::time::Duration = std::time::Duration::from_secs(2);

/// What a replay run did.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    /// Datasets loaded at start.
    pub loaded: LoadStats,
    /// MCAP written.
    pub recorded: RecordStats,
    /// Final info snapshot.
    pub info: stride_proto::pb::ReplayInfo,
}

/// A fresh id for this run's recording (names its segments).
pub fn new_run_id() -> String {
    let ms = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis()).unwrap_or(0);
    format!("run-{ms}-{}", std::process::id())
}

/// Reads back the segments of earlier runs in `dir` as live data, so tables
/// and every actor's sequence state are as they were (a segment cut by a
/// crash is read to its last whole message), and counts the runs. Returns
/// the lineage of the recording (its first run's id) for the new run to
/// continue, `None` when there is nothing to resume.
pub fn resume_recording(core: &ReplayCore, dir: &std::path::Path) -> Result<Option<String>> {
    let has_segments = std::fs::read_dir(dir)
        .map(|entries| entries.flatten().any(|e| e.path().extension().is_some_and(|x| x == "mcap")))
        .unwrap_or(false);
    if !has_segments {
        info!(dir = %dir.display(), "no earlier recording to resume");
        return Ok(None);
    }
    let finished = segment_repair::repair_cut_segments(dir)?;
    if finished > 0 {
        info!(dir = %dir.display(), segments = finished, "segments cut by the crash finished (they now have a summary)");
    }
    let pattern = dir.join("*.mcap").display().to_string();
    // Segments are named `<run_id>-<index>.mcap`: one run id per earlier run.
    let runs: std::collections::BTreeSet<String> = std::fs::read_dir(dir)
        .map_err(|e| ReplayError::io(format!("listing {}", dir.display()), e))?
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let stem = name.strip_suffix(".mcap")?;
            stem.rsplit_once('-').map(|(run, _)| run.to_owned())
        })
        .collect();
    let mut stats = LoadStats::default();
    let mut lineage = None;
    dataset::load_files(&[pattern], false, &mut stats, |origin, chunk| {
        if let Origin::Recording(run) = origin {
            lineage.get_or_insert_with(|| run.clone());
        }
        match ChunkView::from_proto(chunk) {
            Ok(view) => {
                core.offer(&Origin::Live, &view, false);
            }
            Err(layout) => core.reject_unviewable(
                &Origin::Live,
                chunk.actor_id,
                chunk.incarnation,
                chunk.sequence,
                &Rejection::from(layout),
            ),
        }
    })?;
    core.replay_restarts.store(runs.len() as u64, Ordering::Relaxed);
    core.resumed_chunks.store(stats.chunks, Ordering::Relaxed);
    warn!(
        dir = %dir.display(),
        earlier_runs = runs.len(),
        segments = stats.files,
        chunks = stats.chunks,
        damaged_segments = stats.damaged_files,
        "replay restarted: resumed its recording; actors' sequence state is rebuilt and re-sent chunks count as duplicates"
    );
    Ok(lineage)
}

/// Loads MCAP datasets into the core (not re-recorded). A stride segment cut
/// by a crash is finished first (where the file is writable), so it opens in
/// every MCAP tool afterwards.
pub fn load_datasets(core: &ReplayCore, patterns: &[String], skip_bad: bool) -> Result<LoadStats> {
    let mut stats = LoadStats::default();
    let started = Instant::now();
    for path in dataset::expand_patterns(patterns)? {
        if dataset::is_stride_recording(&path) {
            segment_repair::repair_if_cut(&path);
        }
    }
    dataset::load_files(patterns, skip_bad, &mut stats, |origin, chunk| match ChunkView::from_proto(chunk) {
        Ok(view) => {
            core.offer(origin, &view, false);
        }
        Err(layout) => {
            core.reject_unviewable(origin, chunk.actor_id, chunk.incarnation, chunk.sequence, &Rejection::from(layout))
        }
    })?;
    let store = core.store.read();
    info!(
        files = stats.files,
        chunks = stats.chunks,
        tables = store.tables().len(),
        transitions = store.tables().iter().map(|t| t.transitions()).sum::<u64>(),
        seconds = started.elapsed().as_secs_f64(),
        "datasets loaded"
    );
    Ok(stats)
}

/// Runs the replay on `listener` until `shutdown` resolves. `on_ready` is called
/// with the bound address once datasets are loaded and ingest runs, right
/// before the server starts answering (a launcher's readiness signal).
pub async fn run(
    config: ReplayConfig,
    listener: TcpListener,
    on_ready: impl FnOnce(std::net::SocketAddr) + Send,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<ReplayReport> {
    config.validate().map_err(ReplayError::Config)?;
    let limits = SampleLimits { max_batch_size: config.max_batch_size, max_n: config.max_n, min_size: config.min_size };
    let core = Arc::new(ReplayCore::new(
        ReplayStore::new(config.capacity_per_table, config.limits.clone()),
        RateLimiter::new(config.rate_limit.clone(), config.min_size),
        limits,
    ));
    let mut report = ReplayReport::default();
    if !config.load.is_empty() {
        let core = Arc::clone(&core);
        let (patterns, skip_bad) = (config.load.clone(), config.skip_bad_files);
        report.loaded = tokio::task::spawn_blocking(move || load_datasets(&core, &patterns, skip_bad))
            .await
            .map_err(|source| ReplayError::Task { task: "the dataset loader", source })??;
    }
    if let Some(record) = &config.record {
        let mut lineage = None;
        if record.resume {
            let core = Arc::clone(&core);
            let dir = record.dir.clone();
            lineage = tokio::task::spawn_blocking(move || resume_recording(&core, &dir))
                .await
                .map_err(|source| ReplayError::Task { task: "the resume loader", source })??;
        }
        let run_id = new_run_id();
        core.set_recorder(Recorder::start_in_lineage(record, &run_id, lineage.as_deref().unwrap_or(&run_id))?);
    }
    let ingest = if config.ingest_shm {
        Some(ShmIngest::start(Arc::clone(&core), &config.service_prefix, config.ingest_wake())?)
    } else {
        None
    };

    let addr = listener.local_addr().map_err(|e| ReplayError::io("reading the listen address", e))?;
    // Prometheus metrics render the store's `Info`.
    let snapshot_core = Arc::clone(&core);
    let render: stride_service::ops_ports::Render = Arc::new(move || crate::metrics::render(&snapshot_core.info()));
    let front = stride_service::ServiceFront::open(
        "replay",
        &config.serving,
        addr,
        stride_service::reflection::REPLAY_SERVICE,
        render,
    )
    .await?;
    front.health.set_serving::<ReplayServiceServer<ReplayGrpc>>().await;
    let read_token = stride_service::auth::BearerToken::from_optional_file(config.read_token_file.as_deref())
        .map_err(|e| ReplayError::Config(vec![format!("read_token_file: {e}")]))?;
    let service = ReplayServiceServer::new(ReplayGrpc::with_tokens(
        Arc::clone(&core),
        config.default_prefetch,
        front.token.clone(),
        read_token,
    ))
    .max_decoding_message_size(stride_proto::MAX_MESSAGE_BYTES)
    .max_encoding_message_size(stride_proto::MAX_MESSAGE_BYTES);
    info!(%addr, prefix = %config.service_prefix, "replay ready");
    on_ready(addr);
    // The shutdown signal also stops sample streams (they see the flag), and open
    // client connections get a bounded grace period: a learner that keeps its
    // channel open must not keep the replay alive.
    let core_for_signal = Arc::clone(&core);
    let shutdown = async move {
        shutdown.await;
        core_for_signal.shutdown.store(true, Ordering::Relaxed);
    };
    let served = front.serve(|router| router.add_service(service), listener, shutdown, SHUTDOWN_GRACE).await;

    info!("replay stopping");
    core.shutdown.store(true, Ordering::Relaxed);
    if let Some(ingest) = ingest {
        tokio::task::spawn_blocking(move || ingest.join()).await.ok();
    }
    if let Some(recorder) = core.take_recorder() {
        report.recorded = tokio::task::spawn_blocking(move || recorder.finish())
            .await
            .map_err(|source| ReplayError::Task { task: "the recorder", source })??;
    }
    report.info = core.info();
    served.map_err(ReplayError::Serve)?;
    Ok(report)
}
