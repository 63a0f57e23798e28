//! `stride replay`: config file plus overrides, then [`stride_replay::run`]
//! until SIGINT/SIGTERM.

use anyhow::Context;
use stride_replay::ReplayConfig;
use stride_replay::config::RecordConfig;
use tracing::info;

use crate::cli::ReplayArgs;
use crate::shutdown;

/// Reads a replay config file (or the defaults) and applies the overrides.
pub fn config_from_args(args: &ReplayArgs) -> anyhow::Result<ReplayConfig> {
    let mut config = match &args.config {
        Some(path) => {
            toml::from_str(&std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?)
                .with_context(|| format!("parsing replay config {}", path.display()))?
        }
        None => ReplayConfig::default(),
    };
    if let Some(listen) = &args.listen {
        config.listen = listen.clone();
    }
    if let Some(listen) = &args.metrics_listen {
        config.serving.metrics_listen = Some(listen.clone());
    }
    if let Some(listen) = &args.health_listen {
        config.serving.health_listen = Some(listen.clone());
    }
    if !args.load.is_empty() {
        config.load = args.load.clone();
    }
    if let Some(dir) = &args.record_dir {
        let record = config.record.get_or_insert_with(RecordConfig::default);
        record.dir = dir.clone();
    }
    if args.resume {
        let Some(record) = config.record.as_mut() else {
            anyhow::bail!("--resume needs a recording to resume: give --record-dir or [record] in the config");
        };
        record.resume = true;
    }
    if let Some(prefix) = &args.service_prefix {
        config.service_prefix = prefix.clone();
    }
    if args.no_shm {
        config.ingest_shm = false;
    }
    if args.skip_bad {
        config.skip_bad_files = true;
    }
    args.security.apply(&mut config.serving);
    if let Some(path) = &args.read_token_file {
        config.read_token_file = Some(path.clone());
    }
    if let Some(min_size) = args.min_size {
        config.min_size = min_size;
    }
    config.validate().map_err(|p| anyhow::anyhow!("invalid replay config: {}", p.join("; ")))?;
    Ok(config)
}

/// Runs the replay until a signal.
pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let config = config_from_args(&args)?;
    let listen = config.listen.clone();
    let report = shutdown::serve(&listen, args.ready_file.clone(), |listener, on_ready, stop| {
        stride_replay::run(config, listener, on_ready, stop)
    })
    .context("replay failed")?;
    info!(
        accepted_chunks = report.info.accepted_chunks,
        transitions = report.info.inserted_transitions,
        segments = report.recorded.segments.len(),
        "replay stopped"
    );
    Ok(())
}
