//! `stride inspect`: [`crate::dataset_report`] of the given files: the tables
//! a replay would serve from them, and the provenance their episodes carry.

use crate::cli::InspectArgs;
use crate::dataset_report::{load, provenance_report, report};
use crate::output::emit;

/// Prints the report.
pub fn run(args: InspectArgs) -> anyhow::Result<()> {
    let (store, stats, rejected, provenance) = load(&args.patterns, args.skip_bad)?;
    emit(&(report(&store, &stats, rejected) + &provenance_report(&provenance, args.records)))
}
