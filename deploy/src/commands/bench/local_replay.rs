//! A real replay server (`stride_replay::run`) in this process, on loopback,
//! for the benchmarks that measure it from the outside: what they see is what
//! an actor or learner sees, through the replay's public API only.

use std::net::SocketAddr;

use anyhow::Context;
use stride_proto::pb::{self, replay_service_client::ReplayServiceClient};
use stride_proto::tonic::transport::Channel;
use stride_replay::{ReplayConfig, ReplayReport};

/// A running replay with a client connected to it.
pub struct LocalReplay {
    runtime: tokio::runtime::Runtime,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<stride_replay::Result<ReplayReport>>,
    client: ReplayServiceClient<Channel>,
    addr: SocketAddr,
}

impl LocalReplay {
    /// Starts `config` (its `listen` is ignored: a free loopback port is used)
    /// and waits until it serves.
    pub fn start(config: ReplayConfig) -> anyhow::Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let (ready_tx, ready) = tokio::sync::oneshot::channel::<SocketAddr>();
        let (task, client, addr) = runtime.block_on(async {
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
            let on_ready = move |addr| {
                let _ = ready_tx.send(addr);
            };
            let task = tokio::spawn(stride_replay::run(config, listener, on_ready, async {
                let _ = stopped.await;
            }));
            let addr = ready.await.context("the replay stopped before serving")?;
            let client = ReplayServiceClient::connect(format!("http://{addr}"))
                .await?
                .max_decoding_message_size(stride_proto::MAX_MESSAGE_BYTES);
            anyhow::Ok((task, client, addr))
        })?;
        Ok(Self { runtime, stop: Some(stop), task, client, addr })
    }

    /// The address it serves gRPC on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The replay's `Info`.
    pub fn info(&mut self) -> anyhow::Result<pb::ReplayInfo> {
        let client = &mut self.client;
        Ok(self.runtime.block_on(client.info(pb::InfoRequest {}))?.into_inner())
    }

    /// Runs `f` with a client on the replay's runtime.
    pub fn with_client<T>(
        &mut self,
        f: impl AsyncFnOnce(&mut ReplayServiceClient<Channel>) -> anyhow::Result<T>,
    ) -> anyhow::Result<T> {
        let client = &mut self.client;
        self.runtime.block_on(f(client))
    }

    /// Stops the replay (closing its recording) and returns its report.
    pub fn stop(mut self) -> anyhow::Result<ReplayReport> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        // Close the connection so the graceful stop does not wait on it.
        drop(self.client);
        Ok(self.runtime.block_on(self.task)??)
    }
}
