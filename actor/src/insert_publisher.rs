//! Publishes chunks to a replay on another host over gRPC `Insert`: the
//! `Insert` transport of the sender core ([`crate::sender::Batched`]), whose
//! rules (S1–S12) are `docs/PROTOCOL.md`. Nothing the replay has not made
//! durable is forgotten.
//!
//! The core decides what goes out and when (calls of at most
//! [`MAX_CALL_CHUNKS`](crate::sender::MAX_CALL_CHUNKS), oldest first, one at a
//! time; the whole unconfirmed backlog again after a failed call, with
//! back-off); this file makes the calls. A call runs on a background thread
//! while the actor steps on, since the replay answers only once every chunk
//! of the call is durable. A failed call drops the connection: the replay may
//! come back on the same address, and a restarted replay (`--resume`) drops
//! the chunks it already holds as duplicates.
//!
//! What is gRPC's, and so decided here (S11): a call refused as
//! `UNAUTHENTICATED`, `PERMISSION_DENIED` or `INVALID_ARGUMENT`, or a TLS
//! handshake that rejects the replay's certificate, is final — publishing fails
//! at once with [`ActorError::Refused`] instead of retrying into the confirm
//! timeout. Everything else (unavailable, deadline, a replay restarting) is
//! retried.
//!
//! # Layout
//! - [`InsertPublisher`] — the calls, carried out for the core.
//! - [`InsertStats`] — its counters.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use stride_proto::ChunkView;
use stride_proto::pb::{self, replay_service_client::ReplayServiceClient};
use stride_proto::tonic::transport::Endpoint;
use stride_proto::tonic::{Code, Status};
use tokio::sync::oneshot;
use tracing::{debug, warn};

use crate::error::{ActorError, Result};
use crate::sender::{Batched, CallFailure, Held, Room, SendPlan, SenderRules};

/// Bound on one `Insert` call (the replay itself waits up to 10 s for durability).
const CALL_TIMEOUT: Duration = Duration::from_secs(15);
/// Bound on connecting to the replay.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);
/// Pause between two checks while waiting for room or a reply.
const POLL: Duration = Duration::from_millis(2);

/// Counters of an [`InsertPublisher`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct InsertStats {
    /// Chunks handed to the publisher.
    pub chunks: u64,
    /// `Insert` calls that succeeded.
    pub calls: u64,
    /// Calls that failed and were retried.
    pub failed_calls: u64,
    /// Chunks not confirmed (when the stats were taken).
    pub unconfirmed: u64,
}

impl Held for pb::Chunk {
    fn sequence(&self) -> u64 {
        self.sequence
    }
    fn ends_episode(&self) -> bool {
        self.terminal || self.truncated
    }
}

type Client = ReplayServiceClient<stride_service::client::Authed>;

/// How one call ended.
#[derive(Debug)]
enum CallOutcome {
    Confirmed(pb::InsertAck),
    Failed { failure: CallFailure, reason: String },
}

/// The call in flight: its reply arrives with the connection it used.
type InFlight = oneshot::Receiver<(Option<Client>, CallOutcome)>;

/// An actor's connection to a remote replay.
#[derive(Debug)]
pub struct InsertPublisher {
    addr: String,
    endpoint: Endpoint,
    runtime: tokio::runtime::Runtime,
    client: Option<Client>,
    core: Batched<pb::Chunk>,
    in_flight: Option<InFlight>,
    abort: Arc<AtomicBool>,
    stats: InsertStats,
    token: Option<stride_service::auth::BearerToken>,
    /// Why the replay refused a call for good (S11).
    refusal: Option<String>,
}

impl InsertPublisher {
    /// A publisher to the replay at `addr` (`http://host:port`, or `https://`
    /// verified against `tls_ca`); connects lazily.
    pub fn new(
        addr: &str,
        confirm_timeout: Duration,
        token: Option<stride_service::auth::BearerToken>,
        tls_ca: Option<&std::path::Path>,
    ) -> Result<Self> {
        let endpoint = stride_service::auth::client_endpoint(addr, tls_ca)
            .map_err(|e| ActorError::InvalidConfig { problems: vec![format!("replay: {e}")] })?;
        // One worker: the call in flight runs while the actor steps.
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("stride-insert")
            .enable_all()
            .build()
            .map_err(|e| ActorError::transport("start the gRPC runtime", e))?;
        let actor_id = 0; // Insert replies confirm calls, not an actor's receipts.
        Ok(Self {
            addr: addr.to_owned(),
            endpoint,
            runtime,
            client: None,
            core: Batched::new(actor_id, SenderRules { confirm_timeout, ..SenderRules::default() }),
            in_flight: None,
            abort: Arc::new(AtomicBool::new(false)),
            stats: InsertStats::default(),
            token,
            refusal: None,
        })
    }

