//! Bad chunks and bad requests against a real `stride replay` process: each is
//! refused with a counted reason naming the field, nothing bad is stored (not
//! even an empty table), and the service keeps serving.

use std::time::{Duration, Instant};

use stride_actor::{ChunkPublisher, PublisherSettings};
use stride_proto::pb::{self, Chunk, SampleMode};
use stride_proto::tonic::Code;
use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkView};
use stride_tests::{connect_replay, start_service, unique_prefix};

fn chunk(seq: u64, first_step: u64, steps: usize) -> Chunk {
    Chunk {
        schema_version: CHUNK_SCHEMA_VERSION,
        incarnation: 1,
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
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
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
            // A good continuation, then a re-send of a refused sequence and of a stored one.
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
        // A sequence the replay already handled (stored, or refused for its content) is a duplicate.
        assert_eq!(rejected(&info, "sequence:out_of_order"), 0);
        assert_eq!(info.duplicate_chunks, 2);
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
        replay.stop_cleanly()?;
        Ok(())
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_name_the_field() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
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
        replay.stop_cleanly()?;
        Ok(())
    })
    .await
}

/// A chunk that breaks exactly one rule, drawn from `rng` (never a valid one).
fn hostile(rng: &mut rand_pcg::Pcg64Mcg, seq: u64) -> Chunk {
    use rand::Rng;
    let actor_id = rng.random_range(100..100_000);
    let mut c = Chunk { actor_id, truncated: true, final_obs: vec![0.0; 3], ..chunk(seq, 0, 8) };
    match rng.random_range(0..9) {
        0 => c.env_id = ["../../x", "/etc/passwd", "a//b", "x y", "ü"][rng.random_range(0..5)].into(),
        1 => c.env_id = "e".repeat(rng.random_range(129..100_000)),
        2 => c.dt = [5e-324, 1e300, 1e-9, f64::NAN, f64::INFINITY, -1.0, 0.0][rng.random_range(0..7)],
        3 => c.obs[rng.random_range(0..24)] = f32::NAN,
        4 => {
            c.obs_dim = rng.random_range(16_385..1 << 20);
        }
        5 => c.act.truncate(rng.random_range(0..8)),
        6 => c.schema_version = rng.random_range(stride_proto::CHUNK_SCHEMA_VERSION + 1..1000),
        7 => c.env_id.clear(),
        _ => c.terminal = true,
    }
    // A fresh δt for each, so a chunk that created a table would show at once.
    if c.dt == 0.01 {
        c.dt = 0.001 * f64::from(rng.random_range(1..10_000u32));
    }
    c
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rejected_chunk_never_blocks_sampling_and_a_burst_leaves_no_table() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        use rand::SeedableRng;
        tokio::time::timeout(Duration::from_secs(120), async {
            let dir = tempfile::tempdir()?;
            let prefix = unique_prefix("hostile");
            let (mut replay, addr) =
                start_service("replay", dir.path(), &["replay", "--service-prefix", &prefix, "--min-size", "64"])?;
            let mut client = connect_replay(&addr).await?;
            let episode = Chunk { truncated: true, final_obs: vec![0.0; 3], ..chunk(5, 0, 100) };
            client.insert(tokio_stream::iter(vec![episode])).await?;
            // Out of order for a δt with no table yet: refused, and no table is made for it.
            let stale = Chunk { dt: 0.02, ..chunk(3, 0, 16) };
            let ack = client.insert(tokio_stream::iter(vec![stale])).await?.into_inner();
            assert_eq!(ack.rejected, 1, "{ack:?}");
            assert!(ack.first_error.contains("sequence"), "{}", ack.first_error);
            // The default equal-per-δt mix serves at once instead of waiting for a table.
            let base = pb::SampleRequest { batch_size: 32, mode: SampleMode::Adaptive as i32, ..Default::default() };
            let mut request = stride_proto::tonic::Request::new(base.clone());
            request.set_timeout(Duration::from_secs(5));
            let batch = client.sample(request).await?.into_inner();
            let dts = stride_proto::tensor::to_f32("dt", batch.dt.as_ref().expect("dt"))?;
            assert!(dts.len() == 32 && dts.iter().all(|&dt| (dt - 0.01).abs() < 1e-6), "{dts:?}");

            // A burst of chunks that each break one rule, from thousands of actor ids.
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
            let burst: Vec<Chunk> = (0..3000).map(|i| hostile(&mut rng, i)).collect();
            let ack = client.insert(tokio_stream::iter(burst)).await?.into_inner();
            assert_eq!((ack.accepted, ack.rejected), (0, 3000), "{ack:?}");
            let info = client.info(pb::InfoRequest {}).await?.into_inner();
            assert_eq!(info.tables.len(), 1, "{:?}", info.tables);
            assert_eq!(info.actors.len(), 1, "refused chunks create no actor state");
            let counted: u64 = info.rejected.iter().map(|r| r.count).sum();
            assert_eq!(counted, 3001);
            for reason in ["env_id:bad_path", "env_id:too_long", "dt:out_of_range", "obs:non_finite", "obs:length"] {
                assert!(rejected(&info, reason) > 0, "{reason} counted: {:?}", info.rejected);
            }
            assert!(prost::Message::encoded_len(&info) < 64 << 10, "Info stays small");
            client.sample(base).await.expect("still serving");
            drop(client);
            replay.stop_cleanly()?;
            Ok(())
        })
        .await?
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_endless_episode_stays_within_capacity() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        tokio::time::timeout(Duration::from_secs(120), async {
            let dir = tempfile::tempdir()?;
            let config = dir.path().join("replay.toml");
            std::fs::write(&config, "capacity_per_table = 1000\nmin_size = 16\n")?;
            let prefix = unique_prefix("endless");
            let (mut replay, addr) = start_service(
                "replay",
                dir.path(),
                &["replay", "--config", config.to_str().unwrap(), "--service-prefix", &prefix, "--no-shm"],
            )?;
            let mut client = connect_replay(&addr).await?;
            // One episode that never ends: 400 chunks of 16 steps, 6 400 steps.
            for batch in 0..20u64 {
                let chunks: Vec<Chunk> = (batch * 20..batch * 20 + 20).map(|seq| chunk(seq, seq * 16, 16)).collect();
                let ack = client.insert(tokio_stream::iter(chunks)).await?.into_inner();
                assert_eq!(ack.accepted, 20, "{ack:?}");
                let info = client.info(pb::InfoRequest {}).await?.into_inner();
                let table = &info.tables[0];
                assert!(table.transitions <= 1000 + 16, "{} transitions in a 1000-transition table", table.transitions);
            }
            let info = client.info(pb::InfoRequest {}).await?.into_inner();
            assert!(info.tables[0].evicted_episodes > 0, "{info:?}");
            client.sample(pb::SampleRequest { batch_size: 32, ..Default::default() }).await.expect("still serving");
            drop(client);
            replay.stop_cleanly()?;
            Ok(())
        })
        .await?
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_new_dts_or_shapes_cannot_lock_out_a_real_actor() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        use rand::{Rng, SeedableRng};
        tokio::time::timeout(Duration::from_secs(120), async {
            let dir = tempfile::tempdir()?;
            let prefix = unique_prefix("dt-flood");
            let (mut replay, addr) = start_service(
                "replay",
                dir.path(),
                &["replay", "--service-prefix", &prefix, "--min-size", "8", "--no-shm"],
            )?;
            let mut client = connect_replay(&addr).await?;
            let episode = Chunk { truncated: true, final_obs: vec![0.0; 3], ..chunk(0, 0, 100) };
            assert_eq!(client.insert(tokio_stream::iter(vec![episode])).await?.into_inner().accepted, 1);
            // The same env at a new δt with another shape: refused naming the field.
            let odd = Chunk {
                actor_id: 6,
                dt: 0.02,
                obs_dim: 4,
                obs: vec![0.5; 64],
                truncated: true,
                final_obs: vec![0.0; 4],
                ..chunk(0, 0, 16)
            };
            let ack = client.insert(tokio_stream::iter(vec![odd])).await?.into_inner();
            assert!(ack.rejected == 1 && ack.first_error.contains("obs_dim"), "{ack:?}");
            // 2 000 valid single-step chunks from 500 actors at random δts,
            // never continued, then float noise on the real δt.
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(19);
            let flood: Vec<Chunk> = (0..2000u64)
                .map(|i| Chunk {
                    actor_id: 100 + rng.random_range(0..500),
                    incarnation: i + 1,
                    dt: rng.random_range(0.001..1.0),
                    ..chunk(0, 0, 1)
                })
                .collect();
            client.insert(tokio_stream::iter(flood)).await?;
            let noisy =
                Chunk { actor_id: 7, dt: 0.01 + 1e-12, truncated: true, final_obs: vec![0.0; 3], ..chunk(0, 0, 20) };
            assert_eq!(client.insert(tokio_stream::iter(vec![noisy])).await?.into_inner().accepted, 1);
            let info = client.info(pb::InfoRequest {}).await?.into_inner();
            assert_eq!(info.tables.len(), 1, "float noise is the same table; the flood made none: {:?}", info.tables);
            assert_eq!(info.tables[0].transitions, 120);
            assert!(info.pending_tables.len() <= 16, "{}", info.pending_tables.len());
            assert!(info.evicted_pending_tables > 1000, "{}", info.evicted_pending_tables);
            // The default Sample is untouched by all of it.
            client.sample(pb::SampleRequest { batch_size: 16, ..Default::default() }).await.expect("serving");
            // A real actor at a new δt is served.
            let real = Chunk { actor_id: 8, dt: 0.005, truncated: true, final_obs: vec![0.0; 3], ..chunk(0, 0, 40) };
            assert_eq!(client.insert(tokio_stream::iter(vec![real])).await?.into_inner().accepted, 1);
            let request = pb::SampleRequest { batch_size: 16, dt_filter: vec![0.005], ..Default::default() };
            let batch = client.sample(request).await?.into_inner();
            let dts = stride_proto::tensor::to_f32("dt", batch.dt.as_ref().expect("dt"))?;
            assert!(dts.iter().all(|&dt| (dt - 0.005).abs() < 1e-9), "{dts:?}");
            drop(client);
            replay.stop_cleanly()?;
            Ok(())
        })
        .await?
    })
    .await
}
