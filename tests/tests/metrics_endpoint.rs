//! The replay's Prometheus endpoint on the real process: `stride replay
//! --metrics-listen` serves `GET /metrics` in the OpenMetrics text format, and
//! after one stored episode and one refused chunk over `Insert` the scrape
//! shows them (accepted chunks, transitions per table, rejections by reason)
//! with the same numbers as `Info`; `--health-listen` serves health checks alone.

use anyhow::{Context, ensure};
use stride_proto::pb;
use stride_tests::{
    ASYNC_TEST_TIMEOUT, connect_replay, scrape_metrics as scrape, start_service, unique_prefix, within,
};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_serves_prometheus_metrics_matching_info() {
    within(ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let prefix = unique_prefix("metrics");
        let metrics = format!("127.0.0.1:{}", std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port());
        let (mut replay, addr) = start_service(
            "replay",
            dir.path(),
            &["replay", "--service-prefix", &prefix, "--min-size", "1", "--metrics-listen", &metrics],
        )?;
        let before = scrape(&metrics)?;
        ensure!(before.contains("stride_replay_accepted_chunks_total 0"), "{before}");

        let good = stride_proto::synthetic::whole_episode("pendulum", 3, 0, 0.01, (3, 1), 40);
        let mut bad = stride_proto::synthetic::whole_episode("pendulum", 3, 1, 0.01, (3, 1), 40);
        bad.obs[7] = f32::NAN;
        let mut client = connect_replay(&addr).await?;
        let ack = client.insert(tokio_stream::iter([good, bad])).await?.into_inner();
        ensure!(ack.accepted == 1 && ack.rejected == 1, "{ack:?}");
        let info = client.info(pb::InfoRequest {}).await?.into_inner();

        let body = scrape(&metrics)?;
        let value = |line: &str| -> anyhow::Result<f64> {
            stride_tests::metric(&body, line).with_context(|| format!("{line} in:\n{body}"))
        };
        ensure!(value("stride_replay_accepted_chunks_total ")? == info.accepted_chunks as f64);
        ensure!(value("stride_replay_inserted_transitions_total ")? == 40.0);
        ensure!(value("stride_replay_rejected_chunks_total{reason=\"obs:non_finite\"} ")? == 1.0);
        ensure!(value("stride_replay_table_transitions{env=\"pendulum\",dt=\"0.01\"} ")? == 40.0);
        let highest = info.actors.iter().find(|a| a.actor_id == 3).context("actor 3 in Info")?.highest_sequence;
        ensure!(value("stride_replay_actor_highest_sequence{actor=\"3\"} ")? == highest as f64);
        ensure!(body.trim_end().ends_with("# EOF"), "OpenMetrics ends with # EOF");
        drop(client);
        replay.stop_cleanly()?;
        Ok(())
    })
    .await
    .unwrap();
}

/// `--health-listen` serves `grpc.health.v1.Health` alone, in plaintext: the
/// probe gets SERVING there, and the data service is not reachable through it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_health_port_answers_health_checks_and_nothing_else() {
    use stride_service::tonic_health::pb::{HealthCheckRequest, health_check_response::ServingStatus, health_client};
    within(ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let prefix = unique_prefix("health-port");
        let health = format!("127.0.0.1:{}", std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port());
        let (mut replay, _) =
            start_service("replay", dir.path(), &["replay", "--service-prefix", &prefix, "--health-listen", &health])?;
        let channel =
            stride_proto::tonic::transport::Endpoint::from_shared(format!("http://{health}"))?.connect().await?;
        let mut probe = health_client::HealthClient::new(channel.clone());
        for service in ["", "stride.v1.ReplayService"] {
            let status = probe.check(HealthCheckRequest { service: service.into() }).await?.into_inner().status;
            ensure!(status == ServingStatus::Serving as i32, "`{service}`: {status}");
        }
        let mut data = pb::replay_service_client::ReplayServiceClient::new(channel);
        let refused = data.info(pb::InfoRequest {}).await.expect_err("no data on the health port");
        ensure!(refused.code() == stride_proto::tonic::Code::Unimplemented, "{refused:?}");
        drop((probe, data));
        replay.stop_cleanly()?;
        Ok(())
    })
    .await
    .unwrap();
}
