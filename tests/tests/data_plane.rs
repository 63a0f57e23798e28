//! The data plane across real processes: `stride replay` and three `stride
//! actor`s at δt 0.02 / 0.01 / 0.005 over iceoryx2, adaptive-N batches over
//! gRPC checked row by row against the recorded trajectories, and a restart of
//! the replay from its MCAP segments.

use std::collections::HashMap;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use prost::Message as _;
use stride_proto::pb::{self, Chunk, SampleMode};
use stride_proto::tensor;
use stride_tests::{ChildGuard, connect_replay, services_with_prefix, start_service, unique_prefix};

const DTS: [f64; 3] = [0.02, 0.01, 0.005];
const EPISODES: u64 = 2;
const EPISODE_SECONDS: f64 = 10.0;
const GAMMA: f64 = 0.99;

/// Trajectories rebuilt from the MCAP segments with `mcap` and `prost` only
/// (independent of the replay's store): (actor, episode) → (obs rows, rewards, act).
type Trajectories = HashMap<(u32, u64), (Vec<Vec<f32>>, Vec<f32>, Vec<f32>)>;

fn read_segments(dir: &Path) -> anyhow::Result<Trajectories> {
    let mut files: Vec<_> = std::fs::read_dir(dir)?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    files.sort();
    let mut out: Trajectories = HashMap::new();
    for file in files.iter().filter(|f| f.extension().is_some_and(|e| e == "mcap")) {
        let bytes = std::fs::read(file)?;
        for message in mcap::MessageStream::new(&bytes)? {
            let message = message?;
            let schema = message.channel.schema.as_ref().context("schema")?;
            assert_eq!((schema.name.as_str(), schema.encoding.as_str()), ("stride.v1.Chunk", "protobuf"));
            assert_eq!(message.channel.message_encoding, "protobuf");
            let chunk = Chunk::decode(message.data.as_ref())?;
            assert!(message.channel.topic.contains(&format!("dt_{}", chunk.dt)), "topic shows δt");
            let entry = out.entry((chunk.actor_id, chunk.episode_id)).or_default();
            assert_eq!(entry.1.len() as u64, chunk.first_step, "chunks of an episode arrive in order");
            entry.0.extend(chunk.obs.chunks(chunk.obs_dim as usize).map(<[f32]>::to_vec));
            entry.1.extend_from_slice(&chunk.reward);
            entry.2.extend_from_slice(&chunk.act);
            if chunk.truncated || chunk.terminal {
                assert!(chunk.truncated && !chunk.terminal, "the pendulum only truncates");
                entry.0.push(chunk.final_obs.clone());
            }
        }
    }
    Ok(out)
}

fn check_batch(batch: &pb::Batch, trajectories: &Trajectories) -> anyhow::Result<()> {
    let f = |name: &str, t: &Option<pb::Tensor>| tensor::to_f32(name, t.as_ref().expect("tensor present"));
    let (obs, next_obs, reward, discount, dt) = (
        f("obs", &batch.obs)?,
        f("next_obs", &batch.next_obs)?,
        f("reward", &batch.reward)?,
        f("discount", &batch.discount)?,
        f("dt", &batch.dt)?,
    );
    let (act, next_act, valid) =
        (f("act", &batch.act)?, f("next_act", &batch.next_act)?, f("next_act_valid", &batch.next_act_valid)?);
    let mut per_dt: HashMap<u32, usize> = HashMap::new();
    for row in 0..batch.n.len() {
        let row_dt = f64::from(dt[row]);
        let k = DTS.iter().position(|&d| (d as f32) == dt[row]).context("known δt")?;
        *per_dt.entry(k as u32).or_default() += 1;
        assert_eq!(batch.n[row], [1, 2, 4][k], "δt {row_dt}: n = N / δt with N = 0.02");
        let (states, rewards, acts) = &trajectories[&(batch.actor_id[row], batch.episode_id[row])];
        let t = batch.step_index[row] as usize;
        let window = (batch.n[row] as usize).min(rewards.len() - t);
        assert_eq!(batch.window[row] as usize, window);
        let gamma_dt = GAMMA.powf(DTS[k] / 0.02);
        let expected: f64 = (0..window).map(|i| gamma_dt.powi(i as i32) * f64::from(rewards[t + i])).sum();
        assert!((f64::from(reward[row]) - expected).abs() < 1e-3, "row {row}: reward {} vs {expected}", reward[row]);
        assert!((f64::from(discount[row]) - gamma_dt.powi(window as i32)).abs() < 1e-5, "truncation bootstraps");
        assert_eq!(&obs[row * 3..row * 3 + 3], states[t].as_slice());
        assert_eq!(&next_obs[row * 3..row * 3 + 3], states[t + window].as_slice());
        assert_eq!(act[row], acts[t]);
        if t + window < acts.len() {
            assert_eq!((next_act[row], valid[row]), (acts[t + window], 1.0));
        } else {
            assert_eq!(valid[row], 0.0);
        }
    }
    assert_eq!(
        per_dt.values().copied().collect::<std::collections::BTreeSet<_>>().len(),
        1,
        "equal rows per δt: {per_dt:?}"
    );
    Ok(())
}

