//! Exactly once on every `Insert` path, counted in the MCAP files: a first
//! chunk re-sent after a refused one, a lost reply and its re-send, an actor
//! restarted on purpose (a new incarnation: new data) and a late chunk of the
//! process it replaced (fenced off), and `kill -9` of the replay between
//! storing an actor's first chunk and the actor seeing the reply. After each,
//! `--load` of the recording and `--resume` on it rebuild the same tables, and
//! the resumed replay still holds each env id to its first shape.

use std::collections::BTreeMap;
use std::path::Path;

use stride_proto::CHUNK_SCHEMA_VERSION;
use stride_proto::pb::{self, Chunk};
use stride_tests::{connect_replay, start_service, unique_prefix};

/// Chunk `seq` of actor 5's incarnation `incarnation`: 4 steps of episode
/// `episode`, starting at step `first_step`, ending it when `ends`.
fn chunk(incarnation: u64, seq: u64, episode: u64, first_step: u64, ends: bool) -> Chunk {
    Chunk {
        schema_version: CHUNK_SCHEMA_VERSION,
        incarnation,
        actor_id: 5,
        sequence: seq,
        episode_id: episode,
        first_step,
        env_id: "pendulum".into(),
        dt: 0.01,
        obs_dim: 3,
        act_dim: 1,
        step_count: 4,
        episode_start: first_step == 0,
        truncated: ends,
        obs: (0..12).map(|i| (i as f32 + seq as f32).sin()).collect(),
        act: vec![0.5; 4],
        reward: vec![1.0; 4],
        final_obs: if ends { vec![0.0; 3] } else { Vec::new() },
        ..Chunk::default()
    }
}

/// How often each (incarnation, episode, step) of actor 5 is in the segments
/// of `dir` (whole messages; a killed replay's last segment ends mid-record).
fn recorded(dir: &Path) -> anyhow::Result<BTreeMap<(u64, u64, u64), u32>> {
    let mut steps = BTreeMap::new();
    for entry in std::fs::read_dir(dir)? {
        let bytes = std::fs::read(entry?.path())?;
        for message in mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())? {
            let Ok(message) = message else { break };
            let c: Chunk = prost::Message::decode(message.data.as_ref())?;
            for i in 0..u64::from(c.step_count) {
                *steps.entry((c.incarnation, c.episode_id, c.first_step + i)).or_insert(0) += 1;
            }
        }
    }
    Ok(steps)
}

/// What `Info` says of each table: (topic, transitions, episodes, complete episodes).
fn tables(info: &pb::ReplayInfo) -> Vec<(String, u64, u64, u64)> {
    let mut t: Vec<_> = info
        .tables
        .iter()
        .map(|t| (format!("{}/{}", t.env_id, t.dt), t.transitions, t.episodes, t.complete_episodes))
        .collect();
    t.sort();
    t
}

async fn insert(client: &mut stride_tests::ReplayClient, chunks: Vec<Chunk>) -> anyhow::Result<pb::InsertAck> {
    Ok(client.insert(tokio_stream::iter(chunks)).await?.into_inner())
}

/// A replay on `args` (plus a fresh service prefix, no shared memory); its client.
async fn replay(dir: &Path, args: &[&str]) -> anyhow::Result<(stride_tests::ChildGuard, stride_tests::ReplayClient)> {
    std::fs::create_dir_all(dir)?;
    let prefix = unique_prefix("exactly-once");
    let mut all = vec!["replay", "--service-prefix", &prefix, "--no-shm", "--min-size", "1"];
    all.extend_from_slice(args);
    let (guard, addr) = start_service("replay", dir, &all)?;
    let client = connect_replay(&addr).await?;
    Ok((guard, client))
}

