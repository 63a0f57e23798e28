//! The `PolicyService`: the latest policy version for actors, evaluators and
//! anyone with a gRPC client.
//!
//! The trainer publishes into a [`PolicyHub`] (a `tokio::sync::watch` of the
//! latest version); `WatchPolicy` streams every new version to each subscriber
//! without restart, `GetPolicy` returns the latest bytes, `Act` runs the latest
//! weights on the caller's observations.
//!
//! # Layout
//! - [`Published`], [`PolicyHub`] — versions and their distribution.
//! - [`PolicyGrpc`] — the tonic service.

use std::pin::Pin;
use std::sync::Arc;

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use stride_proto::ServiceError;
use stride_proto::pb::policy_service_server::PolicyService;
use stride_proto::pb::{ActRequest, ActResponse, GetPolicyRequest, PolicyVersion, WatchPolicyRequest};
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

/// The latest version and its subscribers.
#[derive(Debug)]
pub struct PolicyHub {
    tx: watch::Sender<Option<Arc<Published>>>,
}

impl Default for PolicyHub {
    fn default() -> Self {
        Self { tx: watch::channel(None).0 }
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
