//! `stride experiment [spec]`: loads the spec, applies the options, runs it.

use crate::cli::ExperimentArgs;
use crate::experiment::{self, ExperimentSpec};
use crate::output::emit;

/// Runs or resumes the experiment.
pub fn run(args: ExperimentArgs) -> anyhow::Result<()> {
    let mut spec = ExperimentSpec::load_with(&args.spec, &args.sets)?;
    if let Some(dir) = args.dir {
        spec.dir = dir;
    }
    if let Some(slots) = args.slots {
        spec.slots = slots;
    }
    if args.print_spec {
        return emit(&toml::to_string_pretty(&spec)?);
    }
    experiment::run(&spec)
}
