//! The learner across real processes: `stride replay` fed by three `stride
//! actor`s, `stride learner` training small networks on adaptive-N batches,
//! policy versions over `WatchPolicy` / `GetPolicy`, and `Act` answering with
//! the new version while refusing bad requests by field.

use std::time::{Duration, Instant};

use stride_policy::weights::PolicyWeights;
use stride_proto::pb::{
    self, ActRequest, GetPolicyRequest, ReportPlayedRequest, WatchPolicyRequest,
    policy_service_client::PolicyServiceClient,
};
use stride_proto::tonic::Code;
use stride_tests::{ChildGuard, connect_replay, services_with_prefix, start_service, unique_prefix};

const UPDATES: u64 = 400;
const PUBLISH_EVERY: u64 = 100;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn learner_trains_publishes_versions_and_acts() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let prefix = unique_prefix("learner");
        let (mut replay, replay_addr) = replay_with_data(dir.path(), &prefix).await?;
        let replay_client = connect_replay(&replay_addr).await?;

        let config = dir.path().join("learner.toml");
        let checkpoints = dir.path().join("checkpoints");
        std::fs::write(
            &config,
            format!(
                "replay = \"http://{replay_addr}\"\nlisten = \"127.0.0.1:0\"\nhidden = [32, 32]\nbatch_size = 64\n\
                 updates = {UPDATES}\npublish_every = {PUBLISH_EVERY}\nseed = 3\nmetrics_every = 100\ncheckpoint_every = 200\n\
                 checkpoint_dir = \"{}\"\nmetrics_path = \"{}\"\n[sampler]\nmode = \"adaptive\"\nprefetch = 4\n",
                checkpoints.display(),
                dir.path().join("train.jsonl").display()
            ),
        )?;
        let (mut learner, learner_addr) =
            start_service("learner", dir.path(), &["learner", "--config", config.to_str().unwrap()])?;
        let mut policy =
            PolicyServiceClient::connect(format!("http://{learner_addr}")).await?.max_decoding_message_size(stride_proto::MAX_MESSAGE_BYTES);

        // An evaluator follows the learner while it trains: deterministic episodes,
        // nothing published, one metrics line per episode.
        let eval_metrics = dir.path().join("eval.jsonl");
        let learner_url = format!("http://{learner_addr}");
        let mut evaluator = ChildGuard::spawn(
            "evaluator",
            &[
                "actor",
                "--actor-id",
                "9",
                "--dt",
                "0.01",
                "--seed",
                "1",
                "--learner",
                &learner_url,
                "--deterministic",
                "--no-publish",
                "--metrics",
                eval_metrics.to_str().unwrap(),
                "--service-prefix",
                &prefix,
            ],
            &dir.path().join("evaluator.log"),
        )?;

        // Every version arrives on the watch stream, in order, without restart.
        let mut watch = policy.watch_policy(WatchPolicyRequest { after_version: None }).await?.into_inner();
        let final_version = UPDATES / PUBLISH_EVERY;
        let mut seen = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(240);
        while seen.last().copied().unwrap_or(0) < final_version {
            anyhow::ensure!(Instant::now() < deadline, "versions seen {seen:?}; log:\n{}", learner.log());
            let version = tokio::time::timeout(Duration::from_secs(60), watch.message()).await??.expect("stream open");
            let weights = PolicyWeights::from_safetensors(&version.safetensors)?;
            assert_eq!(weights.version, version.version);
            assert_eq!(weights.step, version.version * PUBLISH_EVERY, "published every {PUBLISH_EVERY} updates");
            seen.push(version.version);
        }
        assert!(seen.windows(2).all(|w| w[0] < w[1]), "increasing versions {seen:?}");

        let latest = policy.get_policy(GetPolicyRequest {}).await?.into_inner();
        assert_eq!(latest.version, final_version);
        let act = policy
            .act(ActRequest { obs: vec![1.0, 0.0, 0.0, 0.0, 1.0, -2.0], dt: 0.01, deterministic: true, seed: None })
            .await?
            .into_inner();
        assert_eq!((act.version, act.act_dim, act.action.len()), (final_version, 1, 2));
        assert!(act.action.iter().all(|a| a.is_finite() && a.abs() <= 2.0), "torques within ±2: {:?}", act.action);

        for (request, field) in [
            (ActRequest { obs: vec![1.0, 0.0], dt: 0.01, deterministic: true, seed: None }, "obs"),
            (ActRequest { obs: vec![1.0, f32::NAN, 0.0], dt: 0.01, deterministic: true, seed: None }, "obs"),
            (ActRequest { obs: vec![1.0, 0.0, 0.0], dt: 0.07, deterministic: false, seed: Some(1) }, "dt"),
        ] {
            let err = policy.act(request).await.unwrap_err();
            assert_eq!(err.code(), Code::InvalidArgument, "{field}: {err:?}");
            assert!(err.message().contains(&format!("`{field}`")), "{}", err.message());
        }
        // The evaluator switched versions without restart and ends on the last one.
        let versions_played = |path: &std::path::Path| -> anyhow::Result<Vec<u64>> {
            let records = stride_proto::metric_lines::read_records::<stride_proto::metric_lines::EpisodeRecord>(path)?;
            Ok(records.into_iter().filter_map(|e| e.policy_version).collect())
        };
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let played = versions_played(&eval_metrics)?;
            if played.last() == Some(&final_version) {
                assert!(played.windows(2).all(|w| w[0] <= w[1]), "versions only move forward: {played:?}");
                assert!(played.first() < played.last(), "the evaluator saw an earlier version first: {played:?}");
                break;
            }
            anyhow::ensure!(
                Instant::now() < deadline,
                "evaluator never played the final version; log:\n{}",
                evaluator.log()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        evaluator.stop_cleanly()?;

        drop((policy, watch, replay_client));
        learner.stop_cleanly()?;
        assert!(learner.log().contains("training finished"));

        // Metrics and a checkpoint were written; --resume continues the step count.
        let metrics = std::fs::read_to_string(dir.path().join("train.jsonl"))?;
        let train_lines = metrics.lines().filter(|l| l.contains("\"kind\":\"train\"")).count() as u64;
        assert_eq!(train_lines, UPDATES / 100, "one line per 100 updates");
        assert!(metrics.contains("mean_q_per_dt") && metrics.contains("batch_wait_fraction"));
        assert!(checkpoints.join("checkpoint.safetensors").exists());
        let more = (UPDATES + 2 * PUBLISH_EVERY).to_string();
        let (mut resumed, addr2) = start_service(
            "learner-resumed",
            dir.path(),
            &["learner", "--config", config.to_str().unwrap(), "--resume", "--updates", &more],
        )?;
        let mut policy2 = PolicyServiceClient::connect(format!("http://{addr2}")).await?;
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            // Until it has found its tables the resumed learner has published nothing.
            let latest = match policy2.get_policy(GetPolicyRequest {}).await {
                Ok(latest) => latest.into_inner(),
                Err(status) if status.code() == Code::FailedPrecondition => {
                    anyhow::ensure!(Instant::now() < deadline, "resumed learner never published:\n{}", resumed.log());
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
                Err(status) => return Err(status.into()),
            };
            if latest.version == final_version + 2 {
                assert_eq!(latest.step, UPDATES + 2 * PUBLISH_EVERY, "the step count continued");
                break;
            }
            assert!(latest.version >= final_version, "a resumed learner starts from its checkpoint's version");
            anyhow::ensure!(Instant::now() < deadline, "resumed learner stalled:\n{}", resumed.log());
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        drop(policy2);
        assert!(resumed.log().contains("resumed from checkpoint"), "{}", resumed.log());
        resumed.stop_cleanly()?;
        replay.stop_cleanly()?;
        assert!(services_with_prefix(&prefix).is_empty());
        Ok(())
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_holding_learner_publishes_a_version_only_once_its_evaluators_played_the_last() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let prefix = unique_prefix("learner-hold");
        let (mut replay, replay_addr) = replay_with_data(dir.path(), &prefix).await?;
        let config = dir.path().join("learner.toml");
        // 300 updates of a 16-16 network take well under a second: without the
        // hold, versions 1–3 would follow version 0 at once.
        std::fs::write(
            &config,
            format!(
                "replay = \"http://{replay_addr}\"\nlisten = \"127.0.0.1:0\"\nhidden = [16, 16]\nbatch_size = 64\n\
                 updates = 300\npublish_every = 100\nhold_for_evaluators = 2\nhold_timeout_seconds = 120\nseed = 5\n"
            ),
        )?;
        let (mut learner, addr) =
            start_service("learner", dir.path(), &["learner", "--config", config.to_str().unwrap()])?;
        let mut client = PolicyServiceClient::connect(format!("http://{addr}"))
            .await?
            .max_decoding_message_size(stride_proto::MAX_MESSAGE_BYTES);
        let mut stream = client.watch_policy(WatchPolicyRequest { after_version: None }).await?.into_inner();
        let quiet = Duration::from_millis(1500);
        let mut next = async |within: Duration| -> anyhow::Result<Option<u64>> {
            Ok(match tokio::time::timeout(within, stream.message()).await {
                Ok(message) => message?.map(|v| v.version),
                Err(_) => None,
            })
        };
        assert_eq!(next(Duration::from_secs(60)).await?, Some(0));
        for version in 0..3 {
            assert_eq!(next(quiet).await?, None, "version {} before version {version} was played", version + 1);
            let played = client.report_played(ReportPlayedRequest { actor_id: 1000, version }).await?.into_inner();
            assert_eq!(played.evaluators, 1);
            // The same evaluator again does not count as the second one.
            client.report_played(ReportPlayedRequest { actor_id: 1000, version }).await?;
            assert_eq!(next(quiet).await?, None, "one of two evaluators released version {}", version + 1);
            let played = client.report_played(ReportPlayedRequest { actor_id: 1001, version }).await?.into_inner();
            assert_eq!(played.evaluators, 2);
            assert_eq!(next(Duration::from_secs(60)).await?, Some(version + 1));
        }
        let refused = client
            .report_played(ReportPlayedRequest { actor_id: 1000, version: 9 })
            .await
            .expect_err("version 9 was never published");
        assert_eq!(refused.code(), Code::InvalidArgument);
        assert!(refused.message().contains("version"), "{}", refused.message());
        learner.stop_cleanly()?;
        assert!(learner.log().contains("held_seconds="), "{}", learner.log());
        replay.stop_cleanly()?;
        assert!(services_with_prefix(&prefix).is_empty());
        Ok(())
    })
    .await
}