    /// The replay's address.
    pub fn addr(&self) -> &str {
        &self.addr
    }

    /// Set to stop waiting: a blocked publish returns [`ActorError::Interrupted`].
    pub fn abort_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.abort)
    }

    /// Counters so far.
    pub fn stats(&self) -> InsertStats {
        InsertStats { unconfirmed: self.core.backlog().len() as u64, ..self.stats }
    }

    /// Keeps `chunk` and starts a call when the core says one is due; waits
    /// while the backlog is full (S4).
    pub fn publish(&mut self, chunk: &ChunkView<'_>) -> Result<()> {
        loop {
            self.pump()?;
            match self.core.room(Instant::now()) {
                Room::Yes => break,
                Room::GiveUp { chunks, waited } => return Err(ActorError::Unconfirmed { chunks, waited }),
                Room::Wait => {}
            }
            if self.abort.load(Ordering::Relaxed) {
                return Err(ActorError::Interrupted);
            }
            std::thread::sleep(POLL);
        }
        let proto = chunk.to_proto();
        let incarnation = proto.incarnation;
        self.stats.chunks += 1;
        let plan = self.core.offer(proto, incarnation, Instant::now());
        self.start(plan);
        Ok(())
    }

    /// Sends until every kept chunk is confirmed (S12); `Ok(false)` if
    /// `timeout` passes or `shutdown` is set first.
    pub fn flush(&mut self, timeout: Duration, shutdown: &AtomicBool) -> Result<bool> {
        self.core.drain();
        let start = Instant::now();
        loop {
            match self.pump() {
                Err(ActorError::Interrupted) => return Ok(false),
                other => other?,
            }
            if self.core.backlog().is_empty() {
                return Ok(true);
            }
            if shutdown.load(Ordering::Relaxed) || start.elapsed() >= timeout {
                warn!(replay = %self.addr, unconfirmed_chunks = self.core.backlog().len(), "replay did not confirm the last chunks");
                return Ok(false);
            }
            std::thread::sleep(POLL);
        }
    }

    /// Takes the reply of the call in flight if it has come, then starts the
    /// next call if one is due.
    fn pump(&mut self) -> Result<()> {
        if let Some(reason) = &self.refusal {
            return Err(ActorError::Refused { replay: self.addr.clone(), reason: reason.clone() });
        }
        if let Some(mut call) = self.in_flight.take() {
            match call.try_recv() {
                Err(oneshot::error::TryRecvError::Empty) => self.in_flight = Some(call),
                Err(oneshot::error::TryRecvError::Closed) => {
                    self.finished(
                        None,
                        CallOutcome::Failed {
                            failure: CallFailure::Transient,
                            reason: "the call's task ended without a reply".into(),
                        },
                    );
                }
                Ok((client, outcome)) => self.finished(client, outcome),
            }
        }
        if let Some(reason) = &self.refusal {
            return Err(ActorError::Refused { replay: self.addr.clone(), reason: reason.clone() });
        }
        if self.in_flight.is_none() {
            let plan = self.core.poll(Instant::now());
            self.start(plan);
        }
        Ok(())
    }

    /// Starts the planned call in the background.
    fn start(&mut self, plan: SendPlan) {
        let SendPlan::Send { range, resend } = plan else { return };
        let chunks: Vec<pb::Chunk> = range.filter_map(|i| self.core.backlog().get(i).cloned()).collect();
        debug!(replay = %self.addr, chunks = chunks.len(), retry = resend.is_some(), "insert call");
        let request = stride_proto::tonic::Request::new(tokio_stream::iter(chunks));
        let (endpoint, token) = (self.endpoint.clone(), self.token.clone());
        // A re-send after a failure goes over a fresh connection (S10).
        let client = if resend.is_some() { None } else { self.client.take() };
        let (reply, in_flight) = oneshot::channel();
        self.runtime.spawn(async move {
            let outcome = call(endpoint, token, client, request).await;
            let _ = reply.send(outcome);
        });
        self.in_flight = Some(in_flight);
    }

    fn finished(&mut self, client: Option<Client>, outcome: CallOutcome) {
        match outcome {
            CallOutcome::Confirmed(ack) => {
                self.client = client;
                // Every chunk of the call is durable (or refused for its content, counted there).
                self.core.call_succeeded(drop);
                self.stats.calls += 1;
                if ack.rejected > 0 {
                    warn!(replay = %self.addr, rejected = ack.rejected, first_error = %ack.first_error, "replay refused chunks");
                }
                debug!(accepted = ack.accepted, duplicates = ack.duplicates, "insert confirmed");
            }
            CallOutcome::Failed { failure, reason } => {
                self.client = None;
                self.stats.failed_calls += 1;
                match self.core.call_failed(failure, Instant::now()) {
                    Some(pause) => warn!(
                        replay = %self.addr,
                        error = %reason,
                        unconfirmed_chunks = self.core.backlog().len(),
                        retry_in_ms = pause.as_millis(),
                        "insert failed; the chunks are kept and sent again"
                    ),
                    None => {
                        warn!(replay = %self.addr, error = %reason, "the replay refused the insert; not retrying");
                        self.refusal = Some(reason);
                    }
                }
            }
        }
    }
}

