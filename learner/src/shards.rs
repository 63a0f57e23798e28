//! Where batches come from: one replay, or the shards of a sharded replay.
//!
//! With one replay the learner opens one `SampleStream` with its request and
//! the replay resolves N, γ_δt and the per-δt mix itself.
//!
//! With several shards (replay processes that each hold some of the
//! `(env, δt)` tables, whole or split by actor) the learner reads every shard's
//! `Info` and resolves what one replay holding all the tables would: N (the
//! coarsest selected δt unless configured), max-N's finest δt, each
//! environment's coarsest δt (the reference of γ_δt), and the rows per table:
//! equal per δt (the replay's default mix), a table's rows split among the
//! shards that hold it in proportion to their transitions. It opens one
//! `SampleStream` per shard (one per shard and table where a table is split
//! across shards, or the shard holds tables of several environments) with those
//! rows and values, and each training batch is one batch of every stream,
//! concatenated; each row keeps its shard. A share that is not a whole number
//! of rows is met on average: a stream asks for the next whole number and each
//! batch keeps ⌊rows⌋ or ⌈rows⌉ ([`rows_to_keep`]). The split is fixed when
//! training starts.
//!
//! A stream that breaks (the shard went away or is restarting) is reopened
//! for up to `shard_timeout_seconds`, each attempt bounded by that deadline,
//! during which training waits (counted as batch wait); after that, training
//! stops with an error naming the shard. HTTP/2 pings notice a shard host that
//! vanished without closing its connections.
//!
//! # Layout
//! - [`connect`] — one client per configured address.
//! - [`discover`] — every shard's `Info`, once the selected tables hold data.
//! - [`FeedPlan`], [`plan`] — the resolved values and one request per stream.
//! - [`rows_to_keep`] — each stream's rows in one merged batch.
//! - [`spawn_feed`] — the streams, merged per batch into the update thread's queue.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rand::seq::SliceRandom as _;
use rand::{Rng, SeedableRng as _};
use stride_proto::dt::Dt;
use stride_proto::pb::{self, replay_service_client::ReplayServiceClient};
use tracing::{info, warn};

use crate::batch_decode::{OwnedBatch, RewardTransform, decode};
use crate::config::LearnerConfig;
use crate::error::{LearnerError, Result};
use crate::metrics::LearnerStats;
use stride_policy::weights::DtFeature;

/// How long the learner waits for a replay to answer and to hold data.
const REPLAY_WAIT: Duration = Duration::from_secs(120);
/// Pause between two attempts to reopen a broken stream.
const RETRY_EVERY: Duration = Duration::from_millis(500);
/// HTTP/2 pings on every shard connection: a shard host that vanished without
/// closing its connections is noticed within about this plus [`PING_TIMEOUT`].
const PING_EVERY: Duration = Duration::from_secs(10);
/// How long a ping may go unanswered.
const PING_TIMEOUT: Duration = Duration::from_secs(20);

/// A client of one replay shard; every call carries the replay token (if any).
pub type ShardClient = ReplayServiceClient<stride_service::client::Authed>;

/// One client per address of `config.replay`, in order (the shard index).
pub async fn connect(config: &LearnerConfig, stop: &AtomicBool) -> Result<Vec<ShardClient>> {
    let mut clients = Vec::with_capacity(config.replay.len());
    let token = stride_service::auth::BearerToken::from_optional_file(config.replay_token_file.as_deref())
        .map_err(|e| LearnerError::Config(vec![format!("replay_token_file: {e}")]))?;
    for address in &config.replay {
        let deadline = Instant::now() + REPLAY_WAIT;
        let endpoint = stride_service::auth::client_endpoint(address, config.tls_ca.as_deref())
            .map_err(|e| LearnerError::Config(vec![format!("replay: {address}: {e}")]))?
            .connect_timeout(PING_TIMEOUT)
            .http2_keep_alive_interval(PING_EVERY)
            .keep_alive_timeout(PING_TIMEOUT)
            .keep_alive_while_idle(true);
        let channel = loop {
            match endpoint.connect().await {
                Ok(channel) => break channel,
                Err(e) if Instant::now() < deadline && !stop.load(Ordering::Relaxed) => {
                    warn!(replay = %address, error = %e, "replay not reachable yet");
                    tokio::time::sleep(RETRY_EVERY).await;
                }
                Err(e) => {
                    return Err(LearnerError::ReplayCall {
                        address: address.clone(),
                        what: "connect",
                        source: Box::new(e),
                    });
                }
            }
        };
        clients.push(
            ReplayServiceClient::new(stride_service::client::authed(channel, token.clone()))
                .max_decoding_message_size(stride_proto::MAX_MESSAGE_BYTES),
        );
    }
    Ok(clients)
}

