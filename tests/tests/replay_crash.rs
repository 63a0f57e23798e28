//! The replay killed with `kill -9` twice while three real-time actors publish
//! (over iceoryx2, and over gRPC `Insert` as from another host), restarted
//! each time with `--resume` on its record directory: every actor exits 0, and
//! the MCAP segments — read back with the `mcap` library alone — hold every
//! step the actors produced exactly once, and the replay's tables hold every
//! episode whole (no chunk arrived before an older one). Every segment the
//! crashes cut is finished by the next `--resume`: each file then opens in the
//! Python `mcap` package's default (summary-first) reader.

use std::collections::BTreeSet;
use std::process::Command;
use std::time::{Duration, Instant};

use stride_proto::pb::{self, Chunk};
use stride_tests::{ChildGuard, connect_replay, recorded_steps, start_service_on, unique_prefix};

const EPISODES: u64 = 2;
const EPISODE_SECONDS: f64 = 2.0;
const DTS: [f64; 3] = [0.02, 0.01, 0.005];

/// A real-time actor config (one step per δt of wall-clock time), over
/// `Insert` to `replay` if given.
fn actor_toml(id: u32, dt: f64, prefix: &str, replay: Option<&str>) -> String {
    let transport = replay.map_or(String::new(), |addr| format!("replay = \"http://{addr}\"\n"));
    format!(
        "actor_id = {id}\nseed = {}\nepisodes = {EPISODES}\nservice_prefix = \"{prefix}\"\nrealtime = true\n\
         chunk_steps = 16\n{transport}[env]\nname = \"pendulum\"\ndt = {dt}\nepisode_seconds = {EPISODE_SECONDS}\n\
         [policy]\nkind = \"scripted\"\n",
        40 + id
    )
}

/// Chunks this replay process took from actors (not read back from segments).
async fn accepted(addr: &str) -> u64 {
    match connect_replay(addr).await {
        Ok(mut client) => client.info(pb::InfoRequest {}).await.map_or(0, |i| {
            let i = i.into_inner();
            i.accepted_chunks - i.resumed_chunks
        }),
        Err(_) => 0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_of_the_replay_loses_and_duplicates_nothing_over_iceoryx2() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async { crash_twice(false).await }).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_of_the_replay_loses_and_duplicates_nothing_over_insert() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async { crash_twice(true).await }).await
}

async fn crash_twice(over_insert: bool) -> anyhow::Result<()> {
    tokio::time::timeout(Duration::from_secs(180), async {
        let dir = tempfile::tempdir()?;
        let prefix = unique_prefix("replay-crash");
        let record = dir.path().join("data");
        let record_arg = record.to_str().unwrap().to_owned();
        let replay_args =
            ["replay", "--service-prefix", &prefix, "--record-dir", &record_arg, "--resume", "--min-size", "1"];
        // The same port after every restart, as a remote actor's address stays the same.
        let listen = format!("127.0.0.1:{}", std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port());
        let (mut replay, mut addr) = start_service_on("replay-0", dir.path(), &replay_args, &listen)?;
        let mut actors = Vec::new();
        for (i, dt) in DTS.iter().enumerate() {
            let path = dir.path().join(format!("actor-{i}.toml"));
            std::fs::write(&path, actor_toml(i as u32, *dt, &prefix, over_insert.then_some(listen.as_str())))?;
            let log = dir.path().join(format!("actor-{i}.log"));
            actors.push(ChildGuard::spawn(
                &format!("actor-{i}"),
                &["actor", "--config", path.to_str().unwrap()],
                &log,
            )?);
        }
        // Two crashes while the actors publish, each after the replay took some chunks.
        for crash in 1..=2 {
            let deadline = Instant::now() + Duration::from_secs(30);
            while accepted(&addr).await < 20 {
                anyhow::ensure!(Instant::now() < deadline, "no chunks before crash {crash}:\n{}", replay.log());
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            Command::new("kill").arg("-KILL").arg(replay.pid().expect("running").to_string()).status()?;
            assert!(!replay.wait(Duration::from_secs(10))?.success());
            let (next, next_addr) = start_service_on(&format!("replay-{crash}"), dir.path(), &replay_args, &listen)?;
            assert!(next.log().contains("replay restarted"), "{}", next.log());
            (replay, addr) = (next, next_addr);
        }
        for actor in &mut actors {
            let status = actor.wait(Duration::from_secs(60))?;
            assert!(status.success(), "an actor lost chunks:\n{}", actor.log());
        }
        let mut client = connect_replay(&addr).await?;
        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        eprintln!("{info:?}");
        assert_eq!(info.replay_restarts, 2, "{info:?}");
        // And the tables hold whole episodes, in order: a restarted replay never
        // saw a chunk before an older one (which would have opened a sequence gap
        // and split the episode into pieces).
        for a in &info.actors {
            assert_eq!(a.sequence_gaps, 0, "actor {}: chunks arrived out of order: {info:?}", a.actor_id);
        }
        for dt in DTS {
            let table = info.tables.iter().find(|t| t.dt == dt).expect("a table per δt");
            let per_episode = (EPISODE_SECONDS / dt).round() as u64;
            assert_eq!(
                (table.episodes, table.complete_episodes, table.transitions),
                (EPISODES, EPISODES, EPISODES * per_episode),
                "δt {dt}: {info:?}"
            );
        }
        drop(client);
        replay.stop_cleanly()?;

        // Counted from the files alone.
        let steps = recorded_steps(&record)?;
        if std::env::var_os("STRIDE_DEBUG_SEGMENTS").is_some() {
            for entry in std::fs::read_dir(&record)? {
                let path = entry?.path();
                let bytes = std::fs::read(&path)?;
                let mut seqs = Vec::new();
                for message in
                    mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())?
                {
                    let Ok(message) = message else { break };
                    let chunk: Chunk = prost::Message::decode(message.data.as_ref())?;
                    seqs.push((chunk.actor_id, chunk.sequence));
                }
                eprintln!("{}: {seqs:?}", path.display());
            }
        }
        assert_every_segment_is_whole(&record)?;
        let twice: Vec<_> = steps.iter().filter(|&(_, &n)| n > 1).map(|(k, _)| k).collect();
        assert!(twice.is_empty(), "recorded more than once: {twice:?}");
        for (i, dt) in DTS.iter().enumerate() {
            let per_episode = (EPISODE_SECONDS / dt).round() as u64;
            let want: BTreeSet<(u32, u64, u64)> =
                (0..EPISODES).flat_map(|e| (0..per_episode).map(move |s| (i as u32, e, s))).collect();
            let have: BTreeSet<(u32, u64, u64)> = steps.keys().filter(|k| k.0 == i as u32).copied().collect();
            let lost: Vec<_> = want.difference(&have).collect();
            assert!(lost.is_empty(), "actor {i} lost {} steps, first {:?}", lost.len(), lost.first());
            assert_eq!(have.len(), want.len(), "actor {i}: only the steps it produced");
        }
        Ok(())
    })
    .await?
}