/// The tables a fresh replay builds from `record` by `--load`, and by `--resume`.
async fn reloaded(
    dir: &Path,
    record: &str,
) -> anyhow::Result<(Vec<(String, u64, u64, u64)>, Vec<(String, u64, u64, u64)>)> {
    let pattern = format!("{record}/*.mcap");
    let (mut loaded, mut client) = replay(&dir.join("load"), &["--load", &pattern]).await?;
    let from_load = tables(&client.info(pb::InfoRequest {}).await?.into_inner());
    drop(client);
    loaded.stop_cleanly()?;
    let (mut resumed, mut client) = replay(&dir.join("resume"), &["--record-dir", record, "--resume"]).await?;
    let from_resume = tables(&client.info(pb::InfoRequest {}).await?.into_inner());
    // The env's shape came back with the recording: other dims are refused at a new δt too.
    let odd = Chunk { dt: 0.02, obs_dim: 4, obs: vec![0.5; 16], ..chunk(99, 0, 0, 0, false) };
    let ack = insert(&mut client, vec![odd]).await?;
    anyhow::ensure!(ack.rejected == 1 && ack.first_error.contains("obs_dim"), "{ack:?}");
    drop(client);
    resumed.stop_cleanly()?;
    Ok((from_load, from_resume))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn resent_restarted_and_stale_chunks_are_stored_exactly_once() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let record = dir.path().join("rec");
        let record_arg = record.to_str().unwrap().to_owned();
        let (mut service, mut client) = replay(dir.path(), &["--record-dir", &record_arg]).await?;

        // Chunk 0, chunk 1 refused for a NaN reward, chunk 0 again (a lost reply).
        let mut nan = chunk(1, 1, 0, 4, false);
        nan.reward[2] = f32::NAN;
        for (c, want) in
            [(chunk(1, 0, 0, 0, false), (1, 0, 0)), (nan, (0, 0, 1)), (chunk(1, 0, 0, 0, false), (0, 1, 0))]
        {
            let ack = insert(&mut client, vec![c]).await?;
            assert_eq!((ack.accepted, ack.duplicates, ack.rejected), want, "{ack:?}");
        }
        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        assert_eq!(info.tables[0].transitions, 3, "chunk 0 once: 4 open steps");

        // Chunks 2 and 3, then both again: the client never saw the reply.
        let pair = vec![chunk(1, 2, 0, 4, false), chunk(1, 3, 0, 8, false)];
        assert_eq!(insert(&mut client, pair.clone()).await?.accepted, 2);
        assert_eq!(insert(&mut client, pair).await?.duplicates, 2);

        // The actor restarted on purpose: a new incarnation whose sequence and
        // episode counters start over is new data.
        let ack = insert(&mut client, vec![chunk(2, 0, 0, 0, false), chunk(2, 1, 0, 4, true)]).await?;
        assert_eq!(ack.accepted, 2, "{ack:?}");
        // A late chunk of the replaced process is refused.
        let ack = insert(&mut client, vec![chunk(1, 4, 0, 12, true)]).await?;
        assert!(ack.rejected == 1 && ack.first_error.contains("incarnation"), "{ack:?}");

        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        let actor = &info.actors[0];
        assert_eq!((actor.restarts, actor.incarnation, actor.chunks), (1, 2, 5), "{actor:?}");
        assert_eq!(info.duplicate_chunks, 3);
        let before = tables(&info);
        drop(client);
        service.stop_cleanly()?;

        // Counted in the files: incarnation 1 stored steps 0..12 once, incarnation 2 steps 0..8 once.
        let steps = recorded(&record)?;
        let want: BTreeMap<_, _> = (0..12u64).map(|s| ((1, 0, s), 1)).chain((0..8).map(|s| ((2, 0, s), 1))).collect();
        assert_eq!(steps, want);
        let (from_load, from_resume) = reloaded(dir.path(), &record_arg).await?;
        assert_eq!(from_load, before, "--load rebuilds the same tables");
        assert_eq!(from_resume, before, "--resume rebuilds the same tables");
        Ok(())
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_between_storing_and_confirming_a_first_chunk_stores_it_once() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let record = dir.path().join("rec");
        let record_arg = record.to_str().unwrap().to_owned();
        let args = ["--record-dir", record_arg.as_str(), "--resume"];
        let (mut service, mut client) = replay(&dir.path().join("first"), &args).await?;
        // The replay stores and syncs chunk 0, then dies before the actor
        // acts on the reply: to the actor, chunk 0 is unconfirmed.
        assert_eq!(insert(&mut client, vec![chunk(7, 0, 0, 0, false)]).await?.accepted, 1);
        service.kill9()?;
        drop(client);

        let (mut service, mut client) = replay(&dir.path().join("second"), &args).await?;
        let ack = insert(&mut client, vec![chunk(7, 0, 0, 0, false), chunk(7, 1, 0, 4, true)]).await?;
        assert_eq!((ack.accepted, ack.duplicates), (1, 1), "{ack:?}");
        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        assert_eq!((info.actors[0].restarts, info.tables[0].transitions), (0, 8), "{info:?}");
        let before = tables(&info);
        drop(client);
        service.stop_cleanly()?;

        let want: BTreeMap<_, _> = (0..8u64).map(|s| ((7, 0, s), 1)).collect();
        assert_eq!(recorded(&record)?, want, "every step exactly once in the files");
        let (from_load, from_resume) = reloaded(dir.path(), &record_arg).await?;
        assert_eq!((from_load, from_resume), (before.clone(), before));
        Ok(())
    })
    .await
}
