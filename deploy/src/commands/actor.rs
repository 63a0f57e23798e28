//! `stride actor`: config file plus overrides, then [`stride_actor::run`] until
//! its episode budget or SIGINT/SIGTERM.

use anyhow::Context;
use stride_actor::{ActorConfig, PolicyKind, StopReason};

use crate::cli::{ActorArgs, PolicyArg};
use crate::shutdown;

/// Reads an actor config file (or defaults) and applies the overrides.
pub fn config_from_args(args: &ActorArgs) -> anyhow::Result<ActorConfig> {
    let mut config = match &args.config {
        Some(path) => {
            toml::from_str(&std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?)
                .with_context(|| format!("parsing actor config {}", path.display()))?
        }
        None => ActorConfig::new(args.actor_id.unwrap_or(0), args.seed.unwrap_or(0)),
    };
    if let Some(id) = args.actor_id {
        config.actor_id = id;
    }
    if let Some(seed) = args.seed {
        config.seed = seed;
    }
    if let Some(dt) = args.dt {
        config.env.dt = dt;
    }
    if let Some(episodes) = args.episodes {
        config.episodes = Some(episodes);
    }
    if let Some(policy) = args.policy {
        config.policy.kind = match policy {
            PolicyArg::Scripted => PolicyKind::Scripted,
            PolicyArg::Random => PolicyKind::Random,
        };
    }
    if let Some(replay) = &args.replay {
        config.replay = Some(replay.clone());
    }
    if let Some(path) = &args.token_file {
        config.token_file = Some(path.clone());
    }
    if let Some(path) = &args.tls_ca {
        config.tls_ca = Some(path.clone());
    }
    if let Some(prefix) = &args.service_prefix {
        config.service_prefix = prefix.clone();
    }
    if let Some(learner) = &args.learner {
        config.policy.kind = PolicyKind::Learned;
        config.policy.learner = Some(learner.clone());
    }
    if let Some(path) = &args.weights {
        config.policy.kind = PolicyKind::Learned;
        config.policy.weights = Some(path.clone());
    }
    if args.deterministic {
        config.policy.deterministic = true;
    }
    if args.no_publish {
        config.publish = false;
    }
    if let Some(path) = &args.metrics {
        config.metrics_path = Some(path.clone());
    }
    config.validate().context("invalid actor config")?;
    Ok(config)
}

/// Runs the actor.
pub fn run(args: ActorArgs) -> anyhow::Result<()> {
    let config = config_from_args(&args)?;
    let flag = shutdown::signal_flag()?;
    let report = stride_actor::run(&config, &flag).context("actor failed")?;
    // Unconfirmed chunks may be lost; a launcher must see that. After a signal the
    // replay may be stopping too, so there it is only logged (by the actor).
    if !report.confirmed && report.stop == StopReason::Budget {
        let unconfirmed = report.unconfirmed_chunks;
        anyhow::bail!(
            "the replay did not confirm {unconfirmed} chunk(s) of actor {}; they may be lost",
            report.actor_id
        );
    }
    Ok(())
}