fn selected(config: &LearnerConfig, table: &pb::TableInfo) -> bool {
    config.sampler.dt_filter.is_empty() || config.sampler.dt_filter.iter().any(|&d| Dt::new(d) == Dt::new(table.dt))
}

/// Every shard's `Info`, once each holds a selected table (or, after the
/// wait, once any does: shards still empty then are left out, with a warning).
pub async fn discover(
    clients: &mut [ShardClient],
    config: &LearnerConfig,
    stop: &AtomicBool,
) -> Result<Vec<pb::ReplayInfo>> {
    let deadline = Instant::now() + REPLAY_WAIT;
    loop {
        let mut infos = Vec::with_capacity(clients.len());
        for (client, address) in clients.iter_mut().zip(&config.replay) {
            let info = client
                .info(pb::InfoRequest {})
                .await
                .map_err(|e| LearnerError::ReplayCall { address: address.clone(), what: "Info", source: Box::new(e) })?
                .into_inner();
            infos.push(info);
        }
        let holding = |info: &pb::ReplayInfo| info.tables.iter().any(|t| selected(config, t));
        let waited_enough = Instant::now() > deadline || stop.load(Ordering::Relaxed);
        if infos.iter().all(holding) || (waited_enough && infos.iter().any(holding)) {
            for (info, address) in infos.iter().zip(&config.replay) {
                if !holding(info) {
                    warn!(replay = %address, "this shard holds no table to train on; it is left out");
                }
            }
            return Ok(infos);
        }
        if waited_enough {
            return Err(LearnerError::Replay("no replay holds a table to train on".into()));
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// One stream to open: the shard it reads and what it asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamPlan {
    /// Index into `config.replay`.
    pub shard: usize,
    /// The request.
    pub request: pb::SampleRequest,
    /// Mean rows this stream adds to a training batch (its request asks for
    /// the next whole number).
    pub rows: f64,
}

/// What the learner trains on, resolved across shards.
#[derive(Debug, Clone, PartialEq)]
pub struct FeedPlan {
    /// The selected tables' δts, ascending, each once.
    pub dts: Vec<f64>,
    /// Observation width (before the δt feature).
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// The streams; their batches together make one training batch.
    pub streams: Vec<StreamPlan>,
}

/// The request of `config.sampler` as one replay would take it.
pub fn base_request(config: &LearnerConfig) -> pb::SampleRequest {
    let mode = config.sampler.mode.wire();
    pb::SampleRequest {
        batch_size: config.batch_size,
        mode: mode as i32,
        horizon_seconds: config.sampler.horizon_seconds,
        gamma: config.sampler.gamma,
        discount_scaling: pb::DiscountScaling::from(config.sampler.discount_scaling) as i32,
        rounding: pb::Rounding::from(config.sampler.rounding) as i32,
        reference_dt: config.sampler.discount_dt,
        dt_filter: config.sampler.dt_filter.clone(),
        fixed_n: config.sampler.fixed_n,
        seed: Some(config.seed),
        prefetch: config.sampler.prefetch,
        ..pb::SampleRequest::default()
    }
}

/// One table across shards: who holds how many of its transitions.
struct GlobalTable<'a> {
    info: &'a pb::TableInfo,
    holders: Vec<(usize, u64)>,
}

/// Resolves the streams from every shard's `Info` (in `config.replay` order).
pub fn plan(config: &LearnerConfig, infos: &[pb::ReplayInfo]) -> Result<FeedPlan> {
    let mut tables: Vec<GlobalTable<'_>> = Vec::new();
    for (shard, info) in infos.iter().enumerate() {
        for t in &info.tables {
            match tables.iter_mut().find(|g| g.info.env_id == t.env_id && Dt::new(g.info.dt) == Dt::new(t.dt)) {
                Some(g) => g.holders.push((shard, t.transitions)),
                None => tables.push(GlobalTable { info: t, holders: vec![(shard, t.transitions)] }),
            }
        }
    }
    let chosen: Vec<&GlobalTable<'_>> = tables.iter().filter(|g| selected(config, g.info)).collect();
    let Some(first) = chosen.first() else {
        return Err(LearnerError::Replay("no replay holds a table to train on".into()));
    };
    if let Some(odd) =
        chosen.iter().find(|g| (g.info.obs_dim, g.info.act_dim) != (first.info.obs_dim, first.info.act_dim))
    {
        return Err(LearnerError::Replay(format!(
            "tables {}@{} and {}@{} have different dims; select one environment",
            first.info.env_id, first.info.dt, odd.info.env_id, odd.info.dt
        )));
    }
    let mut dts: Vec<f64> = chosen.iter().map(|g| g.info.dt).collect();
    dts.sort_by(f64::total_cmp);
    dts.dedup_by(|a, b| Dt::new(*a) == Dt::new(*b));
    let (obs_dim, act_dim) = (first.info.obs_dim as usize, first.info.act_dim as usize);
    let base = base_request(config);
    if infos.len() == 1 {
        let rows = f64::from(base.batch_size);
        return Ok(FeedPlan { dts, obs_dim, act_dim, streams: vec![StreamPlan { shard: 0, request: base, rows }] });
    }
    // What one replay holding every table would resolve.
    let horizon =
        if config.sampler.horizon_seconds > 0.0 { config.sampler.horizon_seconds } else { dts[dts.len() - 1] };
    let finest = dts[0];
    // One part per (shard, table): 1/k of the batch per table, split over the
    // shards holding it in proportion to their transitions.
    let (k, batch) = (chosen.len() as f64, f64::from(config.batch_size));
    let mut parts: Vec<Part<'_>> = Vec::new();
    for g in &chosen {
        let held: u64 = g.holders.iter().map(|h| h.1).sum();
        for &(shard, transitions) in &g.holders {
            let share = if held == 0 { 1.0 / g.holders.len() as f64 } else { transitions as f64 / held as f64 };
            parts.push(Part { shard, table: g.info, rows: batch * share / k, alone: g.holders.len() == 1 });
        }
    }
    let reference_dt = |env: &str| {
        if config.sampler.discount_dt > 0.0 {
            return config.sampler.discount_dt;
        }
        tables.iter().filter(|g| g.info.env_id == env).map(|g| g.info.dt).fold(f64::MIN, f64::max)
    };
    let mut streams = Vec::new();
    for shard in 0..infos.len() {
        let mine: Vec<&Part<'_>> = parts.iter().filter(|p| p.shard == shard).collect();
        let Some(first) = mine.first() else { continue };
        // Tables of one environment that this shard holds alone all have the
        // same share (1/k of the batch): the shard's own equal-per-δt mix splits
        // its rows as planned, so one stream serves them all.
        let one_stream = mine.iter().all(|p| p.alone && p.table.env_id == first.table.env_id);
        let groups: Vec<Vec<&Part<'_>>> =
            if one_stream { vec![mine] } else { mine.into_iter().map(|p| vec![p]).collect() };
        for group in groups {
            let env = &group[0].table.env_id;
            let rows: f64 = group.iter().map(|p| p.rows).sum();
            let request = pb::SampleRequest {
                // One row more than the mean where it is fractional; each merged
                // batch keeps ⌊rows⌋ or ⌈rows⌉ of them (`rows_to_keep`).
                batch_size: (rows.ceil() as u32).max(1),
                horizon_seconds: horizon,
                reference_dt: reference_dt(env),
                finest_dt: finest,
                dt_filter: group.iter().map(|p| p.table.dt).collect(),
                env_id: env.clone(),
                seed: Some(stream_seed(config.seed, streams.len(), 0)),
                ..base.clone()
            };
            streams.push(StreamPlan { shard, request, rows });
        }
    }
    Ok(FeedPlan { dts, obs_dim, act_dim, streams })
}

/// One (shard, table) share of the batch.
struct Part<'a> {
    shard: usize,
    table: &'a pb::TableInfo,
    /// Mean rows per batch.
    rows: f64,
    /// No other shard holds this table.
    alone: bool,
}

