//! Dataset files that are not stride recordings, given to `stride inspect` and
//! `stride replay --load`: each is an error naming the file and the reason
//! with a non-zero exit, `--skip-bad` goes on without it, and a stride segment
//! cut short (a crashed recorder) loads up to its last whole message with a
//! warning, and `--load` finishes it into a valid MCAP file first. And the
//! other side of it: what an `Insert` reply acknowledged is in the segment
//! after `kill -9` of the replay.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use stride_proto::CHUNK_SCHEMA_VERSION;
use stride_proto::pb::Chunk;
use stride_replay::config::RecordConfig;
use stride_replay::recorder::Recorder;
use stride_tests::{start_service, stride_bin, unique_prefix};

/// A stride recording of `chunks` chunks (64 steps of 64-float observations
/// each, so the file spans several MCAP chunks); returns its path.
fn recording(dir: &Path, chunks: u64) -> anyhow::Result<PathBuf> {
    let config = RecordConfig { dir: dir.join("rec"), compression: "none".into(), ..RecordConfig::default() };
    let recorder = Recorder::start(&config, "good")?;
    for seq in 0..chunks {
        let steps = 64usize;
        recorder.record(Chunk {
            schema_version: CHUNK_SCHEMA_VERSION,
            incarnation: 1,
            actor_id: 1,
            sequence: seq,
            first_step: seq * steps as u64,
            env_id: "wide".into(),
            dt: 0.01,
            obs_dim: 64,
            act_dim: 1,
            step_count: steps as u32,
            episode_start: seq == 0,
            truncated: seq + 1 == chunks,
            obs: (0..steps * 64).map(|i| (i as f32).sin()).collect(),
            act: vec![0.1; steps],
            reward: vec![1.0; steps],
            final_obs: if seq + 1 == chunks { vec![0.0; 64] } else { Vec::new() },
            ..Chunk::default()
        })?;
    }
    let stats = recorder.finish()?;
    anyhow::ensure!(stats.segments.len() == 1 && stats.messages == chunks, "{stats:?}");
    Ok(stats.segments[0].clone())
}

/// An MCAP file of another schema.
fn foreign_mcap(path: &Path) -> anyhow::Result<()> {
    let mut writer = mcap::WriteOptions::new()
        .library("not-stride")
        .create(std::io::BufWriter::new(std::fs::File::create(path)?))?;
    let schema = writer.add_schema("foo.Bar", "jsonschema", b"{}")?;
    let channel = writer.add_channel(schema, "/foo", "json", &Default::default())?;
    let header = mcap::records::MessageHeader { channel_id: channel, sequence: 0, log_time: 1, publish_time: 1 };
    writer.write_to_known_channel(&header, b"{\"x\":1}")?;
    writer.finish()?;
    Ok(())
}

/// `stride <args>`: exit status and stdout + stderr.
fn stride(args: &[&str]) -> anyhow::Result<(bool, String)> {
    let out = Command::new(stride_bin()).args(args).env("RUST_LOG", "info").output()?;
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    Ok((out.status.success(), text))
}

#[test]
fn every_kind_of_bad_file_is_an_error_naming_it() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let good = recording(dir.path(), 200)?;
    let good_arg = good.to_str().unwrap();
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"")?;
    let random = dir.path().join("random.mcap");
    std::fs::write(&random, (0..100_000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect::<Vec<_>>())?;
    let foreign = dir.path().join("foreign.mcap");
    foreign_mcap(&foreign)?;
    for (file, reason) in [
        (&empty, "empty file"),
        (&random, "not an MCAP file"),
        (&foreign, "not a stride recording: no stride.v1.Chunk message (messages of foo.Bar"),
    ] {
        let name = file.to_str().unwrap();
        let (ok, text) = stride(&["inspect", good_arg, name])?;
        assert!(!ok, "inspect accepted {name}:\n{text}");
        assert!(text.contains(name) && text.contains(reason), "{reason}:\n{text}");
        let (ok, text) = stride(&["inspect", "--skip-bad", good_arg, name])?;
        assert!(ok, "{text}");
        assert!(text.contains("skipping a file that is not a stride recording"), "{text}");
        assert!(text.contains("12800"), "the good file's 200 × 64 transitions:\n{text}");

        // The replay refuses to start on it, naming it.
        let prefix = unique_prefix("bad-file");
        let err = start_service("replay", dir.path(), &["replay", "--service-prefix", &prefix, "--load", name])
            .expect_err("a replay loading a bad file must not serve");
        let log = std::fs::read_to_string(dir.path().join("replay.log"))?;
        assert!(log.contains(name) && log.contains(reason), "{err}\n{log}");
    }
    Ok(())
}

