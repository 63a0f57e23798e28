//! The `PolicyService`: the latest policy version for actors, evaluators and
//! anyone with a gRPC client.
//!
//! The trainer publishes into a [`PolicyHub`] (a `tokio::sync::watch` of the
//! latest version); `WatchPolicy` streams every new version to each subscriber
//! without restart, `GetPolicy` returns the latest bytes, `Act` runs the latest
//! weights on the caller's observations, and `ReportPlayed` records which
//! evaluators have played which version, so that a trainer holding for its
//! evaluators ([`PolicyHub::wait_played`]) publishes no version they would skip.
//!
//! # Layout
//! - [`Published`], [`PolicyHub`] — versions and their distribution.
//! - [`PlayedBook`], [`NotPublished`], [`HoldOutcome`] — who played what, a refused
//!   report, and how a hold ended.
//! - [`PolicyGrpc`] — the tonic service.

use std::collections::{BTreeMap, BTreeSet};
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use parking_lot::{Condvar, Mutex};

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use stride_proto::ServiceError;
use stride_proto::pb::policy_service_server::PolicyService;
use stride_proto::pb::{
    ActRequest, ActResponse, GetPolicyRequest, PolicyVersion, ReportPlayedRequest, ReportPlayedResponse,
    WatchPolicyRequest,
};
use stride_proto::tonic::{self, Request, Response, Status};
use tokio::sync::watch;
use tokio_stream::wrappers::WatchStream;
use tokio_stream::{Stream, StreamExt as _};
use tracing::instrument;

use stride_policy::tanh_gaussian::standard_normal;
use stride_policy::weights::{PolicyWeights, WeightsError};

/// One published version.
#[derive(Debug)]
pub struct Published {
    /// Its wire form.
    pub version: PolicyVersion,
    /// Its weights, ready to act.
    pub weights: PolicyWeights,
}

/// Which evaluators have played which recent version.
///
/// Only the latest two versions are kept: a trainer holds for the version
/// before the one it is about to publish, so older reports are never asked for.
#[derive(Debug, Default)]
pub struct PlayedBook {
    by_version: BTreeMap<u64, BTreeSet<u32>>,
}

impl PlayedBook {
    /// Records `actor_id` as having played `version`; the distinct evaluators
    /// of that version so far.
    fn record(&mut self, actor_id: u32, version: u64) -> u32 {
        let players = self.by_version.entry(version).or_default();
        players.insert(actor_id);
        let count = u32::try_from(players.len()).unwrap_or(u32::MAX);
        // Keep the two newest versions reported (bounded memory).
        while self.by_version.len() > 2 {
            self.by_version.pop_first();
        }
        count
    }

    /// Distinct evaluators that reported `version`.
    fn players(&self, version: u64) -> u32 {
        self.by_version.get(&version).map_or(0, |p| u32::try_from(p.len()).unwrap_or(u32::MAX))
    }
}

/// A played report of a version the learner has not published.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{version} has not been published (latest: {})", latest.map_or_else(|| "none".to_owned(), |l| l.to_string()))]
pub struct NotPublished {
    /// The reported version.
    pub version: u64,
    /// The newest published one, if any.
    pub latest: Option<u64>,
}

/// How [`PolicyHub::wait_played`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldOutcome {
    /// Enough evaluators reported the version.
    Played,
    /// The timeout passed first (an evaluator is gone or stuck).
    TimedOut,
    /// `stop` was set.
    Stopped,
}

/// The latest version, its subscribers and the evaluators' reports.
#[derive(Debug)]
pub struct PolicyHub {
    tx: watch::Sender<Option<Arc<Published>>>,
    played: Mutex<PlayedBook>,
    reported: Condvar,
    /// Reports refused (a version not yet published): `stride_learner_refused_played_reports_total`.
    refused_reports: AtomicU64,
}

