//! `stride info`: the `Info` RPC of a running replay as a table.

use anyhow::Context;
use stride_proto::pb::{self, replay_service_client::ReplayServiceClient};

use crate::cli::InfoArgs;
use crate::output::emit;
use crate::summary;

/// Prints the replay's tables, actors and counters.
pub fn run(args: InfoArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let info = runtime.block_on(async {
        let mut client = ReplayServiceClient::connect(args.addr.clone())
            .await
            .with_context(|| format!("connecting to {}", args.addr))?;
        anyhow::Ok(client.info(pb::InfoRequest {}).await.context("info failed")?.into_inner())
    })?;
    emit(&summary::replay_table(&info))
}
