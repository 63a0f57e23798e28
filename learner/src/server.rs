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
    let stats = Arc::new(LearnerStats::new(&config.replay));
    // Prometheus metrics render the training counters and the hub's refused reports.
    let (render_stats, render_hub) = (Arc::clone(&stats), Arc::clone(&hub));
    let render: stride_service::ops_ports::Render =
        Arc::new(move || crate::metrics::render(&render_stats, &render_hub));
    let front = stride_service::ServiceFront::open(
        "learner",
        &config.serving,
        addr,
        stride_service::reflection::POLICY_SERVICE,
        render,
    )
    .await?;
    front.health.set_serving::<PolicyServiceServer<PolicyGrpc>>().await;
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
    let token = front.token.clone();
    let served = front
        .serve(
            |router| {
                router.add_service(
                    PolicyServiceServer::new(PolicyGrpc::with_token(hub, token))
                        .max_encoding_message_size(stride_proto::MAX_MESSAGE_BYTES),
                )
            },
            listener,
            shutdown,
            SHUTDOWN_GRACE,
        )
        .await;
    stop.store(true, Ordering::Relaxed);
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
