//! `stride plot <dir>`: every figure of a run or experiment from its JSONL metrics.

use crate::cli::PlotArgs;
use crate::output::emit;

/// Writes the figures and lists them.
pub fn run(args: PlotArgs) -> anyhow::Result<()> {
    let written = stride_analysis::plot_dir(&args.dir, args.out.as_deref())?;
    let mut out = String::new();
    for path in &written {
        out.push_str(&format!("{}\n", path.display()));
    }
    if written.is_empty() {
        anyhow::bail!(
            "no figures: {} has no learner-metrics.jsonl, eval-*.jsonl or runs/*/unit.json",
            args.dir.display()
        );
    }
    emit(&out)
}
