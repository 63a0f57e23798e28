//! The tonic `ReplayService`: Sample, SampleStream, Info and Insert.
//!
//! Sampling holds the store's read lock only while copying rows, so ingest and
//! many samplers interleave. A request whose tables are below the minimum size
//! waits for data up to its gRPC deadline, or fails with `FAILED_PRECONDITION`
//! when it has none; streams wait until data arrives. `Insert` replies only
//! once its chunks are durable.
//!
//! # Layout
//! - [`ReplayGrpc`] — the service implementation over a [`ReplayCore`].
//! - `next_batch` — plan, rate-limit, sample: shared by unary and stream.
//! - `grpc_timeout` — the `grpc-timeout` header as a deadline.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use stride_proto::pb::replay_service_server::ReplayService;
use stride_proto::pb::{self, Batch, InfoRequest, InsertAck, ReplayInfo, SampleRequest};
use stride_proto::tonic::{self, Request, Response, Status, Streaming};
use stride_proto::{ChunkView, ServiceError};
use tokio_stream::{Stream, StreamExt};
use tracing::{info, instrument, warn};

use crate::core::{Offered, ReplayCore};
use crate::sampler::{BatchBuffers, sample_into};
use crate::store::{IngestOutcome, Origin};
use crate::validation::Rejection;
use stride_proto::sample_plan::{PlanError, SamplePlan, SampleSpec};

/// Batches above this many rows are built on a blocking thread.
const INLINE_ROWS: usize = 4096;
/// How long an `Insert` waits for its chunks to be flushed before it fails.
const DURABLE_WAIT: Duration = Duration::from_secs(10);

/// The gRPC front end of the replay.
#[derive(Debug, Clone)]
pub struct ReplayGrpc {
    core: Arc<ReplayCore>,
    default_prefetch: u32,
    token: Option<Arc<stride_service::auth::BearerToken>>,
    reads: Arc<stride_service::auth::ReadAccess>,
}

impl ReplayGrpc {
    /// A service over `core` whose `Insert` requires `token` and whose reads
    /// (`Sample`, `SampleStream`, `Info`) require `read_token` or `token`
    /// (with no read token, `token`; with neither, nothing).
    pub fn with_tokens(
        core: Arc<ReplayCore>,
        default_prefetch: u32,
        token: Option<stride_service::auth::BearerToken>,
        read_token: Option<stride_service::auth::BearerToken>,
    ) -> Self {
        let reads = Arc::new(stride_service::auth::ReadAccess::new(read_token, token.clone()));
        Self { core, default_prefetch, token: token.map(Arc::new), reads }
    }

    /// Refuses (counted, logged) a read without a token allowed to read.
    fn check_read<T>(&self, rpc: &'static str, request: &Request<T>) -> Result<(), Status> {
        self.reads.check(request.metadata()).inspect_err(|status| {
            warn!(rpc, remote = ?request.remote_addr(), reason = status.message(), "read refused: not authenticated");
            self.core.count_unauthenticated();
        })
    }
}

fn new_rng(seed: Option<u64>) -> Pcg64Mcg {
    match seed {
        Some(seed) => Pcg64Mcg::seed_from_u64(seed),
        None => Pcg64Mcg::from_rng(&mut rand::rng()),
    }
}

/// Parses the `grpc-timeout` header (`<digits><unit>`, unit in H M S m u n).
fn grpc_timeout(metadata: &tonic::metadata::MetadataMap) -> Option<Duration> {
    let value = metadata.get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = value.split_at(value.len().checked_sub(1)?);
    let amount: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(amount * 3600),
        "M" => Duration::from_secs(amount * 60),
        "S" => Duration::from_secs(amount),
        "m" => Duration::from_millis(amount),
        "u" => Duration::from_micros(amount),
        "n" => Duration::from_nanos(amount),
        _ => return None,
    })
}