/// Rows each stream keeps in one merged batch: ⌊rows⌋, plus one for the
/// streams picked by systematic sampling with probability equal to the
/// fractional part, so a batch has exactly `batch_size` rows and every
/// (shard, table) gets its planned mean, as one replay hands its remainder rows
/// to tables drawn at random.
pub fn rows_to_keep<R: Rng + ?Sized>(streams: &[StreamPlan], batch_size: u32, rng: &mut R) -> Vec<u32> {
    let mut keep: Vec<u32> = streams.iter().map(|s| s.rows.floor() as u32).collect();
    let extra = batch_size.saturating_sub(keep.iter().sum());
    let fractions: Vec<f64> = streams.iter().map(|s| s.rows - s.rows.floor()).collect();
    let total: f64 = fractions.iter().sum();
    if extra == 0 || total <= 0.0 {
        return keep;
    }
    // Visit the streams in a random order so no pair of them is always picked together.
    let mut order: Vec<usize> = (0..streams.len()).collect();
    order.shuffle(rng);
    let scale = f64::from(extra) / total;
    let mut point = rng.random::<f64>();
    let mut cumulative = 0.0;
    for &i in &order {
        cumulative += fractions[i] * scale;
        if point < cumulative && f64::from(keep[i]) < f64::from(streams[i].request.batch_size) {
            keep[i] += 1;
            point += 1.0;
        }
    }
    // Float rounding can leave the last point just past the end.
    let mut short = batch_size.saturating_sub(keep.iter().sum());
    for &i in &order {
        if short == 0 {
            break;
        }
        if keep[i] < streams[i].request.batch_size {
            keep[i] += 1;
            short -= 1;
        }
    }
    keep
}