fn table_counts(info: &pb::ReplayInfo) -> Vec<(String, u64, u64, u64, u64)> {
    let mut v: Vec<_> = info
        .tables
        .iter()
        .map(|t| (t.env_id.clone(), t.dt.to_bits(), t.transitions, t.episodes, t.complete_episodes))
        .collect();
    v.sort();
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_actors_to_adaptive_batches_and_back_from_mcap() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let prefix = unique_prefix("data-plane");
        let data = dir.path().join("data");
        let (mut replay, addr) = start_service(
            "replay",
            dir.path(),
            &["replay", "--service-prefix", &prefix, "--record-dir", data.to_str().unwrap(), "--min-size", "64"],
        )?;
        let mut client = connect_replay(&addr).await?;

        let mut actors = Vec::new();
        for (i, dt) in DTS.iter().enumerate() {
            let (id, seed, dt) = (i.to_string(), (40 + i).to_string(), dt.to_string());
            let args = [
                "actor",
                "--actor-id",
                &id,
                "--dt",
                &dt,
                "--seed",
                &seed,
                "--episodes",
                "2",
                "--service-prefix",
                &prefix,
            ];
            actors.push(ChildGuard::spawn(&format!("actor-{i}"), &args, &dir.path().join(format!("actor-{i}.log")))?);
        }
        for actor in &mut actors {
            let status = actor.wait(Duration::from_secs(120))?;
            assert!(status.success(), "actor failed: {}", actor.log());
        }
        // Every actor has exited; wait until the replay has stored all their episodes.
        let deadline = Instant::now() + Duration::from_secs(30);
        let live_info = loop {
            let info = client.info(pb::InfoRequest {}).await?.into_inner();
            let complete = info.tables.iter().filter(|t| t.complete_episodes == EPISODES).count();
            if complete == DTS.len() {
                break info;
            }
            anyhow::ensure!(
                Instant::now() < deadline,
                "replay did not store every episode: {info:?}\n{}",
                replay.log()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        for t in &live_info.tables {
            let steps = (EPISODE_SECONDS / t.dt).round() as u64;
            assert_eq!(t.transitions, EPISODES * steps, "δt {}: no transition lost", t.dt);
        }
        assert!(live_info.actors.iter().all(|a| a.sequence_gaps == 0));
        assert!(live_info.rejected.is_empty(), "{:?}", live_info.rejected);

        let request = pb::SampleRequest {
            batch_size: 768,
            mode: SampleMode::Adaptive as i32,
            seed: Some(11),
            ..Default::default()
        };
        let live_batch = client.sample(request.clone()).await?.into_inner();
        drop(client);

        let status = replay.terminate(Duration::from_secs(20))?;
        assert!(status.success(), "replay stopped cleanly: {}", replay.log());
        assert!(
            services_with_prefix(&prefix).is_empty(),
            "iceoryx2 services left: {:?}",
            services_with_prefix(&prefix)
        );

        let trajectories = read_segments(&data)?;
        assert_eq!(trajectories.len(), DTS.len() * EPISODES as usize);
        check_batch(&live_batch, &trajectories)?;

        // A new replay serving the recording alone has the same tables.
        let pattern = format!("{}/*.mcap", data.display());
        let (mut offline, addr2) =
            start_service("replay-offline", dir.path(), &["replay", "--no-shm", "--load", &pattern])?;
        let mut client2 = connect_replay(&addr2).await?;
        let offline_info = client2.info(pb::InfoRequest {}).await?.into_inner();
        assert_eq!(table_counts(&offline_info), table_counts(&live_info));
        let offline_batch = client2.sample(request.clone()).await?.into_inner();
        check_batch(&offline_batch, &trajectories)?;

        // A stream keeps delivering correct batches; the server counts the rows.
        let mut stream =
            client2.sample_stream(pb::SampleRequest { prefetch: 2, seed: Some(12), ..request }).await?.into_inner();
        for _ in 0..5 {
            let batch = stream.message().await?.context("stream ended early")?;
            check_batch(&batch, &trajectories)?;
        }
        drop(stream);
        let served = client2.info(pb::InfoRequest {}).await?.into_inner().samples_served;
        assert!(served >= 768 * 6, "rows served {served}");
        drop(client2);
        offline.stop_cleanly()?;
        Ok(())
    })
    .await
}
