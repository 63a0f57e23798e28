//! Bearer tokens and listen addresses against real `stride replay` and
//! `stride learner` processes: an `Insert` without the token or with a wrong
//! one is UNAUTHENTICATED and stores nothing, with it it is accepted; the
//! learner's weight RPCs likewise; a non-loopback listen address is refused
//! without `--insecure`.

use std::time::Duration;

use stride_proto::CHUNK_SCHEMA_VERSION;
use stride_proto::auth::BearerToken;
use stride_proto::pb::{self, Chunk, GetPolicyRequest, policy_service_client::PolicyServiceClient};
use stride_proto::tonic::{Code, Request};
use stride_tests::{ChildGuard, connect_replay, start_service, unique_prefix};

fn episode(actor: u32) -> Chunk {
    Chunk {
        schema_version: CHUNK_SCHEMA_VERSION,
        actor_id: actor,
        env_id: "pendulum".into(),
        dt: 0.01,
        obs_dim: 3,
        act_dim: 1,
        step_count: 80,
        episode_start: true,
        truncated: true,
        obs: vec![0.2; 240],
        act: vec![0.1; 80],
        reward: vec![1.0; 80],
        final_obs: vec![0.0; 3],
        ..Chunk::default()
    }
}

fn insert(chunk: Chunk, token: Option<&BearerToken>) -> Request<tokio_stream::Iter<std::vec::IntoIter<Chunk>>> {
    let mut request = Request::new(tokio_stream::iter(vec![chunk]));
    if let Some(token) = token {
        token.attach(&mut request);
    }
    request
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_token_holders_write_and_read_weights() -> anyhow::Result<()> {
    tokio::time::timeout(Duration::from_secs(120), async {
        let dir = tempfile::tempdir()?;
        let token_file = dir.path().join("token");
        std::fs::write(&token_file, "correct-horse-battery-staple\n")?;
        let token = BearerToken::from_file(&token_file)?;
        let wrong = BearerToken::new("incorrect-horse-battery-staple").map_err(anyhow::Error::msg)?;
        let token_arg = token_file.to_str().unwrap();
        let prefix = unique_prefix("auth");
        let (mut replay, addr) = start_service(
            "replay",
            dir.path(),
            &["replay", "--service-prefix", &prefix, "--min-size", "16", "--token-file", token_arg],
        )?;
        let mut client = connect_replay(&addr).await?;
        for (request_token, name) in [(None, "missing"), (Some(&wrong), "wrong")] {
            let err = client.insert(insert(episode(1), request_token)).await.unwrap_err();
            assert_eq!(err.code(), Code::Unauthenticated, "{name} token: {err:?}");
        }
        let info = client.info(pb::InfoRequest {}).await?.into_inner();
        assert!(info.tables.is_empty() && info.accepted_chunks == 0, "nothing stored: {info:?}");
        assert_eq!(info.rejected.iter().find(|r| r.reason == "token:unauthenticated").map(|r| r.count), Some(2));
        let ack = client.insert(insert(episode(1), Some(&token))).await?.into_inner();
        assert_eq!(ack.accepted, 1);

        // The learner's weights are for token holders too.
        let config = dir.path().join("learner.toml");
        std::fs::write(
            &config,
            format!(
                "replay = \"http://{addr}\"\nhidden = [8, 8]\nbatch_size = 16\nupdates = 50\npublish_every = 50\n\
                 token_file = \"{}\"\n",
                token_file.display()
            ),
        )?;
        let (mut learner, learner_addr) =
            start_service("learner", dir.path(), &["learner", "--config", config.to_str().unwrap()])?;
        let mut policy = PolicyServiceClient::connect(format!("http://{learner_addr}")).await?;
        let err = policy.get_policy(GetPolicyRequest {}).await.unwrap_err();
        assert_eq!(err.code(), Code::Unauthenticated, "{err:?}");
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        loop {
            let mut request = Request::new(GetPolicyRequest {});
            token.attach(&mut request);
            match policy.get_policy(request).await {
                Ok(_) => break,
                Err(status) if status.code() == Code::FailedPrecondition => {
                    anyhow::ensure!(std::time::Instant::now() < deadline, "{}", learner.log());
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                Err(status) => anyhow::bail!("{status:?}"),
            }
        }
        drop((client, policy));
        assert!(learner.terminate(Duration::from_secs(20))?.success());
        assert!(replay.terminate(Duration::from_secs(20))?.success());
        Ok(())
    })
    .await?
}

#[test]
fn a_non_loopback_address_needs_insecure() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let replay = ["replay", "--listen", "0.0.0.0:0", "--no-shm"];
    let learner = ["learner", "--listen", "0.0.0.0:0"];
    for args in [&replay[..], &learner[..]] {
        let service = args[0];
        let log = dir.path().join(format!("{service}.log"));
        let mut child = ChildGuard::spawn(service, args, &log)?;
        let status = child.wait(Duration::from_secs(30))?;
        let text = std::fs::read_to_string(&log)?;
        assert!(!status.success(), "{service} listened on 0.0.0.0:\n{text}");
        assert!(text.contains("refusing to listen on 0.0.0.0") && text.contains("--insecure"), "{text}");
    }
    Ok(())
}
