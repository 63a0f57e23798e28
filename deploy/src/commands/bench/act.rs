//! `Act` latency and rate over loopback gRPC: one pendulum observation through
//! a 256-256 δt-conditioned policy, against the gRPC health `Check` of the same
//! server as the bare unary ping.

use std::fmt::Write as _;
use std::sync::Arc;
use std::time::Instant;

use super::machine::{CpuTicks, steal_since};

/// p50 µs, p99 µs, requests/s.
type Latency = (f64, f64, f64);

/// p50, p99 (µs) and sequential requests/s of `call` over `n` calls.
async fn latencies<F, Fut>(n: usize, mut call: F) -> anyhow::Result<Latency>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<()>>,
{
    for _ in 0..n / 10 {
        call().await?;
    }
    let mut us = Vec::with_capacity(n);
    let start = Instant::now();
    for _ in 0..n {
        let t = Instant::now();
        call().await?;
        us.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let rate = n as f64 / start.elapsed().as_secs_f64();
    us.sort_by(f64::total_cmp);
    Ok((us[n / 2], us[(n * 99) / 100], rate))
}

/// `Act` (one pendulum observation, 256-256 policy with the δt feature) against
/// the gRPC health `Check` of the same server as the bare unary ping.
fn act_latency(calls: usize) -> anyhow::Result<(Latency, Latency)> {
    use stride_learner::policy_service::{PolicyGrpc, PolicyHub};
    use stride_policy::weights::{DtFeature, PolicyWeights};
    use stride_proto::pb::ActRequest;
    use stride_proto::pb::policy_service_client::PolicyServiceClient;
    use stride_proto::pb::policy_service_server::PolicyServiceServer;
    use stride_service::tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    runtime.block_on(async {
        let cql = stride_learner::cql::Cql::new(stride_learner::cql::CqlConfig::paper(4, 1, vec![256, 256]));
        let hub = Arc::new(PolicyHub::default());
        hub.publish(PolicyWeights {
            net: cql.policy.clone(),
            head: cql.head,
            obs_dim: 3,
            dt: Some(DtFeature::new(&[0.02, 0.01, 0.005])),
            action_scale: 2.0,
            version: 1,
            step: 0,
        })?;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let (_reporter, health) = stride_service::tonic_health::server::health_reporter();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(
            stride_proto::tonic::transport::Server::builder()
                .add_service(health)
                .add_service(PolicyServiceServer::new(PolicyGrpc::new(hub)))
                .serve_with_incoming_shutdown(
                    stride_proto::tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
                    async {
                        let _ = stop_rx.await;
                    },
                ),
        );
        let channel = stride_proto::tonic::transport::Channel::from_shared(format!("http://{addr}"))?.connect().await?;
        let health_client = HealthClient::new(channel.clone());
        let policy = PolicyServiceClient::new(channel);
        let ping = latencies(calls, || {
            let mut c = health_client.clone();
            async move {
                c.check(HealthCheckRequest { service: String::new() }).await?;
                Ok(())
            }
        })
        .await?;
        let act = latencies(calls, || {
            let mut c = policy.clone();
            async move {
                c.act(ActRequest { obs: vec![1.0, 0.0, 0.3], dt: 0.01, deterministic: true, seed: None }).await?;
                Ok(())
            }
        })
        .await?;
        drop(health_client);
        drop(policy);
        let _ = stop_tx.send(());
        let _ = server.await;
        anyhow::Ok((ping, act))
    })
}

/// The Act block of the report.
pub fn report(out: &mut String) -> anyhow::Result<()> {
    let t = CpuTicks::now();
    let ((ping50, ping99, ping_rate), (act50, act99, act_rate)) = act_latency(5000)?;
    let _ =
        writeln!(out, "\n| unary gRPC over loopback, sequential | p50 µs | p99 µs | requests/s |\n|---|---|---|---|");
    let _ = writeln!(out, "| bare ping (health `Check`) | {ping50:.0} | {ping99:.0} | {ping_rate:.0} |");
    let _ =
        writeln!(out, "| `Act`, 1 pendulum observation, 256-256 policy | {act50:.0} | {act99:.0} | {act_rate:.0} |");
    let _ = writeln!(out, "Act p50 / ping p50 = {:.2} (target ≤ 1.5); steal {}", act50 / ping50, steal_since(t));
    Ok(())
}
