//! `stride learner`: config file plus overrides, then [`stride_learner::run`]
//! until SIGINT/SIGTERM.

use anyhow::Context;
use stride_learner::LearnerConfig;
use tracing::info;

use crate::cli::LearnerArgs;
use crate::shutdown;

/// Reads a learner config (or defaults) and applies the overrides.
pub fn config_from_args(args: &LearnerArgs) -> anyhow::Result<LearnerConfig> {
    let text = match &args.config {
        Some(path) => std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?,
        None => String::new(),
    };
    let what = args
        .config
        .as_ref()
        .map_or_else(|| "the learner config".to_owned(), |p| format!("learner config {}", p.display()));
    let mut config: LearnerConfig = crate::overrides::parse_with(&text, &args.sets, &what)?;
    if !args.replay.is_empty() {
        config.replay = args.replay.clone();
    }
    if let Some(listen) = &args.metrics_listen {
        config.serving.metrics_listen = Some(listen.clone());
    }
    if let Some(listen) = &args.health_listen {
        config.serving.health_listen = Some(listen.clone());
    }
    if let Some(listen) = &args.listen {
        config.listen = listen.clone();
    }
    if let Some(updates) = args.updates {
        config.updates = updates;
    }
    if let Some(dir) = &args.checkpoint_dir {
        config.checkpoint_dir = Some(dir.clone());
    }
    if args.resume {
        config.resume = true;
    }
    args.security.apply(&mut config.serving);
    if let Some(path) = &args.replay_token_file {
        config.replay_token_file = Some(path.clone());
    }
    if let Some(path) = &args.metrics {
        config.metrics_path = Some(path.clone());
    }
    config.validate().map_err(|p| anyhow::anyhow!("invalid learner config: {}", p.join("; ")))?;
    Ok(config)
}

/// Runs the learner until a signal.
pub fn run(args: LearnerArgs) -> anyhow::Result<()> {
    let config = config_from_args(&args)?;
    let listen = config.listen.clone();
    let report = shutdown::serve(&listen, args.ready_file.clone(), |listener, on_ready, stop| {
        stride_learner::run(config, listener, on_ready, stop)
    })
    .context("learner failed")?;
    info!(updates = report.updates, versions = report.versions, "learner stopped");
    Ok(())
}
