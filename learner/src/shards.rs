//! Where batches come from: one replay, or the shards of a sharded replay.
//!
//! With one replay the learner opens one `SampleStream` with its request and
//! the replay resolves N, γ_δt and the per-δt mix itself.
//!
//! With several shards (replay processes that each hold some of the
//! `(env, δt)` tables, whole or split by actor) the learner reads every shard's
//! `Info`, merges the tables into one list (a table's transitions summed over
//! its holders) and resolves the replay's own plan over it
//! (`stride_proto::sample_plan`, the code every replay plans its batches
//! with): N (the coarsest selected δt unless configured), max-N's finest δt,
//! each environment's coarsest δt (the reference of γ_δt), the tables in the
//! mix (those at the replays' minimum size) and each one's share of the batch.
//! A table's rows are split among the shards that serve it (hold it at their
//! minimum size) in proportion to their transitions. It opens one
//! `SampleStream` per shard (one per shard and table where a table is split
//! across shards, or the shard holds tables of several environments) with those
//! rows and values, and each training batch is one batch of every stream,
//! concatenated; each row keeps its shard. A share that is not a whole number
//! of rows is met on average: a stream asks for the next whole number and each
//! batch keeps ⌊rows⌋ or ⌈rows⌉ ([`rows_to_keep`]). Every [`PLAN_REFRESH`]
//! the learner reads the shards' `Info` again and, where the plan changed (a
//! table appeared or reached the minimum size, a coarser δt moved N, a split
//! table's holders drifted apart), reopens the streams with the new plan, so
//! tables join a sharded replay's plan as they join one replay's, which plans
//! every batch. A δt-conditioned learner keeps the δts it started with
//! ([`FeedPlan::pin_dts`]): its network's δt feature is fixed.
//!
//! A stream that breaks (the shard went away or is restarting) is reopened
//! for up to `shard_timeout_seconds`, each attempt bounded by that deadline,
//! during which training waits (counted as batch wait); after that, training
//! stops with an error naming the shard. HTTP/2 pings notice a shard host that
//! vanished without closing its connections.
//!
//! # Layout
//! - [`connect`] — one client per configured address.
//! - [`discover`] — the first plan, once the selected tables hold enough data.
//! - [`FeedPlan`], [`plan`] — the merged tables' plan and one request per stream.
//! - [`rows_to_keep`] — each stream's rows in one merged batch.
//! - [`spawn_feed`] — the streams, merged per batch into the update thread's
//!   queue, and the plan made again as tables change.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rand::seq::SliceRandom as _;
use rand::{Rng, SeedableRng as _};
use stride_proto::dt::Dt;
use stride_proto::pb::{self, replay_service_client::ReplayServiceClient};
use stride_proto::sample_plan::{PlanError, PlanTable, SampleLimits, SampleSpec, TablePlan, TableSummary};
use stride_proto::table_key::TableKey;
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

/// How often a learner over several shards reads their `Info` again, so that
/// tables appearing during training (a new δt, a shard's first data) join the
/// plan as they would join one replay's.
pub const PLAN_REFRESH: Duration = Duration::from_secs(2);
/// How long one refresh waits for a shard's `Info` before keeping the plan it has.
const REFRESH_TIMEOUT: Duration = Duration::from_secs(2);
/// A stream's rows may drift this fraction of the batch (a split table's
/// holders growing unevenly) before the streams are reopened with new rows.
const ROWS_DRIFT: f64 = 0.01;