/// One `Insert` call over `client` (connecting first if there is none).
async fn call(
    endpoint: Endpoint,
    token: Option<stride_service::auth::BearerToken>,
    mut client: Option<Client>,
    request: stride_proto::tonic::Request<tokio_stream::Iter<std::vec::IntoIter<pb::Chunk>>>,
) -> (Option<Client>, CallOutcome) {
    if client.is_none() {
        match endpoint.connect_timeout(CONNECT_TIMEOUT).connect().await {
            Ok(channel) => {
                let channel = stride_service::client::authed(channel, token);
                client =
                    Some(ReplayServiceClient::new(channel).max_encoding_message_size(stride_proto::MAX_MESSAGE_BYTES));
            }
            Err(e) => {
                let tls = stride_service::auth::tls_rejection(&e);
                let failure = if tls.is_some() { CallFailure::Final } else { CallFailure::Transient };
                let reason = tls.map_or_else(|| format!("connect: {e}"), |why| format!("TLS: {why}"));
                return (None, CallOutcome::Failed { failure, reason });
            }
        }
    }
    let Some(c) = client.as_mut() else {
        return (None, CallOutcome::Failed { failure: CallFailure::Transient, reason: "no connection".into() });
    };
    let outcome = match tokio::time::timeout(CALL_TIMEOUT, c.insert(request)).await {
        Ok(Ok(reply)) => CallOutcome::Confirmed(reply.into_inner()),
        Ok(Err(status)) => CallOutcome::Failed {
            failure: classify(&status),
            reason: format!("insert: {:?}: {}", status.code(), status.message()),
        },
        Err(_) => CallOutcome::Failed {
            failure: CallFailure::Transient,
            reason: format!("insert: no reply within {CALL_TIMEOUT:?}"),
        },
    };
    (client, outcome)
}

/// S11: which refusals are final.
fn classify(status: &Status) -> CallFailure {
    match status.code() {
        Code::Unauthenticated | Code::PermissionDenied | Code::InvalidArgument => CallFailure::Final,
        // A TLS failure during the call's own connection attempt.
        _ if stride_service::auth::tls_rejection(status).is_some() => CallFailure::Final,
        _ => CallFailure::Transient,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn s11_token_permission_and_malformed_calls_are_final_the_rest_transient() {
        for code in [Code::Unauthenticated, Code::PermissionDenied, Code::InvalidArgument] {
            assert_eq!(classify(&Status::new(code, "no")), CallFailure::Final, "{code:?}");
        }
        for code in [Code::Unavailable, Code::DeadlineExceeded, Code::ResourceExhausted, Code::Internal] {
            assert_eq!(classify(&Status::new(code, "later")), CallFailure::Transient, "{code:?}");
        }
    }
}