impl Default for PolicyHub {
    fn default() -> Self {
        Self {
            tx: watch::channel(None).0,
            played: Mutex::new(PlayedBook::default()),
            reported: Condvar::new(),
            refused_reports: AtomicU64::new(0),
        }
    }
}

impl PolicyHub {
    /// Publishes `weights` (its `version` and `step` fields say which).
    pub fn publish(&self, weights: PolicyWeights) -> Result<(), WeightsError> {
        let bytes = weights.to_safetensors()?;
        let version = PolicyVersion { version: weights.version, step: weights.step, safetensors: bytes.into() };
        self.tx.send_replace(Some(Arc::new(Published { version, weights })));
        Ok(())
    }

    /// The latest version, if any.
    pub fn latest(&self) -> Option<Arc<Published>> {
        self.tx.borrow().clone()
    }

    fn subscribe(&self) -> watch::Receiver<Option<Arc<Published>>> {
        self.tx.subscribe()
    }

    /// Records that evaluator `actor_id` played `version`: the distinct
    /// evaluators of that version so far.
    pub fn report_played(&self, actor_id: u32, version: u64) -> Result<u32, NotPublished> {
        let latest = self.latest().map(|p| p.version.version);
        if latest.is_none_or(|l| version > l) {
            self.refused_reports.fetch_add(1, Ordering::Relaxed);
            return Err(NotPublished { version, latest });
        }
        let count = self.played.lock().record(actor_id, version);
        self.reported.notify_all();
        Ok(count)
    }

    /// Reports refused so far by [`Self::report_played`].
    pub fn refused_reports(&self) -> u64 {
        self.refused_reports.load(Ordering::Relaxed)
    }

    /// Blocks until `evaluators` distinct evaluators reported `version`, `stop`
    /// is set, or `timeout` passes.
    pub fn wait_played(&self, version: u64, evaluators: u32, timeout: Duration, stop: &AtomicBool) -> HoldOutcome {
        let deadline = Instant::now() + timeout;
        let mut book = self.played.lock();
        loop {
            if book.players(version) >= evaluators {
                return HoldOutcome::Played;
            }
            if stop.load(Ordering::Relaxed) {
                return HoldOutcome::Stopped;
            }
            let now = Instant::now();
            if now >= deadline {
                return HoldOutcome::TimedOut;
            }
            // Wake up regularly to notice `stop`, which sets no condition.
            self.reported.wait_for(&mut book, (deadline - now).min(Duration::from_millis(100)));
        }
    }
}

/// The tonic service over a hub.
#[derive(Debug, Clone)]
pub struct PolicyGrpc {
    hub: Arc<PolicyHub>,
    token: Option<Arc<stride_service::auth::BearerToken>>,
}

impl PolicyGrpc {
    /// A service answering from `hub`.
    pub fn new(hub: Arc<PolicyHub>) -> Self {
        Self { hub, token: None }
    }

    /// A service whose RPCs (all of which expose weights) require `token`.
    pub fn with_token(hub: Arc<PolicyHub>, token: Option<stride_service::auth::BearerToken>) -> Self {
        Self { hub, token: token.map(Arc::new) }
    }

    fn authorize<T>(&self, request: &Request<T>) -> Result<(), Status> {
        stride_service::auth::check_optional(self.token.as_deref(), request.metadata()).inspect_err(|status| {
            tracing::warn!(remote = ?request.remote_addr(), reason = status.message(), "policy request refused: not authenticated");
        })
    }

    fn latest(&self) -> Result<Arc<Published>, Status> {
        self.hub.latest().ok_or_else(|| ServiceError::FailedPrecondition("no policy published yet".into()).into())
    }
}

fn to_status(e: WeightsError) -> Status {
    match e {
        WeightsError::Input { field, message } => ServiceError::invalid(field, message).into(),
        WeightsError::Format(m) => ServiceError::Internal(m).into(),
    }
}

