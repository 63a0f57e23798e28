//! The replay's Prometheus endpoint on the real process: `stride replay
//! --metrics-listen` serves `GET /metrics` in the OpenMetrics text format, and
//! after one stored episode and one refused chunk over `Insert` the scrape
//! shows them (accepted chunks, transitions per table, rejections by reason)
//! with the same numbers as `Info`.

use std::io::{Read, Write};
use std::time::Duration;

use anyhow::{Context, ensure};
use stride_proto::pb;
use stride_tests::{ASYNC_TEST_TIMEOUT, connect_replay, start_service, unique_prefix, within};

/// `GET /metrics` over a plain TCP connection; the body.
fn scrape(addr: &str) -> anyhow::Result<String> {
    let mut stream = std::net::TcpStream::connect(addr)?;
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    stream.write_all(format!("GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes())?;
    let mut response = String::new();
    stream.read_to_string(&mut response)?;
    ensure!(response.starts_with("HTTP/1.1 200"), "status: {}", response.lines().next().unwrap_or(""));
    ensure!(response.to_lowercase().contains("content-type: application/openmetrics-text"), "{response}");
    Ok(response.split("\r\n\r\n").nth(1).unwrap_or_default().to_owned())
}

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
            let found = body.lines().find(|l| l.starts_with(line)).with_context(|| format!("{line} in:\n{body}"))?;
            Ok(found.rsplit(' ').next().unwrap_or("").parse()?)
        };
        ensure!(value("stride_replay_accepted_chunks_total ")? == info.accepted_chunks as f64);
        ensure!(value("stride_replay_inserted_transitions_total ")? == 40.0);
        ensure!(value("stride_replay_rejected_chunks_total{reason=\"obs:non_finite\"} ")? == 1.0);
        ensure!(value("stride_replay_table_transitions{env=\"pendulum\",dt=\"0.01\"} ")? == 40.0);
        let highest = info.actors.iter().find(|a| a.actor_id == 3).context("actor 3 in Info")?.highest_sequence;
        ensure!(value("stride_replay_actor_highest_sequence{actor=\"3\"} ")? == highest as f64);
        ensure!(body.trim_end().ends_with("# EOF"), "OpenMetrics ends with # EOF");
        drop(client);
        ensure!(replay.terminate(Duration::from_secs(20))?.success(), "{}", replay.log());
        Ok(())
    })
    .await
    .unwrap();
}
