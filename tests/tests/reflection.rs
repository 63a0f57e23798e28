//! gRPC server reflection on the real `stride replay` and `stride learner`
//! processes: a reflection client (what `grpcurl list` does) sees stride's
//! services and the health service, and can fetch the file that defines the
//! replay's service.

use std::time::Duration;

use anyhow::{Context, ensure};
use stride_tests::{ASYNC_TEST_TIMEOUT, start_service, unique_prefix, within};
use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
use tonic_reflection::pb::v1::{ServerReflectionRequest, ServerReflectionResponse};

/// One reflection request and its answer.
async fn ask(addr: &str, request: MessageRequest) -> anyhow::Result<MessageResponse> {
    let channel = tonic::transport::Channel::from_shared(format!("http://{addr}"))?.connect().await?;
    let mut client = ServerReflectionClient::new(channel);
    let request = ServerReflectionRequest { host: String::new(), message_request: Some(request) };
    let mut answers = client.server_reflection_info(tokio_stream::iter([request])).await?.into_inner();
    let answer: ServerReflectionResponse = answers.message().await?.context("no reflection answer")?;
    answer.message_response.context("empty reflection answer")
}

async fn services(addr: &str) -> anyhow::Result<Vec<String>> {
    match ask(addr, MessageRequest::ListServices(String::new())).await? {
        MessageResponse::ListServicesResponse(list) => Ok(list.service.into_iter().map(|s| s.name).collect()),
        other => anyhow::bail!("unexpected answer {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_and_learner_answer_grpc_reflection() {
    within(ASYNC_TEST_TIMEOUT, async {
        let dir = tempfile::tempdir()?;
        let prefix = unique_prefix("reflection");
        let (mut replay, replay_addr) =
            start_service("replay", dir.path(), &["replay", "--service-prefix", &prefix, "--min-size", "1"])?;
        let listed = services(&replay_addr).await?;
        ensure!(
            !listed.iter().any(|s| s == "stride.v1.PolicyService"),
            "the replay lists only what it serves: {listed:?}"
        );
        for name in ["stride.v1.ReplayService", "grpc.health.v1.Health"] {
            ensure!(listed.iter().any(|s| s == name), "replay lists {name}: {listed:?}");
        }
        let file = ask(&replay_addr, MessageRequest::FileContainingSymbol("stride.v1.ReplayService".into())).await?;
        let MessageResponse::FileDescriptorResponse(files) = file else { anyhow::bail!("no file for the symbol") };
        ensure!(!files.file_descriptor_proto.is_empty(), "the replay's service file is served");

        let config = dir.path().join("learner.toml");
        std::fs::write(
            &config,
            format!(
                "replay = \"http://{replay_addr}\"\nlisten = \"127.0.0.1:0\"\nhidden = [8, 8]\nbatch_size = 16\n\
                 updates = 1000000\n[sampler]\nmode = \"adaptive\"\n"
            ),
        )?;
        let (mut learner, learner_addr) =
            start_service("learner", dir.path(), &["learner", "--config", config.to_str().context("utf-8")?])?;
        let listed = services(&learner_addr).await?;
        ensure!(listed.iter().any(|s| s == "stride.v1.PolicyService"), "learner lists PolicyService: {listed:?}");
        ensure!(
            !listed.iter().any(|s| s == "stride.v1.ReplayService"),
            "the learner lists only what it serves: {listed:?}"
        );
        learner.terminate(Duration::from_secs(20))?;
        replay.terminate(Duration::from_secs(20))?;
        Ok(())
    })
    .await
    .unwrap();
}