type VersionStream = Pin<Box<dyn Stream<Item = Result<PolicyVersion, Status>> + Send>>;

#[tonic::async_trait]
impl PolicyService for PolicyGrpc {
    type WatchPolicyStream = VersionStream;

    async fn watch_policy(&self, request: Request<WatchPolicyRequest>) -> Result<Response<VersionStream>, Status> {
        self.authorize(&request)?;
        // `None` until the first send: version 0 is a version like any other
        // (an `after = 0` default once hid it, so a subscriber waited for the
        // first publication after update 0; issue 8).
        let mut after = request.get_ref().after_version;
        // The current version first, then every later one; a subscriber too
        // slow to see each version gets the newest (a watch keeps one value).
        let stream = WatchStream::new(self.hub.subscribe()).filter_map(move |current| {
            let published = current?;
            let version = published.version.version;
            after.is_none_or(|a| version > a).then(|| {
                after = Some(version);
                Ok(published.version.clone())
            })
        });
        Ok(Response::new(Box::pin(stream)))
    }

    async fn get_policy(&self, request: Request<GetPolicyRequest>) -> Result<Response<PolicyVersion>, Status> {
        self.authorize(&request)?;
        Ok(Response::new(self.latest()?.version.clone()))
    }

    #[instrument(skip_all, fields(rows = request.get_ref().obs.len()))]
    async fn act(&self, request: Request<ActRequest>) -> Result<Response<ActResponse>, Status> {
        self.authorize(&request)?;
        let req = request.into_inner();
        let published = self.latest()?;
        let w = &published.weights;
        let ad = w.head.act_dim;
        let rows = req.obs.len().checked_div(w.obs_dim).unwrap_or(0);
        let mut eps = vec![0.0f32; if req.deterministic { 0 } else { rows * ad }];
        if !req.deterministic {
            let mut rng = match req.seed {
                Some(seed) => Pcg64Mcg::seed_from_u64(seed),
                None => Pcg64Mcg::from_rng(&mut rand::rng()),
            };
            standard_normal(&mut rng, &mut eps);
        }
        let action = w.act(&req.obs, req.dt, req.deterministic, &eps).map_err(to_status)?;
        Ok(Response::new(ActResponse { action, act_dim: ad as u32, version: published.version.version }))
    }

