//! A sharded replay across real processes: two `stride replay` shards fed by
//! `stride actor`s (shard 0 holds δt 0.02 and 0.005, shard 1 holds 0.01 and a
//! second 0.02 actor, so one table is split across shards), one `stride
//! learner` sampling both. Checked: rows come from both shards in the planned
//! split (learner `/metrics` and metric lines), `stride info` shows both; a
//! table that appears on a shard during training (a new, coarser δt) joins the
//! learner's plan and its batches; a shard killed with `kill -9` and restarted
//! with `--resume` within the shard
//! timeout is rejoined; a shard killed for good makes the learner exit with an
//! error naming it, within the timeout, instead of waiting forever.

use std::path::Path;
use std::time::{Duration, Instant};

use stride_proto::pb;
use stride_tests::{ChildGuard, connect_replay, start_service, start_service_on, unique_prefix};

/// How long the learner waits for a lost shard.
const SHARD_TIMEOUT_SECONDS: f64 = 4.0;

/// Starts a recording shard under `prefix` and one actor per `(actor id, δt)`.
async fn shard_with_data(
    dir: &Path,
    name: &str,
    prefix: &str,
    actors: &[(u32, &str)],
) -> anyhow::Result<(ChildGuard, String)> {
    let record = dir.join(format!("{name}-data"));
    let (shard, addr) = start_service(
        name,
        dir,
        &["replay", "--service-prefix", prefix, "--min-size", "64", "--record-dir", record.to_str().unwrap()],
    )?;
    let mut running = Vec::new();
    for &(id, dt) in actors {
        let (id, seed) = (id.to_string(), (11 + id).to_string());
        let args =
            ["actor", "--actor-id", &id, "--dt", dt, "--seed", &seed, "--episodes", "1", "--service-prefix", prefix];
        running.push(ChildGuard::spawn(
            &format!("{name}-actor-{id}"),
            &args,
            &dir.join(format!("{name}-actor-{id}.log")),
        )?);
    }
    for actor in &mut running {
        assert!(actor.wait(Duration::from_secs(120))?.success(), "{}", actor.log());
    }
    let mut client = connect_replay(&addr).await?;
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        let complete: u64 = info.tables.iter().map(|t| t.complete_episodes).sum();
        if complete == actors.len() as u64 {
            break;
        }
        anyhow::ensure!(Instant::now() < deadline, "{name}: episodes not stored: {info:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    Ok((shard, addr))
}

use stride_tests::metric;

/// The learner's `/metrics` body.
async fn scrape(addr: &str) -> anyhow::Result<String> {
    let addr = addr.to_owned();
    tokio::task::spawn_blocking(move || stride_tests::scrape_metrics(&addr)).await?
}

/// Rows received per shard, from the learner's `/metrics`.
async fn rows_by_shard(metrics_addr: &str, urls: &[String]) -> anyhow::Result<Vec<f64>> {
    let text = scrape(metrics_addr).await?;
    Ok(urls
        .iter()
        .enumerate()
        .map(|(i, url)| {
            metric(&text, &format!("stride_learner_batch_rows_total{{shard=\"{i}\",replay=\"{url}\"}}")).unwrap_or(0.0)
        })
        .collect())
}

/// Reads the learner's metrics address from its log (it binds port 0).
fn metrics_addr(learner: &ChildGuard) -> Option<String> {
    let log = learner.log();
    let line = log.lines().find(|l| l.contains("serving Prometheus metrics"))?;
    let start = line.find("addr=")? + "addr=".len();
    Some(line[start..].split_whitespace().next()?.to_owned())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_learner_samples_every_shard_rejoins_a_restarted_one_and_reports_a_lost_one() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let (prefix0, prefix1) = (unique_prefix("shard0"), unique_prefix("shard1"));
        let (mut shard0, addr0) = shard_with_data(dir.path(), "shard0", &prefix0, &[(0, "0.02"), (1, "0.005")]).await?;
        let (mut shard1, addr1) = shard_with_data(dir.path(), "shard1", &prefix1, &[(2, "0.01"), (3, "0.02")]).await?;
        let urls = vec![format!("http://{addr0}"), format!("http://{addr1}")];

        // `stride info` lists both shards.
        let info = std::process::Command::new(stride_tests::stride_bin())
            .args(["info", "--addr", &urls[0], "--addr", &urls[1]])
            .output()?;
        let shown = String::from_utf8_lossy(&info.stdout);
        assert!(info.status.success(), "{shown}{}", String::from_utf8_lossy(&info.stderr));
        assert!(shown.contains(&format!("shard 0: {}", urls[0])) && shown.contains(&format!("shard 1: {}", urls[1])));
        assert!(shown.contains("2 shards, 2 answering"), "{shown}");

        let config = dir.path().join("learner.toml");
        std::fs::write(
            &config,
            format!(
                "replay = [\"{}\", \"{}\"]\nlisten = \"127.0.0.1:0\"\nmetrics_listen = \"127.0.0.1:0\"\n\
                 hidden = [16, 16]\nbatch_size = 64\nupdates = 1000000\npublish_every = 50\nseed = 3\n\
                 metrics_every = 50\nparallel_critics = false\ndt_conditioning = false\nshard_timeout_seconds = {SHARD_TIMEOUT_SECONDS}\n\
                 metrics_path = \"{}\"\n[sampler]\nprefetch = 2\n",
                urls[0],
                urls[1],
                dir.path().join("train.jsonl").display()
            ),
        )?;
        let (mut learner, _) =
            start_service("learner", dir.path(), &["learner", "--config", config.to_str().unwrap()])?;
        let metrics =
            metrics_addr(&learner).ok_or_else(|| anyhow::anyhow!("no metrics address:\n{}", learner.log()))?;

        // Rows from both shards, in the planned split: 64 rows, three δt tables,
        // 0.005 on shard 0, 0.01 on shard 1, 0.02 on both with equal transitions.
        let deadline = Instant::now() + Duration::from_secs(120);
        let rows = loop {
            let rows = rows_by_shard(&metrics, &urls).await?;
            if rows.iter().all(|&r| r >= 64.0 * 50.0) {
                break rows;
            }
            anyhow::ensure!(Instant::now() < deadline, "rows by shard {rows:?}; learner:\n{}", learner.log());
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        let share0 = rows[0] / (rows[0] + rows[1]);
        assert!((share0 - 0.5).abs() < 0.03, "shard 0 share {share0} of {rows:?}");
        assert!(learner.log().contains("sampling from shards"), "{}", learner.log());
        let lines = stride_proto::metric_lines::read_records::<stride_proto::metric_lines::TrainRecord>(
            &dir.path().join("train.jsonl"),
        )?;
        let last = lines.last().expect("a metrics line");
        assert!(last.rows_by_shard.len() == 2 && last.rows_by_shard.iter().all(|&r| r > 0), "{last:?}");
        assert!(!last.mean_q_per_dt.contains_key("0.04"), "{last:?}");

        // A table at a new δt appears on shard 1 while the learner trains: it joins the plan.
        let args = ["actor", "--actor-id", "4", "--dt", "0.04", "--seed", "15", "--episodes", "1", "--service-prefix"];
        let mut late = ChildGuard::spawn(
            "shard1-actor-late",
            &[&args[..], &[prefix1.as_str()]].concat(),
            &dir.path().join("shard1-actor-late.log"),
        )?;
        assert!(late.wait(Duration::from_secs(120))?.success(), "{}", late.log());
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let lines = stride_proto::metric_lines::read_records::<stride_proto::metric_lines::TrainRecord>(
                &dir.path().join("train.jsonl"),
            )?;
            if lines.last().is_some_and(|l| l.mean_q_per_dt.contains_key("0.04")) {
                break;
            }
            anyhow::ensure!(Instant::now() < deadline, "δt 0.04 never sampled; learner:\n{}", learner.log());
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        assert!(learner.log().contains("sampling plan made again"), "{}", learner.log());

        // kill -9 shard 1, restart it on its port from its recording: the learner rejoins it.
        let updates_before = metric(&scrape(&metrics).await?, "stride_learner_updates_total").unwrap_or(0.0);
        shard1.kill9()?;
        let record1 = dir.path().join("shard1-data");
        let (mut shard1, _) = start_service_on(
            "shard1-restarted",
            dir.path(),
            &[
                "replay",
                "--service-prefix",
                &prefix1,
                "--min-size",
                "64",
                "--record-dir",
                record1.to_str().unwrap(),
                "--resume",
            ],
            &addr1,
        )?;
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let text = scrape(&metrics).await?;
            let up = metric(&text, &format!("stride_learner_shard_up{{shard=\"1\",replay=\"{}\"}}", urls[1]));
            let losses =
                metric(&text, &format!("stride_learner_shard_losses_total{{shard=\"1\",replay=\"{}\"}}", urls[1]));
            let updates = metric(&text, "stride_learner_updates_total").unwrap_or(0.0);
            if up == Some(1.0) && losses == Some(1.0) && updates > updates_before + 200.0 {
                break;
            }
            anyhow::ensure!(
                Instant::now() < deadline,
                "shard 1 not rejoined (up {up:?}, losses {losses:?}, updates {updates}); learner:\n{}",
                learner.log()
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        assert!(learner.log().contains("replay shard back"), "{}", learner.log());

        // kill -9 it for good: the learner stops with an error naming it, within the timeout.
        shard1.kill9()?;
        let lost_at = Instant::now();
        let status = learner.wait(Duration::from_secs_f64(SHARD_TIMEOUT_SECONDS + 30.0))?;
        assert!(!status.success(), "the learner must fail when a shard is lost:\n{}", learner.log());
        assert!(lost_at.elapsed() < Duration::from_secs_f64(SHARD_TIMEOUT_SECONDS + 30.0));
        let log = learner.log();
        assert!(log.contains(&format!("replay shard 1 ({}) lost", urls[1])), "{log}");
        shard0.stop_cleanly()?;
        stride_tests::cleanup_dead_nodes();
        for prefix in [&prefix0, &prefix1] {
            assert!(stride_tests::services_with_prefix(prefix).is_empty(), "{prefix} left in /dev/shm");
        }
        Ok(())
    })
    .await
}
