//! `stride query`: the `Act` RPC from the command line.

use anyhow::Context;
use stride_proto::pb::{ActRequest, policy_service_client::PolicyServiceClient};

use crate::cli::QueryArgs;
use crate::output::emit;

/// Bound on connecting and the `Act` call.
const QUERY_DEADLINE: std::time::Duration = std::time::Duration::from_secs(30);

/// Prints the action(s) and the policy version that answered.
pub fn run(args: QueryArgs) -> anyhow::Result<()> {
    let obs: Vec<f32> = args
        .obs
        .split(',')
        .map(|v| v.trim().parse::<f32>().with_context(|| format!("`{v}` in --obs is not a number")))
        .collect::<anyhow::Result<_>>()?;
    let token = stride_service::auth::BearerToken::from_optional_file(args.token_file.as_deref())?;
    let blocking = stride_service::client::Blocking::new()?;
    let response = blocking.within("Act", QUERY_DEADLINE, async {
        let channel = stride_service::auth::client_endpoint(&args.addr, args.tls_ca.as_deref())?
            .connect()
            .await
            .with_context(|| format!("connecting to {}", args.addr))?;
        let mut client = PolicyServiceClient::new(stride_service::client::authed(channel, token));
        let request = ActRequest { obs, dt: args.dt, deterministic: !args.stochastic, seed: None };
        anyhow::Ok(client.act(request).await.context("act failed")?.into_inner())
    })??;
    let actions: Vec<String> = response.action.iter().map(|a| format!("{a:.6}")).collect();
    emit(&format!("action [{}]  (policy version {})\n", actions.join(", "), response.version))
}