    async fn report_played(
        &self,
        request: Request<ReportPlayedRequest>,
    ) -> Result<Response<ReportPlayedResponse>, Status> {
        self.authorize(&request)?;
        let remote = request.remote_addr();
        let ReportPlayedRequest { actor_id, version } = request.into_inner();
        match self.hub.report_played(actor_id, version) {
            Ok(evaluators) => Ok(Response::new(ReportPlayedResponse { evaluators })),
            Err(problem) => {
                tracing::warn!(?remote, actor_id, version, %problem, "played report refused");
                Err(ServiceError::invalid("version", problem.to_string()).into())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;
    use tokio_stream::StreamExt;

    use super::*;
    use stride_policy::linear::Init;
    use stride_policy::mlp::Mlp;
    use stride_policy::tanh_gaussian::TanhGaussianHead;

    fn weights(version: u64) -> PolicyWeights {
        let mut rng = Pcg64Mcg::seed_from_u64(version);
        PolicyWeights {
            net: Mlp::new(&[3, 8, 2], Init::LecunNormal, Init::LecunNormal, &mut rng),
            head: TanhGaussianHead::new(1),
            obs_dim: 3,
            dt: None,
            action_scale: 2.0,
            version,
            step: version * 10,
        }
    }

    async fn next_version(stream: &mut VersionStream) -> Option<u64> {
        match tokio::time::timeout(Duration::from_millis(300), stream.next()).await {
            Ok(Some(Ok(v))) => Some(v.version),
            _ => None,
        }
    }

    #[tokio::test]
    async fn a_new_watcher_gets_version_zero_at_once() -> Result<(), Box<dyn std::error::Error>> {
        tokio::time::timeout(Duration::from_secs(10), async {
            let hub = Arc::new(PolicyHub::default());
            hub.publish(weights(0))?;
            let service = PolicyGrpc::new(Arc::clone(&hub));
            let mut fresh =
                service.watch_policy(Request::new(WatchPolicyRequest { after_version: None })).await?.into_inner();
            assert_eq!(next_version(&mut fresh).await, Some(0), "the untrained policy is a version too");
            // A client resuming after version 0 waits for the next one.
            let mut resumed =
                service.watch_policy(Request::new(WatchPolicyRequest { after_version: Some(0) })).await?.into_inner();
            assert_eq!(next_version(&mut resumed).await, None);
            hub.publish(weights(1))?;
            assert_eq!(next_version(&mut resumed).await, Some(1));
            assert_eq!(next_version(&mut fresh).await, Some(1));
            Ok(())
        })
        .await?
    }

    #[tokio::test]
    async fn reports_count_distinct_evaluators_and_release_a_hold() -> Result<(), Box<dyn std::error::Error>> {
        let hub = Arc::new(PolicyHub::default());
        let service = PolicyGrpc::new(Arc::clone(&hub));
        let report = |actor_id, version| Request::new(ReportPlayedRequest { actor_id, version });
        // Nothing published: a report names its field.
        let refused = service.report_played(report(1000, 0)).await.expect_err("no version yet");
        assert_eq!(refused.code(), tonic::Code::InvalidArgument);
        assert!(refused.message().contains("version"), "{}", refused.message());
        hub.publish(weights(0))?;
        let stop = AtomicBool::new(false);
        let short = Duration::from_millis(50);
        assert_eq!(hub.wait_played(0, 2, short, &stop), HoldOutcome::TimedOut);
        assert_eq!(service.report_played(report(1000, 0)).await?.into_inner().evaluators, 1);
        // The same evaluator twice counts once.
        assert_eq!(service.report_played(report(1000, 0)).await?.into_inner().evaluators, 1);
        assert_eq!(hub.wait_played(0, 2, short, &stop), HoldOutcome::TimedOut);
        assert!(service.report_played(report(1001, 1)).await.is_err(), "version 1 is not published");
        assert_eq!(hub.refused_reports(), 2, "both refusals counted");
        // A hold waiting on another thread is released by the second report.
        let waiter = {
            let hub = Arc::clone(&hub);
            std::thread::spawn(move || hub.wait_played(0, 2, Duration::from_secs(10), &AtomicBool::new(false)))
        };
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert_eq!(service.report_played(report(1001, 0)).await?.into_inner().evaluators, 2);
        assert_eq!(waiter.join().expect("the waiter"), HoldOutcome::Played);
        stop.store(true, Ordering::Relaxed);
        assert_eq!(hub.wait_played(5, 1, Duration::from_secs(10), &stop), HoldOutcome::Stopped);
        Ok(())
    }

    #[test]
    fn the_book_keeps_the_two_newest_versions() {
        let mut book = PlayedBook::default();
        for version in 0..5 {
            book.record(7, version);
        }
        assert_eq!((book.players(2), book.players(3), book.players(4)), (0, 1, 1));
    }

    #[tokio::test]
    async fn a_watcher_before_the_first_publication_waits_for_it() -> Result<(), Box<dyn std::error::Error>> {
        tokio::time::timeout(Duration::from_secs(10), async {
            let hub = Arc::new(PolicyHub::default());
            let service = PolicyGrpc::new(Arc::clone(&hub));
            let mut early =
                service.watch_policy(Request::new(WatchPolicyRequest { after_version: None })).await?.into_inner();
            assert_eq!(next_version(&mut early).await, None);
            hub.publish(weights(0))?;
            assert_eq!(next_version(&mut early).await, Some(0));
            Ok(())
        })
        .await?
    }
}
