//! `stride inspect`: [`crate::dataset_report`] of the given files.

use crate::cli::InspectArgs;
use crate::dataset_report::{load, report};
use crate::output::emit;

/// Prints the report.
pub fn run(args: InspectArgs) -> anyhow::Result<()> {
    let (store, stats, rejected) = load(&args.patterns, args.skip_bad)?;
    emit(&report(&store, &stats, rejected))
}
