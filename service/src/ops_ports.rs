//! The operations ports a service may open beside its gRPC port, both plaintext
//! and carrying no data:
//!
//! - Prometheus `GET /metrics` (OpenMetrics text), rendered by the service at
//!   each scrape;
//! - a gRPC port that serves only `grpc.health.v1.Health`, fed by the same
//!   reporter as the main port. The kubelet's gRPC probe speaks neither TLS nor
//!   bearer tokens, so a service that requires both on its main port is probed
//!   here (`deploy/k8s/`).
//!
//! # Layout
//! - [`OpsPorts`] — the listeners of one service, started and stopped together.
//! - [`Render`] — what renders the metrics text.
//! - [`address_problems`] — the config check of their addresses.

use std::sync::Arc;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tonic_health::server::{HealthReporter, HealthService};
use tracing::{info, warn};

/// Renders the OpenMetrics text of one scrape.
pub type Render = Arc<dyn Fn() -> String + Send + Sync>;

/// How long open health watches may take to close after stop.
const HEALTH_GRACE: std::time::Duration = std::time::Duration::from_secs(1);

/// The content type of the OpenMetrics text format.
const OPENMETRICS: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// The operations listeners of one service.
#[derive(Debug)]
pub struct OpsPorts {
    stop: watch::Sender<bool>,
    tasks: Vec<JoinHandle<()>>,
}

/// The config problems of the optional `metrics_listen` and `health_listen`
/// addresses (each must be `ip:port`), naming the field.
pub fn address_problems(metrics_listen: Option<&str>, health_listen: Option<&str>) -> Vec<String> {
    [("metrics_listen", metrics_listen), ("health_listen", health_listen)]
        .into_iter()
        .filter_map(|(field, addr)| {
            let addr = addr?;
            addr.parse::<std::net::SocketAddr>()
                .is_err()
                .then(|| format!("{field}: `{addr}` is not an ip:port address"))
        })
        .collect()
}

/// Binds `listen`; an error names the field and the address.
async fn bind(field: &str, listen: &str) -> std::io::Result<TcpListener> {
    TcpListener::bind(listen).await.map_err(|e| std::io::Error::new(e.kind(), format!("{field} `{listen}`: {e}")))
}

async fn stopped(mut rx: watch::Receiver<bool>) {
    // A dropped sender also means stop.
    let _ = rx.wait_for(|stop| *stop).await;
}

impl OpsPorts {
    /// Binds the listeners that are asked for (`service` names the log lines).
    pub async fn start(
        service: &'static str,
        metrics: Option<(&str, Render)>,
        health: Option<(&str, HealthReporter)>,
    ) -> std::io::Result<Self> {
        let (stop, rx) = watch::channel(false);
        let mut ports = Self { stop, tasks: Vec::new() };
        if let Some((listen, render)) = metrics {
            let listener = bind("metrics_listen", listen).await?;
            let addr = listener.local_addr()?;
            info!(service, %addr, "serving Prometheus metrics at /metrics");
            let app = axum::Router::new().route(
                "/metrics",
                axum::routing::get(move || {
                    let render = Arc::clone(&render);
                    async move { ([(axum::http::header::CONTENT_TYPE, OPENMETRICS)], render()) }
                }),
            );
            let shutdown = stopped(rx.clone());
            ports.tasks.push(tokio::spawn(async move {
                if let Err(e) = axum::serve(listener, app).with_graceful_shutdown(shutdown).await {
                    warn!(service, error = %e, "metrics endpoint failed");
                }
            }));
        }
        if let Some((listen, reporter)) = health {
            let listener = bind("health_listen", listen).await?;
            let addr = listener.local_addr()?;
            info!(service, %addr, "serving gRPC health only (plaintext, for probes)");
            let health =
                tonic_health::pb::health_server::HealthServer::new(HealthService::from_health_reporter(reporter));
            let shutdown = stopped(rx.clone());
            ports.tasks.push(tokio::spawn(async move {
                // A `Health/Watch` stream never ends by itself: bounded like the main port.
                let served = crate::serving::serve_with_grace(shutdown, HEALTH_GRACE, |signal| {
                    tonic::transport::Server::builder()
                        .add_service(health)
                        .serve_with_incoming_shutdown(tonic::transport::server::TcpIncoming::from(listener), signal)
                })
                .await;
                if let Err(e) = served {
                    warn!(service, error = %e, "health port failed");
                }
            }));
        }
        Ok(ports)
    }

    /// Stops every listener and waits for them.
    pub async fn stop(self) {
        let _ = self.stop.send(true);
        for task in self.tasks {
            let _ = task.await;
        }
    }
}
