//! The front every stride gRPC service stands behind, built once: the listen
//! rule and TLS, the bearer token read from its file, gRPC health and
//! reflection, the metrics and health-only ports, no Nagle on accepted
//! connections, and a bounded grace on shutdown. The replay and the learner
//! each add their own service to it (with its message size limits,
//! `stride_proto::MAX_MESSAGE_BYTES`).
//!
//! # Layout
//! - [`ServiceFront`] — [`ServiceFront::open`] (everything before serving),
//!   [`ServiceFront::serve`] (the service, until shutdown and its grace).
//! - [`FrontError`] — what stops a front from opening, naming the setting.

use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;

use tokio::net::TcpListener;
use tonic::transport::server::{Router, TcpIncoming};
use tonic_health::server::HealthReporter;

use crate::auth::BearerToken;
use crate::ops_ports::{OpsPorts, Render};
use crate::serving_config::ServingConfig;

/// Why a service's front did not open.
#[derive(Debug, thiserror::Error)]
pub enum FrontError {
    /// A setting cannot be used (the listen rule, TLS files, the token file).
    #[error("{0}")]
    Config(String),
    /// The metrics or health port could not be bound.
    #[error("binding the metrics or health port: {0}")]
    Bind(#[source] std::io::Error),
}

/// A service's front, open and ready for its service.
pub struct ServiceFront {
    name: &'static str,
    router: Router,
    ops: OpsPorts,
    /// The token the service's guarded RPCs check (`token_file`), if any.
    pub token: Option<BearerToken>,
    /// The gRPC health service's reporter (the service marks itself serving).
    pub health: HealthReporter,
}

impl ServiceFront {
    /// Everything before serving `name` on `addr` (the bound listener's
    /// address): the listen rule and TLS from `serving`, its token, health and
    /// reflection (`reflected`: the service's full name), and the metrics port
    /// (rendered by `render`) and health port.
    pub async fn open(
        name: &'static str,
        serving: &ServingConfig,
        addr: SocketAddr,
        reflected: &'static str,
        render: Render,
    ) -> Result<Self, FrontError> {
        let mut builder = crate::auth::server_builder(name, addr, serving.exposure())
            .map_err(|e| FrontError::Config(e.to_string()))?;
        let token = BearerToken::from_optional_file(serving.token_file.as_deref())
            .map_err(|e| FrontError::Config(format!("token_file: {e}")))?;
        let (health, health_service) = tonic_health::server::health_reporter();
        let reflection =
            crate::reflection::service(reflected).map_err(|e| FrontError::Config(format!("gRPC reflection: {e}")))?;
        let ops = OpsPorts::start(
            name,
            serving.metrics_listen.as_deref().map(|listen| (listen, render)),
            serving.health_listen.as_deref().map(|listen| (listen, health.clone())),
        )
        .await
        .map_err(FrontError::Bind)?;
        let router = builder.add_service(health_service).add_service(reflection);
        Ok(Self { name, router, ops, token, health })
    }

    /// Serves the router `add` makes (the front's, with the service added) on
    /// `listener` until `shutdown` resolves; open streams then get `grace`
    /// before the server stops anyway. The operations ports stop with it.
    pub async fn serve(
        self,
        add: impl FnOnce(Router) -> Router,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
        grace: Duration,
    ) -> Result<(), tonic::transport::Error> {
        let router = add(self.router);
        let served = crate::serving::serve_with_grace(shutdown, grace, |signal| {
            // No Nagle: a small reply must not wait for the peer's delayed ACK (~40 ms).
            router.serve_with_incoming_shutdown(TcpIncoming::from(listener).with_nodelay(Some(true)), signal)
        })
        .await;
        tracing::debug!(service = self.name, "stopping the operations ports");
        self.ops.stop().await;
        served
    }
}