/// How long a request may wait for data or the rate limiter.
#[derive(Debug, Clone, Copy)]
enum Wait {
    /// Fail at once if the tables are too small.
    Never,
    /// Wait until this instant.
    Until(Instant),
    /// Wait until data arrives or the service stops.
    Forever,
}

async fn next_batch(
    core: &Arc<ReplayCore>,
    spec: &SampleSpec,
    rng: &mut Pcg64Mcg,
    wait: Wait,
) -> Result<Batch, Status> {
    loop {
        // Register for the wake-up before checking, so an insert in between is not missed.
        let arrived = core.limiter.data_arrived();
        let plan = spec.plan(core.store.read().tables(), &core.limits);
        let blocked = match plan {
            Err(PlanError::Invalid(e)) => return Err(e.into()),
            Err(PlanError::TooSmall(why)) => why,
            Ok(plan) => {
                if core.limiter.try_sample(spec.batch_size) {
                    let rows = spec.batch_size;
                    let batch = if rows <= INLINE_ROWS {
                        build(core, &plan, rng)
                    } else {
                        // Large batches go to a blocking thread; the generator travels
                        // with them and comes back, so draws stay one reproducible stream.
                        let core = Arc::clone(core);
                        let mut moved = rng.clone();
                        let (batch, moved) = tokio::task::spawn_blocking(move || {
                            let batch = build(&core, &plan, &mut moved);
                            (batch, moved)
                        })
                        .await
                        .map_err(|e| Status::internal(format!("sampler task failed: {e}")))?;
                        *rng = moved;
                        batch
                    }?;
                    core.samples_served.fetch_add(rows as u64, Ordering::Relaxed);
                    return Ok(batch);
                }
                "the samples-per-insert limit is waiting for inserts".to_string()
            }
        };
        if core.shutdown.load(Ordering::Relaxed) {
            return Err(ServiceError::Unavailable("replay is shutting down".into()).into());
        }
        match wait {
            Wait::Never => return Err(ServiceError::FailedPrecondition(blocked).into()),
            Wait::Until(deadline) => {
                if tokio::time::timeout_at(deadline.into(), arrived).await.is_err() {
                    return Err(ServiceError::DeadlineExceeded(format!("deadline passed: {blocked}")).into());
                }
            }
            Wait::Forever => {
                // Wake periodically to notice shutdown even without inserts.
                let _ = tokio::time::timeout(Duration::from_millis(200), arrived).await;
            }
        }
    }
}

fn build(core: &ReplayCore, plan: &SamplePlan, rng: &mut Pcg64Mcg) -> Result<Batch, Status> {
    let mut buffers = BatchBuffers::default();
    let store = core.store.read();
    sample_into(&store, plan, rng, &mut buffers)
        .map_err(|e| Status::from(ServiceError::FailedPrecondition(e.to_string())))?;
    drop(store);
    Ok(buffers.to_proto())
}

type BatchStream = Pin<Box<dyn Stream<Item = Result<Batch, Status>> + Send>>;

#[tonic::async_trait]
impl ReplayService for ReplayGrpc {
    #[instrument(skip_all, fields(batch_size = request.get_ref().batch_size, mode = request.get_ref().mode))]
    async fn sample(&self, request: Request<SampleRequest>) -> Result<Response<Batch>, Status> {
        self.check_read("Sample", &request)?;
        let wait = grpc_timeout(request.metadata()).map_or(Wait::Never, |t| Wait::Until(Instant::now() + t));
        let spec = SampleSpec::from_request(request.get_ref(), &self.core.limits).inspect_err(|e| {
            warn!(error = %e, "sample request refused");
        })?;
        let mut rng = new_rng(spec.seed);
        next_batch(&self.core, &spec, &mut rng, wait).await.map(Response::new)
    }

    type SampleStreamStream = BatchStream;

