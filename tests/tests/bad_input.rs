//! Bad chunks and bad requests against a real `stride replay` process: each is
//! refused with a counted reason naming the field, nothing bad is stored, and
//! the service keeps serving.

use std::time::{Duration, Instant};

use stride_actor::{ChunkPublisher, PublisherSettings};
use stride_proto::pb::{self, Chunk, SampleMode};
use stride_proto::tonic::Code;
use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkView};
use stride_tests::{connect_replay, start_service, unique_prefix};

fn chunk(seq: u64, first_step: u64, steps: usize) -> Chunk {
    Chunk {
        schema_version: CHUNK_SCHEMA_VERSION,
        actor_id: 5,
        sequence: seq,
        episode_id: 0,
        first_step,
        env_id: "pendulum".into(),
        dt: 0.01,
        obs_dim: 3,
        act_dim: 1,
        step_count: steps as u32,
        episode_start: first_step == 0,
        obs: (0..steps * 3).map(|i| (i as f32 * 0.1).sin()).collect(),
        act: vec![0.5; steps],
        reward: vec![1.0; steps],
        ..Chunk::default()
    }
}

fn rejected(info: &pb::ReplayInfo, reason: &str) -> u64 {
    info.rejected.iter().find(|r| r.reason == reason).map_or(0, |r| r.count)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_chunks_are_counted_and_never_stored() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let prefix = unique_prefix("bad-chunks");
    let (mut replay, addr) =
        start_service("replay", dir.path(), &["replay", "--service-prefix", &prefix, "--min-size", "1"])?;
    let mut client = connect_replay(&addr).await?;

    let publisher_prefix = prefix.clone();
    tokio::task::spawn_blocking(move || -> anyhow::Result<()> {
        let mut publisher = ChunkPublisher::new(&PublisherSettings {
            actor_id: 5,
            service_prefix: publisher_prefix,
            max_payload_len: 1024,
            notify_interval: Duration::ZERO,
        })?;
        publisher.wait_for_subscriber(Duration::from_secs(10), &std::sync::atomic::AtomicBool::new(false))?;
        let send = |publisher: &mut ChunkPublisher, c: &Chunk| -> anyhow::Result<()> {
            let view = ChunkView::from_proto(c)?;
            publisher.publish(&view)?;
            Ok(())
        };
        send(&mut publisher, &chunk(0, 0, 16))?;
        let mut nan = chunk(1, 16, 16);
        nan.obs[7] = f32::NAN;
        send(&mut publisher, &nan)?;
        let mut wrong_dims = chunk(2, 16, 16);
        wrong_dims.obs_dim = 2;
        wrong_dims.obs.truncate(32);
        send(&mut publisher, &wrong_dims)?;
        let mut bad_dt = chunk(3, 16, 16);
        bad_dt.dt = 0.0;
        send(&mut publisher, &bad_dt)?;
        let mut negative_dt = chunk(4, 16, 16);
        negative_dt.dt = -0.01;
        send(&mut publisher, &negative_dt)?;
        // A header promising 16 steps over a payload cut short.
        let good = chunk(5, 16, 16);
        let view = ChunkView::from_proto(&good)?;
        let header = view.header().expect("env fits");
        let mut payload = Vec::new();
        view.write_payload(&mut payload);
        payload.truncate(payload.len() - 10);
        publisher.publish_raw(&header, &payload)?;
        // A good continuation, then one from the past.
        send(&mut publisher, &chunk(6, 16, 16))?;
        send(&mut publisher, &chunk(2, 32, 16))?;
        send(&mut publisher, &chunk(6, 16, 16))?;
        send(&mut publisher, &chunk(7, 32, 16))?;
        // Dropping the publisher before the replay has opened its samples would discard them.
        anyhow::ensure!(
            publisher.wait_for_receipt(Duration::from_secs(20), &std::sync::atomic::AtomicBool::new(false))?
        );
        Ok(())
    })
    .await??;

    let deadline = Instant::now() + Duration::from_secs(20);
    let info = loop {
        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        if info.accepted_chunks + info.duplicate_chunks + info.rejected.iter().map(|r| r.count).sum::<u64>() >= 10 {
            break info;
        }
        anyhow::ensure!(Instant::now() < deadline, "replay did not see every chunk: {info:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(rejected(&info, "obs:non_finite"), 1);
    assert_eq!(rejected(&info, "obs_dim:mismatch"), 1);
    assert_eq!(rejected(&info, "dt:not_positive"), 2);
    assert_eq!(rejected(&info, "payload:length"), 1);
    assert_eq!(rejected(&info, "sequence:out_of_order"), 1);
    assert_eq!(info.duplicate_chunks, 1);
    assert_eq!(info.accepted_chunks, 3);
    // Only the three good chunks (48 steps, one open episode) are stored.
    assert_eq!(info.tables.len(), 1);
    assert_eq!(info.tables[0].transitions, 47);
    assert!(replay.log().contains("chunk rejected"), "rejections are logged");

    // Still serving, with every value finite.
    let batch = client
        .sample(pb::SampleRequest { batch_size: 64, mode: SampleMode::OneStep as i32, ..Default::default() })
        .await?
        .into_inner();
    let obs = stride_proto::tensor::to_f32("obs", batch.obs.as_ref().expect("obs"))?;
    assert!(obs.iter().all(|v| v.is_finite()));

    // The same checks over gRPC Insert.
    let mut nan = chunk(8, 48, 4);
    nan.reward[0] = f32::INFINITY;
    let mut short = chunk(9, 48, 4);
    short.act.pop();
    let ack = client.insert(tokio_stream::iter(vec![nan, short, chunk(10, 48, 4)])).await?.into_inner();
    assert_eq!((ack.accepted, ack.rejected), (1, 2));
    assert!(ack.first_error.contains("reward"), "{}", ack.first_error);
    let info = client.info(pb::InfoRequest {}).await?.into_inner();
    assert_eq!(rejected(&info, "act:length"), 1);
    assert_eq!(info.tables[0].transitions, 51);
    drop(client);
    assert!(replay.terminate(Duration::from_secs(20))?.success());
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_name_the_field() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (mut replay, addr) = start_service(
        "replay",
        dir.path(),
        &["replay", "--service-prefix", &unique_prefix("bad-requests"), "--min-size", "100"],
    )?;
    let mut client = connect_replay(&addr).await?;

    // Empty replay: a precondition, not an argument error; with a deadline it waits then says so.
    let base = pb::SampleRequest { batch_size: 32, mode: SampleMode::Adaptive as i32, ..Default::default() };
    let err = client.sample(base.clone()).await.unwrap_err();
    assert_eq!(err.code(), Code::FailedPrecondition, "{err:?}");
    let mut waiting = stride_proto::tonic::Request::new(base.clone());
    waiting.set_timeout(Duration::from_millis(300));
    let err = client.sample(waiting).await.unwrap_err();
    assert!(matches!(err.code(), Code::DeadlineExceeded | Code::Cancelled), "{err:?}");

    // 50 transitions: below min size 100.
    let few = Chunk { truncated: true, final_obs: vec![0.0; 3], ..chunk(0, 0, 50) };
    client.insert(tokio_stream::iter(vec![few])).await?;
    let err = client.sample(base.clone()).await.unwrap_err();
    assert_eq!(err.code(), Code::FailedPrecondition);
    assert!(err.message().contains("minimum size"), "{}", err.message());
    let more = Chunk { actor_id: 6, truncated: true, final_obs: vec![0.0; 3], ..chunk(0, 0, 60) };
    client.insert(tokio_stream::iter(vec![more])).await?;
    client.sample(base.clone()).await.expect("110 transitions are enough");

    let cases = [
        (pb::SampleRequest { batch_size: 0, ..base.clone() }, "batch_size"),
        (pb::SampleRequest { batch_size: 1 << 20, ..base.clone() }, "batch_size"),
        (pb::SampleRequest { mode: 99, ..base.clone() }, "mode"),
        (pb::SampleRequest { dt_filter: vec![0.5], ..base.clone() }, "dt_filter"),
        (pb::SampleRequest { mode: SampleMode::Fixed as i32, fixed_n: 100_000, ..base.clone() }, "fixed_n"),
        (pb::SampleRequest { horizon_seconds: 1e6, ..base.clone() }, "horizon_seconds"),
        (pb::SampleRequest { gamma: 2.0, ..base.clone() }, "gamma"),
    ];
    for (request, field) in cases {
        let err = client.sample(request).await.unwrap_err();
        assert_eq!(err.code(), Code::InvalidArgument, "{field}: {err:?}");
        assert!(err.message().contains(&format!("`{field}`")), "{field}: {}", err.message());
    }
    // And it keeps serving.
    client.sample(base).await.expect("still serving");
    drop(client);
    assert!(replay.terminate(Duration::from_secs(20))?.success());
    Ok(())
}