#[test]
fn a_cut_segment_loads_up_to_its_last_whole_message() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let good = recording(dir.path(), 200)?;
    let bytes = std::fs::read(&good)?;
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5])?;
    // Whole messages before the cut, counted by the mcap library directly.
    let whole = mcap::MessageStream::new_with_options(
        &bytes[..bytes.len() * 3 / 5],
        mcap::read::Options::IgnoreEndMagic.into(),
    )?
    .take_while(Result::is_ok)
    .count() as u64;
    assert!(whole > 0 && whole < 200, "{whole}");
    let (ok, text) = stride(&["inspect", cut.to_str().unwrap()])?;
    assert!(ok, "{text}");
    assert!(text.contains("mcap file ends early"), "{text}");
    // One episode, open at the cut: whole × 64 steps, the last without a next state.
    assert!(text.contains(&format!("{}", whole * 64 - 1)), "{whole} chunks:\n{text}");
    let prefix = unique_prefix("cut-file");
    let (mut replay, _addr) = start_service(
        "replay",
        dir.path(),
        &["replay", "--service-prefix", &prefix, "--no-shm", "--load", cut.to_str().unwrap()],
    )?;
    // `--load` finishes the cut file first: the same whole messages, now with a summary.
    let log = replay.log();
    assert!(log.contains("cut mcap segment finished"), "{log}");
    assert!(
        log.contains(&format!("chunks={whole}")) && log.contains(&format!("transitions={}", whole * 64 - 1)),
        "{log}"
    );
    let finished = std::fs::read(&cut)?;
    assert!(mcap::Summary::read(&finished)?.is_some(), "the cut file has a summary now");
    assert_eq!(mcap::MessageStream::new(&finished)?.count() as u64, whole);
    replay.stop_cleanly()?;
    Ok(())
}

/// Chunk `seq` of actor 7: 16 steps, ten chunks an episode.
fn insert_chunk(seq: u64) -> Chunk {
    let steps = 16usize;
    Chunk {
        schema_version: CHUNK_SCHEMA_VERSION,
        incarnation: 1,
        actor_id: 7,
        sequence: seq,
        episode_id: seq / 10,
        first_step: (seq % 10) * steps as u64,
        env_id: "pendulum".into(),
        dt: 0.01,
        obs_dim: 3,
        act_dim: 1,
        step_count: steps as u32,
        episode_start: seq.is_multiple_of(10),
        truncated: seq % 10 == 9,
        obs: (0..steps * 3).map(|i| (i as f32 + seq as f32).sin()).collect(),
        act: vec![0.1; steps],
        reward: vec![1.0; steps],
        final_obs: if seq % 10 == 9 { vec![0.0; 3] } else { Vec::new() },
        ..Chunk::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_insert_reply_means_the_chunks_survive_kill_9() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        tokio::time::timeout(Duration::from_secs(120), async {
            let dir = tempfile::tempdir()?;
            let record = dir.path().join("rec");
            let prefix = unique_prefix("durable-insert");
            let (mut replay, addr) = start_service(
                "replay",
                dir.path(),
                &["replay", "--service-prefix", &prefix, "--no-shm", "--record-dir", record.to_str().unwrap()],
            )?;
            let mut client = stride_tests::connect_replay(&addr).await?;
            // Many small inserts, each acknowledged; then kill -9 at once.
            let mut acked = 0u64;
            for batch in 0..40u64 {
                let chunks: Vec<Chunk> = (batch * 5..batch * 5 + 5).map(insert_chunk).collect();
                let ack = client.insert(tokio_stream::iter(chunks)).await?.into_inner();
                assert_eq!(ack.accepted, 5, "{ack:?}");
                acked += 5;
            }
            Command::new("kill").arg("-KILL").arg(replay.pid().expect("running").to_string()).status()?;
            let _ = replay.wait(Duration::from_secs(10))?;
            // Read the segment back with the mcap library alone: every acked chunk is there, once.
            let mut sequences = Vec::new();
            for entry in std::fs::read_dir(&record)? {
                let bytes = std::fs::read(entry?.path())?;
                for message in
                    mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())?
                {
                    let Ok(message) = message else { break };
                    let chunk: Chunk = prost::Message::decode(message.data.as_ref())?;
                    sequences.push(chunk.sequence);
                }
            }
            sequences.sort_unstable();
            assert_eq!(sequences, (0..acked).collect::<Vec<_>>(), "every acknowledged chunk, once");
            Ok(())
        })
        .await?
    })
    .await
}
