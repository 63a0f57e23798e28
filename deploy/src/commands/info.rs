//! `stride info`: the `Info` RPC of a running replay, or of every shard of a
//! sharded replay, as a table per shard. Shards are asked at once; one that
//! does not answer within [`SHARD_ANSWER`] is reported as lost (and the
//! command fails after printing the others), never waited on.
//!
//! # Layout
//! - `shard_info` — one shard's `Info`, bounded in time.
//! - [`run`] — ask every shard, print, fail if one was lost.

use std::time::Duration;

use anyhow::Context;
use stride_proto::pb::{self, replay_service_client::ReplayServiceClient};

use crate::cli::InfoArgs;
use crate::output::emit;
use crate::summary;

/// How long one shard may take to answer.
const SHARD_ANSWER: Duration = Duration::from_secs(5);

async fn shard_info(
    addr: &str,
    tls_ca: Option<&std::path::Path>,
    token: Option<stride_service::auth::BearerToken>,
) -> anyhow::Result<pb::ReplayInfo> {
    let endpoint = stride_service::auth::client_endpoint(addr, tls_ca)?.connect_timeout(SHARD_ANSWER);
    let channel = endpoint.connect().await.with_context(|| format!("connecting to {addr}"))?;
    let mut client = ReplayServiceClient::new(stride_service::client::authed(channel, token));
    let info = tokio::time::timeout(SHARD_ANSWER, client.info(pb::InfoRequest {}))
        .await
        .with_context(|| format!("{addr} did not answer within {SHARD_ANSWER:?}"))?
        .with_context(|| format!("info from {addr} failed"))?;
    Ok(info.into_inner())
}

/// Prints each replay's tables, actors and counters.
pub fn run(args: InfoArgs) -> anyhow::Result<()> {
    let token = stride_service::auth::BearerToken::from_optional_file(args.token_file.as_deref())?;
    let blocking = stride_service::client::Blocking::new()?;
    let answers = blocking.run(async {
        let asks: Vec<_> = args
            .addr
            .iter()
            .map(|addr| {
                let (addr, ca, token) = (addr.clone(), args.tls_ca.clone(), token.clone());
                tokio::spawn(async move { shard_info(&addr, ca.as_deref(), token).await })
            })
            .collect();
        let mut answers = Vec::with_capacity(asks.len());
        for ask in asks {
            answers.push(ask.await.unwrap_or_else(|e| Err(anyhow::anyhow!("asking failed: {e}"))));
        }
        answers
    });
    if answers.len() == 1 {
        let info = answers.into_iter().next().context("no answer")??;
        return emit(&summary::replay_table(&info));
    }
    let mut out = String::new();
    let mut lost = Vec::new();
    for (i, (addr, answer)) in args.addr.iter().zip(&answers).enumerate() {
        match answer {
            Ok(info) => out.push_str(&format!("shard {i}: {addr}\n{}\n", summary::replay_table(info))),
            Err(e) => {
                out.push_str(&format!("shard {i}: {addr}: LOST: {e:#}\n\n"));
                lost.push(i);
            }
        }
    }
    let all = stride_proto::replay_info::merge_shards(answers.iter().filter_map(|a| a.as_ref().ok()));
    let (transitions, chunks) = (all.tables.iter().map(|t| t.transitions).sum::<u64>(), all.accepted_chunks);
    out.push_str(&format!(
        "{} shards, {} answering: {transitions} transitions, {chunks} chunks accepted in all\n",
        args.addr.len(),
        args.addr.len() - lost.len()
    ));
    emit(&out)?;
    anyhow::ensure!(lost.is_empty(), "shard(s) {lost:?} did not answer");
    Ok(())
}