/// SplitMix64's finaliser: a bijection that scatters nearby inputs.
fn mix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A distinct generator seed per stream and per reopening (attempt 0 is the
/// plan's), always derived from the learner's own seed.
fn stream_seed(seed: u64, stream: usize, attempt: u64) -> u64 {
    mix(mix(seed ^ mix(stream as u64)) ^ attempt)
}

/// One open stream and what is needed to reopen it.
struct OpenStream {
    plan: StreamPlan,
    index: usize,
    attempts: u64,
    stream: tonic::Streaming<pb::Batch>,
}

async fn open(
    client: &mut ShardClient,
    plan: &StreamPlan,
) -> std::result::Result<tonic::Streaming<pb::Batch>, tonic::Status> {
    Ok(client.sample_stream(plan.request.clone()).await?.into_inner())
}

/// Everything the feed needs to decode and account for batches.
pub struct FeedContext {
    /// Environment units per policy unit.
    pub action_scale: f32,
    /// Per-step reward scale and bias.
    pub reward_transform: RewardTransform,
    /// The δt feature, when the learner conditions on δt.
    pub feature: Option<DtFeature>,
    /// Replay addresses, for messages.
    pub addresses: Vec<String>,
    /// How long a broken stream may take to come back.
    pub shard_timeout: Duration,
    /// Counters for `/metrics`.
    pub stats: Arc<LearnerStats>,
    /// The learner's seed: reopened streams and the choice of extra rows derive from it.
    pub seed: u64,
}

/// Opens the planned streams and feeds merged batches into `tx` until `stop`,
/// a closed queue, or an error (sent as the last item).
pub async fn spawn_feed(
    mut clients: Vec<ShardClient>,
    plan: &FeedPlan,
    context: FeedContext,
    tx: std::sync::mpsc::SyncSender<Result<OwnedBatch>>,
    stop: Arc<AtomicBool>,
) -> Result<tokio::task::JoinHandle<()>> {
    let plan_streams = plan.streams.clone();
    let batch_size = plan.streams.iter().map(|s| s.rows).sum::<f64>().round() as u32;
    let mut streams = Vec::with_capacity(plan.streams.len());
    for (index, stream_plan) in plan.streams.iter().enumerate() {
        let address = &context.addresses[stream_plan.shard];
        let stream = open(&mut clients[stream_plan.shard], stream_plan).await.map_err(|e| {
            LearnerError::ReplayCall { address: address.clone(), what: "SampleStream", source: Box::new(e) }
        })?;
        streams.push(OpenStream { plan: stream_plan.clone(), index, attempts: 0, stream });
    }
    if plan.streams.len() > 1 {
        info!(
            streams = plan.streams.len(),
            rows = ?plan.streams.iter().map(|s| (s.shard, &s.request.dt_filter, s.request.batch_size)).collect::<Vec<_>>(),
            "sampling from shards: (shard, δts, rows) per stream"
        );
    }
    // Which streams keep their extra row is drawn per batch, reproducibly.
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(mix(context.seed ^ 0x5EED_F00D));
    Ok(tokio::spawn(async move {
        while !stop.load(Ordering::Relaxed) {
            let keep = rows_to_keep(&plan_streams, batch_size, &mut rng);
            let item = merged_batch(&mut clients, &mut streams, &keep, &context, &stop, &mut rng).await;
            let failed = item.is_err();
            // The update thread applies back-pressure through the bounded queue.
            let tx = tx.clone();
            let sent = tokio::task::spawn_blocking(move || tx.send(item).is_ok()).await.unwrap_or(false);
            if !sent || failed {
                break;
            }
        }
    }))
}

/// One batch of every stream, `keep[i]` rows of stream `i` (extra rows
/// dropped at random), concatenated.
async fn merged_batch<R: Rng + ?Sized>(
    clients: &mut [ShardClient],
    streams: &mut [OpenStream],
    keep: &[u32],
    context: &FeedContext,
    stop: &AtomicBool,
    rng: &mut R,
) -> Result<OwnedBatch> {
    let mut merged = OwnedBatch::default();
    for (open_stream, &keep) in streams.iter_mut().zip(keep) {
        let batch = next_from(clients, open_stream, context, stop).await?;
        let shard = open_stream.plan.shard;
        let mut decoded = decode(&batch, context.action_scale, context.reward_transform, context.feature.as_ref())
            .map_err(|e| LearnerError::ReplayCall {
                address: context.addresses[shard].clone(),
                what: "a batch's decoding",
                source: Box::new(e),
            })?;
        decoded.keep_random_rows(keep as usize, rng);
        context.stats.count_rows(shard, decoded.rows as u64);
        merged.append(decoded, shard as u32);
    }
    Ok(merged)
}

/// The stream's next batch, reopening the stream while its shard is away.
async fn next_from(
    clients: &mut [ShardClient],
    open_stream: &mut OpenStream,
    context: &FeedContext,
    stop: &AtomicBool,
) -> Result<pb::Batch> {
    let shard = open_stream.plan.shard;
    let address = &context.addresses[shard];
    let why = match open_stream.stream.message().await {
        Ok(Some(batch)) => return Ok(batch),
        Ok(None) => "the sample stream ended".to_string(),
        Err(status) => status.message().to_string(),
    };
    warn!(shard, replay = %address, reason = %why, "replay shard lost; reopening its stream");
    context.stats.shard_down(shard);
    let deadline = Instant::now() + context.shard_timeout;
    let mut last = why;
    while Instant::now() < deadline && !stop.load(Ordering::Relaxed) {
        tokio::time::sleep(RETRY_EVERY).await;
        open_stream.attempts += 1;
        let mut request = open_stream.plan.clone();
        request.request.seed = Some(stream_seed(context.seed, open_stream.index, open_stream.attempts));
        // Bounded by the deadline: a shard that answers but serves nothing (it
        // came back empty) must not hold training past the timeout either.
        let attempt = async {
            let mut stream = open(&mut clients[shard], &request).await?;
            let first = stream.message().await?;
            Ok::<_, tonic::Status>((stream, first))
        };
        match tokio::time::timeout_at(deadline.into(), attempt).await {
            Ok(Ok((stream, Some(batch)))) => {
                info!(shard, replay = %address, attempts = open_stream.attempts, "replay shard back");
                context.stats.shard_up(shard);
                open_stream.stream = stream;
                return Ok(batch);
            }
            Ok(Ok((_, None))) => last = "the sample stream ended".into(),
            Ok(Err(status)) => last = status.message().to_string(),
            Err(_) => last = format!("no batch within {:?} of losing it", context.shard_timeout),
        }
    }
    Err(LearnerError::ShardLost { shard, address: address.clone(), reason: last, waited: context.shard_timeout })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(dt: f64, transitions: u64) -> pb::TableInfo {
        pb::TableInfo { env_id: "pendulum".into(), dt, transitions, obs_dim: 3, act_dim: 1, ..Default::default() }
    }

    fn info(tables: Vec<pb::TableInfo>) -> pb::ReplayInfo {
        pb::ReplayInfo { tables, ..Default::default() }
    }

    fn config(shards: usize) -> LearnerConfig {
        LearnerConfig {
            replay: (0..shards).map(|i| format!("http://shard{i}:1")).collect(),
            batch_size: 256,
            ..LearnerConfig::default()
        }
    }

    /// Rows per (shard, δts) stream of a plan.
    fn rows(plan: &FeedPlan) -> Vec<(usize, Vec<f64>, u32)> {
        plan.streams.iter().map(|s| (s.shard, s.request.dt_filter.clone(), s.request.batch_size)).collect()
    }

    #[test]
    fn every_merged_batch_has_the_batch_size_and_each_stream_its_mean_rows() {
        let infos = [info(vec![table(0.02, 300), table(0.01, 100)]), info(vec![table(0.005, 100)])];
        let plan = plan(&config(2), &infos).expect("plan");
        // Shard 0 holds two tables alone: one stream, 2 × 256 / 3 rows; shard 1: 256 / 3.
        assert_eq!(rows(&plan), vec![(0, vec![0.02, 0.01], 171), (1, vec![0.005], 86)]);
        let mut rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(9);
        let mut sums = [0u64; 2];
        let draws = 30_000;
        for _ in 0..draws {
            let keep = rows_to_keep(&plan.streams, 256, &mut rng);
            assert_eq!(keep.iter().sum::<u32>(), 256);
            for (i, k) in keep.iter().enumerate() {
                assert!(*k == plan.streams[i].rows.floor() as u32 || *k == plan.streams[i].rows.ceil() as u32);
                sums[i] += u64::from(*k);
            }
        }
        for (i, sum) in sums.iter().enumerate() {
            let mean = *sum as f64 / f64::from(draws);
            assert!((mean - plan.streams[i].rows).abs() < 0.02, "stream {i}: mean {mean} rows");
        }
    }

    #[test]
    fn a_tiny_share_still_gets_rows_now_and_then() {
        // 8 rows over three tables, one split 999:1 between two shards.
        let mut c = config(2);
        c.batch_size = 8;
        let infos = [info(vec![table(0.02, 999), table(0.01, 10)]), info(vec![table(0.02, 1), table(0.005, 10)])];
        let plan = plan(&c, &infos).expect("plan");
        let tiny = plan.streams.iter().position(|s| s.shard == 1 && s.request.dt_filter == [0.02]).expect("a stream");
        assert!(plan.streams[tiny].rows < 0.01 && plan.streams[tiny].request.batch_size == 1);
        let mut rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(1);
        let kept: u32 = (0..100_000).map(|_| rows_to_keep(&plan.streams, 8, &mut rng)[tiny]).sum();
        // Its mean is 8 / 3 × 1 / 1000 rows per batch: about 267 rows in 100 000 batches.
        let expected = plan.streams[tiny].rows * 100_000.0;
        assert!((f64::from(kept) - expected).abs() < 0.25 * expected, "kept {kept} rows, expected {expected:.0}");
    }

    #[test]
    fn reopened_streams_draw_distinct_seeds() {
        let seeds: std::collections::HashSet<u64> =
            (0..4).flat_map(|stream| (0..4).map(move |attempt| stream_seed(7, stream, attempt))).collect();
        assert_eq!(seeds.len(), 16);
    }

    #[test]
    fn one_replay_gets_the_learners_request_unchanged() {
        let c = config(1);
        let plan = plan(&c, &[info(vec![table(0.02, 10), table(0.01, 20)])]).expect("plan");
        assert_eq!(plan.streams, vec![StreamPlan { shard: 0, request: base_request(&c), rows: 256.0 }]);
        assert_eq!(plan.dts, vec![0.01, 0.02]);
    }

    #[test]
    fn tables_split_across_shards_get_equal_rows_and_the_whole_replays_references() {
        let infos = [info(vec![table(0.02, 1000), table(0.005, 4000)]), info(vec![table(0.01, 2000)])];
        let plan = plan(&config(2), &infos).expect("plan");
        // Each shard holds its tables alone: one stream per shard, 256 / 3 rows per table.
        assert_eq!(rows(&plan), vec![(0, vec![0.02, 0.005], 171), (1, vec![0.01], 86)]);
        for s in &plan.streams {
            assert_eq!((s.request.horizon_seconds, s.request.reference_dt, s.request.finest_dt), (0.02, 0.02, 0.005));
            assert_eq!(s.request.env_id, "pendulum");
        }
        let seeds: std::collections::HashSet<_> = plan.streams.iter().map(|s| s.request.seed).collect();
        assert_eq!(seeds.len(), 2, "every stream draws its own rows");
        assert_eq!(plan.dts, vec![0.005, 0.01, 0.02]);
    }

    #[test]
    fn a_table_held_by_several_shards_is_split_by_their_transitions() {
        // Actors hashed over two shards: both hold both δts.
        let infos = [info(vec![table(0.02, 300), table(0.01, 100)]), info(vec![table(0.02, 100), table(0.01, 100)])];
        let plan = plan(&config(2), &infos).expect("plan");
        // 128 rows per δt; δt 0.02 split 3:1, δt 0.01 split 1:1.
        assert_eq!(
            rows(&plan),
            vec![(0, vec![0.02], 96), (0, vec![0.01], 64), (1, vec![0.02], 32), (1, vec![0.01], 64)]
        );
        assert_eq!(plan.streams.iter().map(|s| s.rows).sum::<f64>(), 256.0);
    }

    #[test]
    fn a_dt_filter_keeps_the_environments_coarsest_dt_as_the_discount_reference() {
        let mut c = config(2);
        c.sampler.dt_filter = vec![0.01];
        let infos = [info(vec![table(0.02, 1000)]), info(vec![table(0.01, 2000)])];
        let plan = plan(&c, &infos).expect("plan");
        assert_eq!(rows(&plan), vec![(1, vec![0.01], 256)]);
        assert_eq!((plan.streams[0].request.reference_dt, plan.streams[0].request.horizon_seconds), (0.02, 0.01));
    }

    #[test]
    fn a_configured_discount_dt_is_the_reference_on_every_path() {
        // An online agent alone at 0.005 s keeps γ per 0.02 s.
        let mut c = config(1);
        c.sampler.discount_dt = 0.02;
        assert_eq!(base_request(&c).reference_dt, 0.02);
        let mut two = config(2);
        two.sampler.discount_dt = 0.02;
        let plan = plan(&two, &[info(vec![table(0.005, 10)]), info(vec![table(0.005, 10)])]).expect("plan");
        assert!(plan.streams.iter().all(|s| s.request.reference_dt == 0.02));
    }

    #[test]
    fn tables_of_different_dims_are_refused() {
        let mut odd = table(0.01, 10);
        odd.obs_dim = 39;
        let err = plan(&config(2), &[info(vec![table(0.02, 10)]), info(vec![odd])]).unwrap_err();
        assert!(err.to_string().contains("different dims"), "{err}");
    }
}
