//! `stride sample`: pull one batch over gRPC, print a per-δt summary, or write
//! the batch as JSON (tensors decoded to nested number arrays).

use std::time::Duration;

use anyhow::Context;
use stride_proto::pb::{self, replay_service_client::ReplayServiceClient};
use stride_proto::tensor;

use crate::cli::SampleArgs;
use crate::output::emit;
use crate::summary;

/// The request the arguments describe.
pub fn request_from_args(args: &SampleArgs) -> pb::SampleRequest {
    let mode = args.mode.wire();
    pb::SampleRequest {
        batch_size: args.batch_size,
        mode: mode as i32,
        horizon_seconds: args.horizon,
        rounding: if args.floor { pb::Rounding::Floor } else { pb::Rounding::Bernoulli } as i32,
        gamma: args.gamma,
        discount_scaling: if args.constant_gamma { pb::DiscountScaling::Constant } else { pb::DiscountScaling::PerDt }
            as i32,
        mix: if args.proportional { pb::Mix::Proportional } else { pb::Mix::EqualPerDt } as i32,
        dt_filter: args.dt_filter.clone(),
        env_id: String::new(),
        fixed_n: args.fixed_n,
        seed: args.seed,
        prefetch: 0,
        reference_dt: 0.0,
        finest_dt: 0.0,
    }
}

fn batch_json(batch: &pb::Batch) -> anyhow::Result<serde_json::Value> {
    let t = |name: &str, t: &Option<pb::Tensor>| -> anyhow::Result<serde_json::Value> {
        let t = t.as_ref().with_context(|| format!("batch has no `{name}`"))?;
        let values = tensor::to_f32(name, t)?;
        let width = t.shape.get(1).copied().unwrap_or(1).max(1) as usize;
        Ok(if t.shape.len() == 2 {
            serde_json::json!(values.chunks(width).map(<[f32]>::to_vec).collect::<Vec<_>>())
        } else {
            serde_json::json!(values)
        })
    };
    Ok(serde_json::json!({
        "obs": t("obs", &batch.obs)?,
        "act": t("act", &batch.act)?,
        "reward": t("reward", &batch.reward)?,
        "discount": t("discount", &batch.discount)?,
        "next_obs": t("next_obs", &batch.next_obs)?,
        "next_act": t("next_act", &batch.next_act)?,
        "next_act_valid": t("next_act_valid", &batch.next_act_valid)?,
        "dt": t("dt", &batch.dt)?,
        "gamma": t("gamma", &batch.gamma)?,
        "n": batch.n,
        "window": batch.window,
        "actor_id": batch.actor_id,
        "episode_id": batch.episode_id,
        "step_index": batch.step_index,
    }))
}

/// Pulls and prints one batch.
pub fn run(args: SampleArgs) -> anyhow::Result<()> {
    let token = stride_service::auth::BearerToken::from_optional_file(args.token_file.as_deref())?;
    let blocking = stride_service::client::Blocking::new()?;
    let batch = blocking.run(async {
        let channel = stride_service::auth::client_endpoint(&args.addr, args.tls_ca.as_deref())?
            .connect()
            .await
            .with_context(|| format!("connecting to {}", args.addr))?;
        let mut client = ReplayServiceClient::new(stride_service::client::authed(channel, token))
            .max_decoding_message_size(stride_proto::MAX_MESSAGE_BYTES);
        let mut request = stride_proto::tonic::Request::new(request_from_args(&args));
        request.set_timeout(Duration::from_secs_f64(args.wait.max(0.001)));
        let batch = client.sample(request).await.context("sample failed")?.into_inner();
        anyhow::Ok(batch)
    })?;
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_vec_pretty(&batch_json(&batch)?)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    emit(&summary::batch_table(&summary::batch_stats(&batch)?))
}