#[test]
fn an_actor_whose_chunks_are_never_confirmed_exits_with_an_error() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    // A replay address nobody listens on: no Insert is ever acknowledged.
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let path = dir.path().join("actor.toml");
    std::fs::write(
        &path,
        format!(
            "actor_id = 1\nseed = 1\nepisodes = 1\nreplay = \"http://127.0.0.1:{port}\"\nwait_for_replay_seconds = 2\n\
             [env]\nname = \"pendulum\"\ndt = 0.01\nepisode_seconds = 1.0\n"
        ),
    )?;
    let mut actor =
        ChildGuard::spawn("actor", &["actor", "--config", path.to_str().unwrap()], &dir.path().join("a.log"))?;
    let status = actor.wait(Duration::from_secs(60))?;
    let log = actor.log();
    assert!(!status.success(), "{log}");
    // 100 steps in chunks of 64: two chunks, neither confirmed.
    assert!(log.contains("the replay did not confirm 2 chunk(s) of actor 1"), "{log}");
    Ok(())
}

/// Every segment in `dir` has its summary: the Rust reader finds it, and the
/// Python `mcap` package's default reader opens the file and reads as many
/// messages as a streaming read of it.
fn assert_every_segment_is_whole(dir: &std::path::Path) -> anyhow::Result<()> {
    let mut files: Vec<_> = std::fs::read_dir(dir)?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    files.sort();
    anyhow::ensure!(files.len() >= 3, "a segment per replay run: {files:?}");
    let mut streamed = 0usize;
    for path in &files {
        let bytes = std::fs::read(path)?;
        anyhow::ensure!(!stride_replay::segment_repair::is_cut(&bytes), "{} is still cut", path.display());
        anyhow::ensure!(mcap::Summary::read(&bytes)?.is_some(), "{} has no summary", path.display());
        streamed += mcap::MessageStream::new(&bytes)?.count();
    }
    let python = stride_actor::python::interpreter()?;
    let script = "import sys\nfrom mcap.reader import make_reader\nn = 0\nfor p in sys.argv[1:]:\n    \
                  with open(p, 'rb') as f:\n        r = make_reader(f)\n        \
                  assert r.get_summary() is not None, p\n        n += sum(1 for _ in r.iter_messages())\nprint(n)\n";
    let out = Command::new(python).arg("-c").arg(script).args(&files).output()?;
    anyhow::ensure!(out.status.success(), "python mcap failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let read: usize = String::from_utf8(out.stdout)?.trim().parse()?;
    anyhow::ensure!(read == streamed, "python mcap read {read} messages, a streaming read {streamed}");
    Ok(())
}