/// A replay under `prefix` holding two finished episodes at each of three δt.
async fn replay_with_data(dir: &std::path::Path, prefix: &str) -> anyhow::Result<(ChildGuard, String)> {
    let (replay, replay_addr) =
        start_service("replay", dir, &["replay", "--service-prefix", prefix, "--min-size", "64"])?;
    let mut actors = Vec::new();
    for (i, dt) in ["0.02", "0.01", "0.005"].iter().enumerate() {
        let (id, seed) = (i.to_string(), (7 + i).to_string());
        let args =
            ["actor", "--actor-id", &id, "--dt", dt, "--seed", &seed, "--episodes", "2", "--service-prefix", prefix];
        actors.push(ChildGuard::spawn(&format!("actor-{i}"), &args, &dir.join(format!("actor-{i}.log")))?);
    }
    for actor in &mut actors {
        assert!(actor.wait(Duration::from_secs(120))?.success(), "{}", actor.log());
    }
    let mut replay_client = connect_replay(&replay_addr).await?;
    let deadline = Instant::now() + Duration::from_secs(30);
    while replay_client
        .info(pb::InfoRequest {})
        .await?
        .into_inner()
        .tables
        .iter()
        .filter(|t| t.complete_episodes == 2)
        .count()
        < 3
    {
        anyhow::ensure!(Instant::now() < deadline, "episodes not stored");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    Ok((replay, replay_addr))
}

/// Every version a `WatchPolicy` stream delivers until `until` returns true or `timeout`.
async fn watch_versions(
    addr: &str,
    timeout: Duration,
    mut until: impl FnMut(&[PolicyWeights]) -> bool,
) -> anyhow::Result<Vec<PolicyWeights>> {
    let mut client = PolicyServiceClient::connect(format!("http://{addr}"))
        .await?
        .max_decoding_message_size(stride_proto::MAX_MESSAGE_BYTES);
    let mut stream = client.watch_policy(WatchPolicyRequest { after_version: None }).await?.into_inner();
    let deadline = Instant::now() + timeout;
    let mut seen = Vec::new();
    while !until(&seen) {
        let left = deadline.saturating_duration_since(Instant::now());
        anyhow::ensure!(
            !left.is_zero(),
            "versions seen: {:?}",
            seen.iter().map(|w: &PolicyWeights| w.version).collect::<Vec<_>>()
        );
        let Some(version) = tokio::time::timeout(left, stream.message()).await?? else { break };
        seen.push(PolicyWeights::from_safetensors(&version.safetensors)?);
    }
    Ok(seen)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_learner_killed_and_resumed_never_reuses_a_version() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        tokio::time::timeout(Duration::from_secs(300), async {
            let dir = tempfile::tempdir()?;
            let prefix = unique_prefix("learner-kill");
            let (mut replay, replay_addr) = replay_with_data(dir.path(), &prefix).await?;
            let config = dir.path().join("learner.toml");
            let metrics = dir.path().join("train.jsonl");
            // Checkpoints between publications too, so the one resumed from is
            // usually newer than the last version.
            std::fs::write(
                &config,
                format!(
                    "replay = \"http://{replay_addr}\"\nhidden = [16, 16]\nbatch_size = 64\nupdates = 6000\n\
                     publish_every = 1000\ncheckpoint_every = 70\nmetrics_every = 100\nseed = 4\n\
                     checkpoint_dir = \"{}\"\nmetrics_path = \"{}\"\n",
                    dir.path().join("checkpoints").display(),
                    metrics.display()
                ),
            )?;
            let config_arg = config.to_str().unwrap();
            let (mut first, addr) = start_service("learner", dir.path(), &["learner", "--config", config_arg])?;
            let before =
                watch_versions(&addr, Duration::from_secs(120), |seen| seen.last().is_some_and(|w| w.version >= 2))
                    .await?;
            // Past the last publication, so the newest checkpoint is not a published version.
            let deadline = Instant::now() + Duration::from_secs(60);
            while !std::fs::read_to_string(&metrics)?.lines().any(|l| l.contains("\"step\":2100")) {
                anyhow::ensure!(Instant::now() < deadline, "no step 2100:\n{}", first.log());
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            std::process::Command::new("kill").arg("-KILL").arg(first.pid().expect("running").to_string()).status()?;
            assert!(!first.wait(Duration::from_secs(10))?.success());

            let (mut second, addr) =
                start_service("learner-resumed", dir.path(), &["learner", "--config", config_arg, "--resume"])?;
            let after =
                watch_versions(&addr, Duration::from_secs(120), |seen| seen.last().is_some_and(|w| w.step == 6000))
                    .await?;
            assert!(
                second.log().contains("resumed from checkpoint") && second.log().contains("rng_restored=true"),
                "{}",
                second.log()
            );
            // One number, one set of weights, across both processes; numbers only grow.
            let all: Vec<&PolicyWeights> = before.iter().chain(&after).collect();
            for a in &all {
                for b in &all {
                    if a.version == b.version {
                        assert_eq!(
                            (a.step, &a.net, a.head),
                            (b.step, &b.net, b.head),
                            "version {} served twice differently",
                            a.version
                        );
                    } else {
                        assert_eq!(
                            a.version < b.version,
                            a.step < b.step,
                            "versions {} and {} out of step order",
                            a.version,
                            b.version
                        );
                    }
                }
            }
            assert!(after.first().is_some_and(|w| w.version >= before.last().expect("seen").version));
            let text = std::fs::read_to_string(&metrics)?;
            assert_eq!(text.lines().filter(|l| l.contains("\"kind\":\"resume\"")).count(), 1, "{text}");
            second.stop_cleanly()?;
            replay.stop_cleanly()?;
            Ok(())
        })
        .await?
    })
    .await
}
