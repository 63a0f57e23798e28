//! Bearer tokens, TLS and listen addresses against real `stride replay` and
//! `stride learner` processes: an `Insert` without the token or with a wrong
//! one is UNAUTHENTICATED and stores nothing, with it it is accepted; the
//! learner's weight RPCs likewise; over TLS (a self-signed certificate made
//! by the test) a remote actor with the CA and the token publishes, a plain
//! client gets nowhere; every read (`Sample`, `SampleStream`, `Info`) needs
//! the read token (or the write token) and health stays open; a
//! non-loopback listen address is refused without TLS and a token unless
//! `--insecure`.

use std::time::Duration;

use stride_proto::CHUNK_SCHEMA_VERSION;
use stride_proto::pb::{self, Chunk, GetPolicyRequest, policy_service_client::PolicyServiceClient};
use stride_proto::tonic::{Code, Request};
use stride_service::auth::BearerToken;
use stride_tests::{ChildGuard, connect_replay, start_service, unique_prefix};

fn episode(actor: u32) -> Chunk {
    Chunk {
        schema_version: CHUNK_SCHEMA_VERSION,
        incarnation: 1,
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

/// `message` as a request carrying `token` (if any).
fn with_token<T>(message: T, token: Option<&BearerToken>) -> Request<T> {
    let mut request = Request::new(message);
    if let Some(token) = token {
        token.attach(&mut request);
    }
    request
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
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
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
            let err = client.info(pb::InfoRequest {}).await.unwrap_err();
            assert_eq!(err.code(), Code::Unauthenticated, "reads need the token too: {err:?}");
            let info = client.info(with_token(pb::InfoRequest {}, Some(&token))).await?.into_inner();
            assert!(info.tables.is_empty() && info.accepted_chunks == 0, "nothing stored: {info:?}");
            assert_eq!(info.rejected.iter().find(|r| r.reason == "token:unauthenticated").map(|r| r.count), Some(3));
            let ack = client.insert(insert(episode(1), Some(&token))).await?.into_inner();
            assert_eq!(ack.accepted, 1);

            // The learner's weights are for token holders too.
            let config = dir.path().join("learner.toml");
            std::fs::write(
                &config,
                format!(
                    "replay = \"http://{addr}\"\nhidden = [8, 8]\nbatch_size = 16\nupdates = 50\npublish_every = 50\n\
                     token_file = \"{}\"\nreplay_token_file = \"{}\"\n",
                    token_file.display(),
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
            learner.stop_cleanly()?;
            replay.stop_cleanly()?;
            Ok(())
        })
        .await?
    })
    .await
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_tls_with_a_token_a_remote_actor_publishes() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        tokio::time::timeout(Duration::from_secs(120), async {
            let dir = tempfile::tempdir()?;
            let rcgen::CertifiedKey { cert, signing_key } =
                rcgen::generate_simple_self_signed(vec!["localhost".to_owned(), "127.0.0.1".to_owned()])?;
            let (cert_path, key_path, token_path) =
                (dir.path().join("cert.pem"), dir.path().join("key.pem"), dir.path().join("token"));
            std::fs::write(&cert_path, cert.pem())?;
            std::fs::write(&key_path, signing_key.serialize_pem())?;
            std::fs::write(&token_path, "a-token-for-the-tls-test")?;
            let (cert_arg, key_arg, token_arg) =
                (cert_path.to_str().unwrap(), key_path.to_str().unwrap(), token_path.to_str().unwrap());
            let prefix = unique_prefix("tls");
            let replay_args = [
                "replay",
                "--service-prefix",
                &prefix,
                "--no-shm",
                "--tls-cert",
                cert_arg,
                "--tls-key",
                key_arg,
                "--token-file",
                token_arg,
            ];
            let (mut replay, addr) = start_service("replay", dir.path(), &replay_args)?;
            let url = format!("https://{addr}");
            let channel = stride_service::auth::client_endpoint(&url, Some(&cert_path))?.connect().await?;
            let mut client = stride_proto::pb::replay_service_client::ReplayServiceClient::new(channel);
            let err = client.insert(insert(episode(1), None)).await.unwrap_err();
            assert_eq!(err.code(), Code::Unauthenticated, "{err:?}");
            // A plain-text client cannot even talk to it.
            let plain =
                stride_proto::pb::replay_service_client::ReplayServiceClient::connect(format!("http://{addr}")).await;
            if let Ok(mut plain) = plain {
                assert!(plain.info(pb::InfoRequest {}).await.is_err(), "plain text answered over TLS");
            }
            // A remote actor with the CA and the token.
            let log = dir.path().join("actor.log");
            let args = [
                "actor",
                "--actor-id",
                "4",
                "--dt",
                "0.01",
                "--seed",
                "2",
                "--episodes",
                "2",
                "--replay",
                &url,
                "--tls-ca",
                cert_arg,
                "--token-file",
                token_arg,
            ];
            let mut actor = ChildGuard::spawn("actor", &args, &log)?;
            assert!(actor.wait(Duration::from_secs(60))?.success(), "{}", actor.log());
            // S11 (docs/PROTOCOL.md): a wrong token or a CA that did not sign
            // the replay's certificate is final. The actor fails with the
            // refusal (not the 30 s confirm timeout's "confirmed none").
            let wrong_token = dir.path().join("wrong-token");
            std::fs::write(&wrong_token, "a-token-that-is-not-the-replays")?;
            let rcgen::CertifiedKey { cert: other, .. } =
                rcgen::generate_simple_self_signed(vec!["localhost".to_owned()])?;
            let other_ca = dir.path().join("other-ca.pem");
            std::fs::write(&other_ca, other.pem())?;
            for (id, ca, token, expect) in [
                ("5", cert_path.as_path(), wrong_token.as_path(), "Unauthenticated"),
                ("6", other_ca.as_path(), token_path.as_path(), "TLS"),
            ] {
                let mut args = args.map(str::to_owned);
                args[2] = id.to_owned();
                args[12] = ca.display().to_string();
                args[14] = token.display().to_string();
                let log = dir.path().join(format!("actor-{id}.log"));
                let args: Vec<&str> = args.iter().map(String::as_str).collect();
                let mut refused = ChildGuard::spawn("actor", &args, &log)?;
                let status = refused.wait(Duration::from_secs(25))?;
                let text = refused.log();
                assert!(!status.success(), "actor {id} must fail: {text}");
                assert!(text.contains("refused the chunks") && text.contains(expect), "actor {id}: {text}");
            }
            let token = BearerToken::from_file(&token_path)?;
            let info = client.info(with_token(pb::InfoRequest {}, Some(&token))).await?.into_inner();
            assert_eq!(info.tables.iter().map(|t| t.complete_episodes).sum::<u64>(), 2, "{info:?}");
            drop(client);
            replay.stop_cleanly()?;
            Ok(())
        })
        .await?
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_tls_every_read_needs_the_read_or_the_write_token() -> anyhow::Result<()> {
    stride_tests::within(stride_tests::ASYNC_TEST_TIMEOUT, async {
        tokio::time::timeout(Duration::from_secs(120), async {
            let dir = tempfile::tempdir()?;
            let rcgen::CertifiedKey { cert, signing_key } =
                rcgen::generate_simple_self_signed(vec!["localhost".to_owned(), "127.0.0.1".to_owned()])?;
            let path = |name: &str| dir.path().join(name);
            std::fs::write(path("cert.pem"), cert.pem())?;
            std::fs::write(path("key.pem"), signing_key.serialize_pem())?;
            std::fs::write(path("write"), "the-token-that-writes")?;
            std::fs::write(path("read"), "the-token-that-only-reads")?;
            let arg = |name: &str| path(name).to_str().unwrap().to_owned();
            let prefix = unique_prefix("read-token");
            let replay_args = [
                "replay".to_owned(),
                "--service-prefix".to_owned(),
                prefix,
                "--no-shm".to_owned(),
                "--min-size".to_owned(),
                "1".to_owned(),
                "--tls-cert".to_owned(),
                arg("cert.pem"),
                "--tls-key".to_owned(),
                arg("key.pem"),
                "--token-file".to_owned(),
                arg("write"),
                "--read-token-file".to_owned(),
                arg("read"),
            ];
            let replay_args: Vec<&str> = replay_args.iter().map(String::as_str).collect();
            let (mut replay, addr) = start_service("replay", dir.path(), &replay_args)?;
            let channel = stride_service::auth::client_endpoint(&format!("https://{addr}"), Some(&path("cert.pem")))?
                .connect()
                .await?;
            let mut client = stride_proto::pb::replay_service_client::ReplayServiceClient::new(channel.clone());
            let (write, read) = (BearerToken::from_file(&path("write"))?, BearerToken::from_file(&path("read"))?);
            let wrong = BearerToken::new("a-token-nobody-configured").map_err(anyhow::Error::msg)?;
            // The read token does not write; the write token does.
            let err = client.insert(insert(episode(1), Some(&read))).await.unwrap_err();
            assert_eq!(err.code(), Code::Unauthenticated, "{err:?}");
            assert_eq!(client.insert(insert(episode(1), Some(&write))).await?.into_inner().accepted, 1);
            let sample = || pb::SampleRequest { batch_size: 8, ..Default::default() };
            for (token, allowed) in [(None, false), (Some(&wrong), false), (Some(&read), true), (Some(&write), true)] {
                let info = client.info(with_token(pb::InfoRequest {}, token)).await;
                let batch = client.sample(with_token(sample(), token)).await;
                let stream = match client.sample_stream(with_token(sample(), token)).await {
                    Ok(response) => response.into_inner().message().await.map(|m| m.is_some()),
                    Err(status) => Err(status),
                };
                for (rpc, code) in [
                    ("Info", info.err().map(|e| e.code())),
                    ("Sample", batch.err().map(|e| e.code())),
                    ("SampleStream", stream.err().map(|e| e.code())),
                ] {
                    let want = if allowed { None } else { Some(Code::Unauthenticated) };
                    assert_eq!(code, want, "{rpc} with {:?}", token.map(|_| "a token"));
                }
            }
            // Probes need no token.
            let mut health = stride_service::tonic_health::pb::health_client::HealthClient::new(channel);
            let status = health
                .check(stride_service::tonic_health::pb::HealthCheckRequest {
                    service: "stride.v1.ReplayService".into(),
                })
                .await?
                .into_inner();
            assert_eq!(
                status.status,
                stride_service::tonic_health::pb::health_check_response::ServingStatus::Serving as i32
            );
            let info = client.info(with_token(pb::InfoRequest {}, Some(&read))).await?.into_inner();
            let refused = info.rejected.iter().find(|r| r.reason == "token:unauthenticated").map_or(0, |r| r.count);
            assert_eq!(refused, 1 + 2 * 3, "the read-token Insert and six reads without a valid token, counted");
            drop(client);
            replay.stop_cleanly()?;
            Ok(())
        })
        .await?
    })
    .await
}
