//! `stride run`: the config (file or embedded default) with the command line's
//! overrides, then [`crate::run_loop::execute`].

use crate::cli::RunArgs;
use crate::output::emit;
use crate::run_config::RunConfig;

/// `stride run`: the config (file or embedded default) with the options applied.
pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let mut config = RunConfig::load_with(args.config.as_deref(), &args.sets)?;
    if let Some(dir) = &args.run_dir {
        config.run_dir = dir.clone();
    }
    if !args.dataset.is_empty() {
        config.dataset = args.dataset.clone();
    }
    if args.online {
        config.online = true;
    }
    config.validate()?;
    if args.print_config {
        return emit(&toml::to_string_pretty(&config)?);
    }
    crate::run_loop::execute(config)
}