    #[instrument(skip_all, fields(batch_size = request.get_ref().batch_size, mode = request.get_ref().mode))]
    async fn sample_stream(&self, request: Request<SampleRequest>) -> Result<Response<BatchStream>, Status> {
        self.check_read("SampleStream", &request)?;
        let wait = grpc_timeout(request.metadata()).map_or(Wait::Forever, |t| Wait::Until(Instant::now() + t));
        let spec = SampleSpec::from_request(request.get_ref(), &self.core.limits)?;
        let prefetch = spec.prefetch.unwrap_or(self.default_prefetch).max(1) as usize;
        let (tx, rx) = tokio::sync::mpsc::channel(prefetch);
        let core = Arc::clone(&self.core);
        info!(prefetch, "sample stream opened");
        tokio::spawn(async move {
            let mut rng = new_rng(spec.seed);
            loop {
                let batch = next_batch(&core, &spec, &mut rng, wait).await;
                let failed = batch.is_err();
                if tx.send(batch).await.is_err() || failed {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(tokio_stream::wrappers::ReceiverStream::new(rx))))
    }

    async fn info(&self, request: Request<InfoRequest>) -> Result<Response<ReplayInfo>, Status> {
        self.check_read("Info", &request)?;
        Ok(Response::new(self.core.info()))
    }

    /// Stores the streamed chunks and answers once every one of them is
    /// durable (in a flushed MCAP segment when recording): the reply is the
    /// acknowledgement, and a client that gets none sends the chunks again.
    #[instrument(skip_all)]
    async fn insert(&self, request: Request<Streaming<pb::Chunk>>) -> Result<Response<InsertAck>, Status> {
        if let Err(status) = stride_service::auth::check_optional(self.token.as_deref(), request.metadata()) {
            warn!(remote = ?request.remote_addr(), reason = status.message(), "insert refused: not authenticated");
            self.core.count_unauthenticated();
            return Err(status);
        }
        let mut stream = request.into_inner();
        let mut ack = InsertAck::default();
        let mut last_ticket = 0;
        while let Some(chunk) = stream.next().await {
            let chunk = chunk?;
            let offered = match ChunkView::from_proto(&chunk) {
                Ok(view) => tokio::task::block_in_place(|| self.core.offer(&Origin::Live, &view, true)),
                Err(layout) => {
                    let rejection = Rejection::from(layout);
                    self.core.reject_unviewable(
                        &Origin::Live,
                        chunk.actor_id,
                        chunk.incarnation,
                        chunk.sequence,
                        &rejection,
                    );
                    Some(Offered { outcome: IngestOutcome::Rejected(rejection), ticket: 0 })
                }
            };
            let Some(Offered { outcome, ticket }) = offered else {
                return Err(ServiceError::Unavailable("replay is shutting down".into()).into());
            };
            last_ticket = last_ticket.max(ticket);
            match outcome {
                IngestOutcome::Stored { .. } => ack.accepted += 1,
                IngestOutcome::Duplicate => ack.duplicates += 1,
                IngestOutcome::Rejected(r) => {
                    ack.rejected += 1;
                    if ack.first_error.is_empty() {
                        ack.first_error = r.to_string();
                    }
                }
            }
        }
        let core = Arc::clone(&self.core);
        let durable = tokio::task::spawn_blocking(move || core.wait_durable(last_ticket, DURABLE_WAIT))
            .await
            .map_err(|e| Status::internal(format!("durability wait failed: {e}")))?;
        if !durable {
            return Err(ServiceError::Unavailable(format!(
                "the chunks were stored but not flushed to the recording within {DURABLE_WAIT:?}; send them again"
            ))
            .into());
        }
        Ok(Response::new(ack))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeout_units() {
        let mut md = tonic::metadata::MetadataMap::new();
        md.insert("grpc-timeout", "250m".parse().unwrap());
        assert_eq!(grpc_timeout(&md), Some(Duration::from_millis(250)));
        md.insert("grpc-timeout", "3S".parse().unwrap());
        assert_eq!(grpc_timeout(&md), Some(Duration::from_secs(3)));
        md.insert("grpc-timeout", "x".parse().unwrap());
        assert_eq!(grpc_timeout(&md), None);
    }
}
