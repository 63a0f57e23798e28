//! `run`: the learner service from config to shutdown. The `PolicyService`
//! answers from the start (version 0 is the untrained policy); training runs
//! beside it until its update budget, after which the last policy keeps being
//! served until `shutdown`. Training that fails stops the service with its error.
//!
//! # Layout
//! - [`run`] — serve, train, stop.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use stride_proto::pb::policy_service_server::PolicyServiceServer;
use stride_proto::tonic::transport::server::TcpIncoming;
use tokio::net::TcpListener;
use tracing::{error, info};

use crate::config::LearnerConfig;
use crate::error::{LearnerError, Result};
use crate::metrics::LearnerStats;
use crate::policy_service::{PolicyGrpc, PolicyHub};
use crate::trainer::{TrainReport, train};

/// How long open streams may take to close after shutdown.
const SHUTDOWN_GRACE: std::time::Duration = std::time::Duration::from_secs(2);

/// Serves policies on `listener` and trains until `shutdown` resolves.
pub async fn run(
    config: LearnerConfig,
    listener: TcpListener,
    on_ready: impl FnOnce(SocketAddr) + Send,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<TrainReport> {
    config.validate().map_err(LearnerError::Config)?;
    let hub = Arc::new(PolicyHub::default());
    let stop = Arc::new(AtomicBool::new(false));
    let addr =
        listener.local_addr().map_err(|source| LearnerError::Bind { what: "the gRPC listener's address", source })?;
    let exposure = stride_service::auth::Exposure {
        tls: config.tls_cert.as_deref().zip(config.tls_key.as_deref()),
        token: config.token_file.is_some(),
        insecure: config.insecure,
    };
    let mut builder = stride_service::auth::server_builder("learner", addr, exposure)
        .map_err(|e| LearnerError::Config(vec![e.to_string()]))?;
    let token = stride_service::auth::BearerToken::from_optional_file(config.token_file.as_deref())
        .map_err(|e| LearnerError::Config(vec![format!("token_file: {e}")]))?;
    let stats = Arc::new(LearnerStats::new(&config.replay));
    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    health_reporter.set_serving::<PolicyServiceServer<PolicyGrpc>>().await;
    // Prometheus metrics and the probes' health port on their own listeners.
    let render_stats = Arc::clone(&stats);
    let render: stride_service::ops_ports::Render = Arc::new(move || crate::metrics::render(&render_stats));
    let ops = stride_service::ops_ports::OpsPorts::start(
        "learner",
        config.metrics_listen.as_deref().map(|listen| (listen, render)),
        config.health_listen.as_deref().map(|listen| (listen, health_reporter.clone())),
    )
    .await
    .map_err(|source| LearnerError::Bind { what: "binding the metrics or health port", source })?;
    // Training that fails (a replay shard lost, a bad batch) stops the service,
    // so the process exits with the error instead of serving a stale policy.
    let (done_tx, done_rx) = tokio::sync::oneshot::channel::<bool>();
    let training = {
        let (config, hub, stats, stop) = (config.clone(), Arc::clone(&hub), Arc::clone(&stats), Arc::clone(&stop));
        tokio::spawn(async move {
            let trained = train(&config, hub, stats, stop).await;
            let _ = done_tx.send(trained.is_ok());
            trained
        })
    };
    // Resolves when training failed: an error, or a panic (the sender dropped unsent).
    let training_failed = async move {
        if let Ok(true) = done_rx.await {
            std::future::pending::<()>().await;
        }
    };
    let reflection = stride_service::reflection::service(stride_service::reflection::POLICY_SERVICE)
        .map_err(|e| LearnerError::Config(vec![format!("gRPC reflection: {e}")]))?;
    info!(%addr, replay = ?config.replay, "learner ready");
    on_ready(addr);
    // Watchers (actors, evaluators) keep streams open forever: after shutdown
    // they get a bounded grace period, then the server stops anyway.
    let stop_signal = Arc::clone(&stop);
    let shutdown = async move {
        tokio::select! {
            () = shutdown => {}
            () = training_failed => {}
        }
        stop_signal.store(true, Ordering::Relaxed);
    };
    let served = stride_service::serving::serve_with_grace(shutdown, SHUTDOWN_GRACE, |signal| {
        builder
            .add_service(health_service)
            .add_service(reflection)
            .add_service(
                PolicyServiceServer::new(PolicyGrpc::with_token(hub, token))
                    .max_encoding_message_size(stride_proto::MAX_MESSAGE_BYTES),
            )
            .serve_with_incoming_shutdown(TcpIncoming::from(listener).with_nodelay(Some(true)), signal)
    })
    .await;
    stop.store(true, Ordering::Relaxed);
    ops.stop().await;
    let report = match training.await {
        Ok(Ok(report)) => report,
        Ok(Err(e)) => {
            error!(error = %e, "training failed");
            return Err(e);
        }
        Err(e) => return Err(LearnerError::Training(e)),
    };
    served.map_err(LearnerError::Serve)?;
    Ok(report)
}