/// Every shard's `Info` and the plan they resolve to, once the plan can be
/// made: each shard holds a selected table (or, after the wait, any does:
/// shards still empty then are left out, with a warning) and the tables are
/// as large as the replays' minimum size.
pub async fn discover(clients: &mut [ShardClient], config: &LearnerConfig, stop: &AtomicBool) -> Result<FeedPlan> {
    let deadline = Instant::now() + REPLAY_WAIT;
    let base = base_request(config);
    let mut last_wait_log = Instant::now();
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
        let holding = |info: &pb::ReplayInfo| info.tables.iter().any(|t| selected(&base, t));
        let waited_enough = Instant::now() > deadline || stop.load(Ordering::Relaxed);
        if infos.iter().all(holding) || (waited_enough && infos.iter().any(holding)) {
            match plan_request(&base, &infos, 0) {
                Ok(plan) => {
                    for (info, address) in infos.iter().zip(&config.replay) {
                        if !holding(info) {
                            warn!(replay = %address, "this shard holds no table to train on yet");
                        }
                    }
                    return Ok(plan);
                }
                Err(PlanError::Invalid(e)) => return Err(LearnerError::Plan(e)),
                Err(PlanError::TooSmall(why)) => {
                    if stop.load(Ordering::Relaxed) {
                        return Err(LearnerError::Replay(format!("stopped while waiting for data: {why}")));
                    }
                    if last_wait_log.elapsed() > Duration::from_secs(10) {
                        info!(reason = %why, "waiting for the replays to hold enough data");
                        last_wait_log = Instant::now();
                    }
                }
            }
        } else if waited_enough {
            return Err(LearnerError::Replay("no replay holds a table to train on".into()));
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The request selects this table (by δt; the env is the plan's to check).
fn selected(base: &pb::SampleRequest, table: &pb::TableInfo) -> bool {
    base.dt_filter.is_empty() || base.dt_filter.iter().any(|&d| Dt::new(d) == Dt::new(table.dt))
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
    /// The learner's own request, as one replay would take it.
    pub base: pb::SampleRequest,
    /// The δts of the tables the request matches, ascending, each once: those
    /// planned and those waiting to reach the minimum size.
    pub dts: Vec<f64>,
    /// Observation width (before the δt feature).
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// The streams; their batches together make one training batch.
    pub streams: Vec<StreamPlan>,
    /// Each planned environment's discount reference δt.
    pub reference_dts: Vec<(String, f64)>,
    /// How many times the plan was made again with new tables (0: the first).
    pub generation: u64,
}

impl FeedPlan {
    /// Trains on these δts only from now on (a δt-conditioned network's
    /// feature is fixed when training starts): later tables at other δts are
    /// not sampled, a table still below the minimum size is waited for (its
    /// δt is named), and, for one environment, γ stays per step of the
    /// reference it has now, so a coarser table it does not train on cannot
    /// change its discount either.
    pub fn pin_dts(&mut self) {
        let reference = match self.reference_dts.as_slice() {
            [(_, dt)] if self.base.reference_dt == 0.0 => Some(*dt),
            _ => None,
        };
        let pin = |request: &mut pb::SampleRequest, dts: &[f64]| {
            if request.dt_filter.is_empty() {
                request.dt_filter = dts.to_vec();
            }
            if let Some(dt) = reference {
                request.reference_dt = dt;
            }
        };
        pin(&mut self.base, &self.dts);
        for stream in &mut self.streams {
            pin(&mut stream.request, &self.dts);
        }
    }

    /// Whether `other` asks the shards for something else than this plan does:
    /// other tables, other told values, or rows drifted past [`ROWS_DRIFT`].
    fn differs_from(&self, other: &Self) -> bool {
        let batch = f64::from(self.base.batch_size.max(1));
        self.streams.len() != other.streams.len()
            || self.streams.iter().zip(&other.streams).any(|(a, b)| {
                let unseeded = |s: &StreamPlan| pb::SampleRequest { seed: None, batch_size: 0, ..s.request.clone() };
                a.shard != b.shard || unseeded(a) != unseeded(b) || (a.rows - b.rows).abs() > ROWS_DRIFT * batch
            })
    }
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

/// One table across shards: its summary with the holders' transitions summed,
/// and who holds how many.
struct GlobalTable {
    summary: TableSummary,
    /// (shard, its transitions, whether that shard samples it: at its minimum size).
    holders: Vec<(usize, u64, bool)>,
}

impl PlanTable for GlobalTable {
    fn key(&self) -> &TableKey {
        &self.summary.key
    }

    fn transitions(&self) -> u64 {
        self.summary.transitions
    }

    fn dims(&self) -> (usize, usize) {
        self.summary.dims()
    }

    /// A holder serves a table only from its own minimum size on, so a table
    /// needs one holder there as well as enough transitions in all.
    fn ready(&self, min_size: u64) -> bool {
        self.summary.transitions >= min_size && self.holders.iter().any(|h| h.2)
    }
}

/// The tables of every shard, one per (env, δt) as the shards' merged `Info`
/// has them, each with its holders, and the bounds of all shards as one.
fn merged_tables(infos: &[pb::ReplayInfo]) -> (Vec<GlobalTable>, SampleLimits) {
    let merged = stride_proto::replay_info::merge_shards(infos);
    let tables = merged
        .tables
        .iter()
        .map(|t| {
            let summary = TableSummary::from(t);
            let holders = infos
                .iter()
                .enumerate()
                .flat_map(|(shard, info)| {
                    let own_min = stride_proto::replay_info::merge_limits([info]).min_size;
                    info.tables
                        .iter()
                        .filter(|h| TableKey::new(&h.env_id, h.dt) == summary.key)
                        .map(move |h| (shard, h.transitions, h.transitions >= own_min))
                })
                .collect();
            GlobalTable { summary, holders }
        })
        .collect();
    (tables, stride_proto::replay_info::merge_limits(infos))
}

/// Resolves the streams from every shard's `Info` (in `config.replay` order).
pub fn plan(config: &LearnerConfig, infos: &[pb::ReplayInfo]) -> std::result::Result<FeedPlan, PlanError> {
    plan_request(&base_request(config), infos, 0)
}

/// The plan of `base` over the shards: [`SampleSpec::plan`] over the tables of
/// all of them, as one replay holding every table resolves it, then each
/// table's rows split over its holders.
fn plan_request(
    base: &pb::SampleRequest,
    infos: &[pb::ReplayInfo],
    generation: u64,
) -> std::result::Result<FeedPlan, PlanError> {
    let (tables, limits) = merged_tables(infos);
    let spec = SampleSpec::from_request(base, &limits).map_err(PlanError::Invalid)?;
    let whole = spec.plan(&tables, &limits)?;
    let matching = whole.tables.iter().map(|t| t.table).chain(whole.waiting.iter().copied());
    let mut dts: Vec<f64> = matching.map(|i| tables[i].key().dt_seconds()).collect();
    dts.sort_by(f64::total_cmp);
    dts.dedup_by(|a, b| Dt::new(*a) == Dt::new(*b));
    let (obs_dim, act_dim) = tables[whole.tables[0].table].dims();
    let mut reference_dts: Vec<(String, f64)> = Vec::new();
    for t in &whole.tables {
        let env = &tables[t.table].key().env_id;
        if !reference_dts.iter().any(|(e, _)| e == env) {
            reference_dts.push((env.clone(), t.reference_dt));
        }
    }
    let done = |streams| FeedPlan { base: base.clone(), dts, obs_dim, act_dim, streams, reference_dts, generation };
    if infos.len() == 1 {
        // One replay plans every batch itself, and tables join its plan as they come.
        let rows = f64::from(base.batch_size);
        return Ok(done(vec![StreamPlan { shard: 0, request: base.clone(), rows }]));
    }
    // One part per (shard, table): the table's share of the batch, split over
    // the holders that serve it in proportion to their transitions.
    let batch = f64::from(base.batch_size);
    let mut parts: Vec<Part<'_>> = Vec::new();
    for planned in &whole.tables {
        let g = &tables[planned.table];
        let serving: Vec<&(usize, u64, bool)> = g.holders.iter().filter(|h| h.2).collect();
        let held: u64 = serving.iter().map(|h| h.1).sum();
        for &&(shard, transitions, _) in &serving {
            let share = if held == 0 { 1.0 / serving.len() as f64 } else { transitions as f64 / held as f64 };
            parts.push(Part {
                shard,
                key: g.key(),
                planned,
                rows: batch * planned.share * share,
                alone: serving.len() == 1,
            });
        }
    }
    let mut streams = Vec::new();
    for shard in 0..infos.len() {
        let mine: Vec<&Part<'_>> = parts.iter().filter(|p| p.shard == shard).collect();
        let Some(first) = mine.first() else { continue };
        // Tables of one environment that this shard alone serves, with one
        // discount reference: the shard's own mix over them splits the rows as
        // planned (equal: 1/k each; proportional: by their transitions, all
        // here), so one stream serves them all.
        let one_stream = mine.iter().all(|p| {
            p.alone && p.key.env_id == first.key.env_id && p.planned.reference_dt == first.planned.reference_dt
        });
        let groups: Vec<Vec<&Part<'_>>> =
            if one_stream { vec![mine] } else { mine.into_iter().map(|p| vec![p]).collect() };
        for group in groups {
            let rows: f64 = group.iter().map(|p| p.rows).sum();
            let request = pb::SampleRequest {
                // One row more than the mean where it is fractional; each merged
                // batch keeps ⌊rows⌋ or ⌈rows⌉ of them (`rows_to_keep`).
                batch_size: (rows.ceil() as u32).max(1),
                horizon_seconds: whole.horizon_seconds,
                reference_dt: group[0].planned.reference_dt,
                finest_dt: whole.finest_dt,
                dt_filter: group.iter().map(|p| p.key.dt_seconds()).collect(),
                env_id: group[0].key.env_id.clone(),
                seed: Some(stream_seed(base.seed.unwrap_or(0), generation, streams.len(), 0)),
                ..base.clone()
            };
            streams.push(StreamPlan { shard, request, rows });
        }
    }
    Ok(done(streams))
}

/// One (shard, table) share of the batch.
struct Part<'a> {
    shard: usize,
    key: &'a TableKey,
    planned: &'a TablePlan,
    /// Mean rows per batch.
    rows: f64,
    /// No other shard serves this table.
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

/// A distinct generator seed per stream, per plan generation and per
/// reopening (attempt 0 is the plan's), always derived from the learner's own seed.
fn stream_seed(seed: u64, generation: u64, stream: usize, attempt: u64) -> u64 {
    let seed = if generation == 0 { seed } else { mix(seed ^ mix(generation)) };
    mix(mix(seed ^ mix(stream as u64)) ^ attempt)
}

/// One open stream and what is needed to reopen it.
struct OpenStream {
    plan: StreamPlan,
    index: usize,
    generation: u64,
    attempts: u64,
    /// The shard's outages counted when this stream was (re)opened: a stream
    /// that breaks after another stream of its shard already came back from an
    /// outage belongs to that outage, not a new one.
    outages_seen: u64,
    stream: tonic::Streaming<pb::Batch>,
}

async fn open(
    client: &mut ShardClient,
    plan: &StreamPlan,
) -> std::result::Result<tonic::Streaming<pb::Batch>, tonic::Status> {
    Ok(client.sample_stream(plan.request.clone()).await?.into_inner())
}

/// Opens every stream of `plan`.
async fn open_all(clients: &mut [ShardClient], plan: &FeedPlan, context: &FeedContext) -> Result<Vec<OpenStream>> {
    let addresses = &context.addresses;
    let mut streams = Vec::with_capacity(plan.streams.len());
    for (index, stream_plan) in plan.streams.iter().enumerate() {
        let address = &addresses[stream_plan.shard];
        let stream = open(&mut clients[stream_plan.shard], stream_plan).await.map_err(|e| {
            LearnerError::ReplayCall { address: address.clone(), what: "SampleStream", source: Box::new(e) }
        })?;
        streams.push(OpenStream {
            plan: stream_plan.clone(),
            index,
            generation: plan.generation,
            attempts: 0,
            outages_seen: context.stats.shard_losses(stream_plan.shard),
            stream,
        });
    }
    if plan.streams.len() > 1 {
        info!(
            generation = plan.generation,
            dts = ?plan.dts,
            streams = plan.streams.len(),
            rows = ?plan.streams.iter().map(|s| (s.shard, &s.request.dt_filter, s.request.batch_size)).collect::<Vec<_>>(),
            "sampling from shards: (shard, δts, rows) per stream"
        );
    }
    Ok(streams)
}

/// The plan of the shards' tables now, where it asks for something else than
/// `current` does. A shard that does not answer in time keeps the current plan
/// (its stream's reopening deals with it); a plan that cannot be made at all
/// (tables of different widths appeared) is an error, as it is from one replay.
async fn refreshed_plan(clients: &mut [ShardClient], current: &FeedPlan) -> Result<Option<FeedPlan>> {
    let mut infos = Vec::with_capacity(clients.len());
    for client in clients.iter_mut() {
        match tokio::time::timeout(REFRESH_TIMEOUT, client.info(pb::InfoRequest {})).await {
            Ok(Ok(info)) => infos.push(info.into_inner()),
            Ok(Err(_)) | Err(_) => return Ok(None),
        }
    }
    match plan_request(&current.base, &infos, current.generation + 1) {
        Ok(new) if new.differs_from(current) => Ok(Some(new)),
        Ok(_) | Err(PlanError::TooSmall(_)) => Ok(None),
        Err(PlanError::Invalid(e)) => Err(LearnerError::Plan(e)),
    }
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
/// a closed queue, or an error (sent as the last item). Over several shards
/// the plan is made again every [`PLAN_REFRESH`] and the streams reopened
/// when it changed.
pub async fn spawn_feed(
    mut clients: Vec<ShardClient>,
    plan: &FeedPlan,
    context: FeedContext,
    tx: std::sync::mpsc::SyncSender<Result<OwnedBatch>>,
    stop: Arc<AtomicBool>,
) -> Result<tokio::task::JoinHandle<()>> {
    let mut plan = plan.clone();
    let mut streams = open_all(&mut clients, &plan, &context).await?;
    // Which streams keep their extra row is drawn per batch, reproducibly.
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(mix(context.seed ^ 0x5EED_F00D));
    let sharded = clients.len() > 1;
    Ok(tokio::spawn(async move {
        let mut next_refresh = Instant::now() + PLAN_REFRESH;
        while !stop.load(Ordering::Relaxed) {
            if sharded && Instant::now() >= next_refresh {
                next_refresh = Instant::now() + PLAN_REFRESH;
                match refreshed_plan(&mut clients, &plan).await {
                    Ok(None) => {}
                    Ok(Some(new)) => match open_all(&mut clients, &new, &context).await {
                        Ok(opened) => {
                            info!(generation = new.generation, dts = ?new.dts, "the tables changed: sampling plan made again");
                            (plan, streams) = (new, opened);
                        }
                        Err(e) => {
                            warn!(error = %e, "the tables changed but the new streams did not open; keeping the plan")
                        }
                    },
                    Err(e) => {
                        let tx = tx.clone();
                        // Whether the queue still takes it or not, the feed ends here.
                        let _ = tokio::task::spawn_blocking(move || tx.send(Err(e)).is_ok()).await;
                        break;
                    }
                }
            }
            let batch_size = plan.base.batch_size;
            let keep = rows_to_keep(&plan.streams, batch_size, &mut rng);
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
    if open_stream.outages_seen == context.stats.shard_losses(shard) {
        context.stats.shard_down(shard);
    }
    let deadline = Instant::now() + context.shard_timeout;
    let mut last = why;
    while Instant::now() < deadline && !stop.load(Ordering::Relaxed) {
        tokio::time::sleep(RETRY_EVERY).await;
        open_stream.attempts += 1;
        let mut request = open_stream.plan.clone();
        request.request.seed =
            Some(stream_seed(context.seed, open_stream.generation, open_stream.index, open_stream.attempts));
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
                open_stream.outages_seen = context.stats.shard_losses(shard);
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
        let seeds: std::collections::HashSet<u64> = (0..3)
            .flat_map(|generation| {
                (0..4).flat_map(move |stream| (0..4).map(move |attempt| stream_seed(7, generation, stream, attempt)))
            })
            .collect();
        assert_eq!(seeds.len(), 48);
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

    /// A replay's `Info` with the given bounds.
    fn bounded(tables: Vec<pb::TableInfo>, min_size: u64) -> pb::ReplayInfo {
        let limits = SampleLimits { max_batch_size: 4096, max_n: 64, min_size };
        pb::ReplayInfo { tables, limits: Some(limits.into()), ..Default::default() }
    }

    /// Per (env, δt, shard): the table's n draw, γ_δt and mean rows per batch
    /// drawn from that shard's part of it.
    type Sampled = std::collections::BTreeMap<(String, i64, usize), (stride_proto::horizon::StepsDraw, f64, f64)>;

    /// What one replay holding every table (transitions summed) samples for
    /// `base`: each table's rows fall on a shard's episodes in proportion to
    /// its transitions, as the replay draws uniformly over the table.
    fn one_replay(base: &pb::SampleRequest, infos: &[pb::ReplayInfo], limits: &SampleLimits) -> Option<Sampled> {
        let mut union: Vec<TableSummary> = Vec::new();
        for t in infos.iter().flat_map(|i| &i.tables) {
            let summary = TableSummary::from(t);
            match union.iter_mut().find(|u| u.key == summary.key) {
                Some(u) => u.transitions += summary.transitions,
                None => union.push(summary),
            }
        }
        let plan = SampleSpec::from_request(base, limits).ok()?.plan(&union, limits).ok()?;
        let mut out = Sampled::new();
        for t in &plan.tables {
            let key = &union[t.table].key;
            for (shard, info) in infos.iter().enumerate() {
                for held in info.tables.iter().filter(|h| TableKey::new(&h.env_id, h.dt) == *key) {
                    let rows = f64::from(base.batch_size) * t.share * held.transitions as f64
                        / union[t.table].transitions as f64;
                    out.insert((key.env_id.clone(), key.dt.micros(), shard), (t.steps, t.gamma, rows));
                }
            }
        }
        Some(out)
    }

    /// What the shards sample when each resolves its stream's request over its own tables.
    fn sharded(plan: &FeedPlan, infos: &[pb::ReplayInfo], limits: &SampleLimits) -> Sampled {
        let mut out = Sampled::new();
        for stream in &plan.streams {
            let own: Vec<TableSummary> = infos[stream.shard].tables.iter().map(TableSummary::from).collect();
            let spec = SampleSpec::from_request(&stream.request, limits).expect("a valid stream request");
            let local = spec.plan(&own, limits).expect("a shard can plan its stream");
            for t in &local.tables {
                let key = &own[t.table].key;
                let entry =
                    out.entry((key.env_id.clone(), key.dt.micros(), stream.shard)).or_insert((t.steps, t.gamma, 0.0));
                assert_eq!((entry.0, entry.1), (t.steps, t.gamma), "streams of one table draw alike");
                entry.2 += stream.rows * t.share;
            }
        }
        out
    }

    #[test]
    fn a_sharded_plan_samples_what_one_replay_holding_every_table_would() {
        use rand::Rng as _;
        let mut rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(24);
        let modes = [
            stride_proto::SampleMode::OneStep,
            stride_proto::SampleMode::Adaptive,
            stride_proto::SampleMode::MaxN,
            stride_proto::SampleMode::Fixed,
        ];
        let (mut compared, mut sharded_layouts) = (0, 0);
        for _ in 0..2000 {
            let shards = rng.random_range(1..=3);
            let min_size = 50;
            let mut infos: Vec<pb::ReplayInfo> = (0..shards).map(|_| bounded(Vec::new(), min_size)).collect();
            for env in ["pendulum", "pendulum-b"] {
                if env == "pendulum-b" && rng.random_bool(0.5) {
                    continue;
                }
                for dt in [0.005, 0.01, 0.02, 0.04] {
                    for info in &mut infos {
                        if rng.random_bool(0.4) {
                            // Transitions at or above the minimum size: below it a holder
                            // does not serve (a documented difference while tables fill).
                            let t = pb::TableInfo { env_id: env.into(), ..table(dt, rng.random_range(min_size..2000)) };
                            info.tables.push(t);
                        }
                    }
                }
            }
            let mut base = pb::SampleRequest {
                batch_size: rng.random_range(1..=512),
                mode: modes[rng.random_range(0..4)].wire() as i32,
                fixed_n: 3,
                gamma: 0.99,
                seed: Some(1),
                ..Default::default()
            };
            if rng.random_bool(0.3) {
                base.horizon_seconds = 0.08;
            }
            if rng.random_bool(0.3) {
                base.discount_scaling = pb::DiscountScaling::Constant as i32;
            }
            if rng.random_bool(0.3) {
                base.mix = pb::Mix::Proportional as i32;
            }
            if rng.random_bool(0.2) {
                base.dt_filter = vec![0.01, 0.04];
            }
            if rng.random_bool(0.2) {
                base.env_id = "pendulum".into();
            }
            let limits = SampleLimits { max_batch_size: 4096, max_n: 64, min_size };
            let one = one_replay(&base, &infos, &limits);
            let plan = plan_request(&base, &infos, 0);
            let (Some(one), Ok(plan)) = (one, plan) else {
                // Both refuse the layout (no table, different dims, too small) or neither does.
                assert!(one_replay(&base, &infos, &limits).is_none() && plan_request(&base, &infos, 0).is_err());
                continue;
            };
            let got = sharded(&plan, &infos, &limits);
            assert_eq!(got.keys().collect::<Vec<_>>(), one.keys().collect::<Vec<_>>(), "tables of {infos:?}");
            for (key, (steps, gamma, rows)) in &one {
                let (s, g, r) = got[key];
                assert_eq!((s, g), (*steps, *gamma), "{key:?}");
                assert!((r - rows).abs() < 1e-9 * f64::from(base.batch_size), "{key:?}: {r} rows, one replay {rows}");
            }
            compared += 1;
            sharded_layouts += usize::from(plan.streams.len() > 1);
        }
        assert!(compared > 500 && sharded_layouts > 300, "{compared} layouts compared, {sharded_layouts} sharded");
    }

    #[test]
    fn a_table_that_appears_during_training_joins_the_plan() {
        let base = base_request(&config(2));
        let before = [bounded(vec![table(0.01, 500)], 64), bounded(vec![table(0.005, 500)], 64)];
        let first = plan_request(&base, &before, 0).expect("plan");
        assert_eq!((first.dts.clone(), first.streams[0].request.horizon_seconds), (vec![0.005, 0.01], 0.01));
        // A coarser table arrives on shard 1, first below the minimum size:
        // N moves to it at once (as in one replay), it joins the mix once ready.
        let small = [bounded(vec![table(0.01, 500)], 64), bounded(vec![table(0.005, 500), table(0.02, 10)], 64)];
        let filling = plan_request(&base, &small, 1).expect("plan");
        assert_eq!(filling.dts, vec![0.005, 0.01, 0.02], "matched, one waiting");
        assert_eq!(rows(&filling), vec![(0, vec![0.01], 128), (1, vec![0.005], 128)]);
        assert!(filling.streams.iter().all(|s| s.request.horizon_seconds == 0.02 && s.request.reference_dt == 0.02));
        assert!(filling.differs_from(&first));
        let after = [bounded(vec![table(0.01, 500)], 64), bounded(vec![table(0.005, 500), table(0.02, 100)], 64)];
        let joined = plan_request(&base, &after, 2).expect("plan");
        assert_eq!(joined.dts, vec![0.005, 0.01, 0.02]);
        assert_eq!(rows(&joined), vec![(0, vec![0.01], 86), (1, vec![0.005, 0.02], 171)]);
        assert!(joined.differs_from(&filling) && !joined.differs_from(&joined.clone()));
        // New streams draw new rows: their seeds are not the first plan's.
        assert!(joined.streams.iter().all(|s| first.streams.iter().all(|f| f.request.seed != s.request.seed)));
        // A δt-conditioned learner keeps its δts.
        let mut pinned = first.clone();
        pinned.pin_dts();
        let kept = plan_request(&pinned.base, &after, 2).expect("plan");
        assert_eq!(kept.dts, vec![0.005, 0.01]);
        assert!(kept.streams.iter().all(|s| s.request.horizon_seconds == 0.01 && s.request.reference_dt == 0.01));
    }

    #[test]
    fn a_holder_below_its_minimum_size_leaves_the_tables_rows_to_the_others() {
        let base = base_request(&config(2));
        let infos = [bounded(vec![table(0.02, 500), table(0.01, 500)], 64), bounded(vec![table(0.02, 20)], 64)];
        let plan = plan_request(&base, &infos, 0).expect("plan");
        assert_eq!(rows(&plan), vec![(0, vec![0.02, 0.01], 256)]);
        // No holder at its minimum size: the table waits, like a small table in one replay.
        let waiting = [bounded(vec![table(0.02, 40)], 64), bounded(vec![table(0.02, 40)], 64)];
        assert!(matches!(plan_request(&base, &waiting, 0), Err(PlanError::TooSmall(_))));
    }
}
