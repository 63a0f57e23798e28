//! `stride experiment`: the paper's comparison through the real services.
//!
//! 1. The behaviour dataset is recorded once to MCAP by a replay and one actor
//!    per δt ([`dataset`]), with reference returns of the noise-free scripted
//!    and the random policy.
//! 2. One replay process serves that dataset (`--load`) to every learner.
//! 3. The [`scheduler`] trains the [`grid`]: every method × seed (individual
//!    training: × δt), each a learner process pulling batches over gRPC and
//!    evaluator actor processes following its pushed versions ([`unit_run`]).
//! 4. `stride-analysis` turns the JSONL metrics into `results.md`,
//!    `results.json` and `figures/`.
//!
//! Every step is resumable: rerunning the same command skips the dataset,
//! the reference returns and every finished unit.
//!
//! # Layout
//! - [`spec`] — the experiment TOML and the built-in specs.
//! - [`grid`] — units and `unit.json`.
//! - [`dataset`] — the dataset and reference returns.
//! - [`unit_run`] — one learner with its evaluators.
//! - [`crate::q_grid`] — Q over the pendulum's state space from a checkpoint.
//! - [`scheduler`] — worker threads over the grid, progress bar.

pub mod dataset;
pub mod grid;
pub mod scheduler;
pub mod spec;
pub mod unit_run;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use tracing::info;

use crate::launch::{Launch, write_toml};
use crate::output::emit;
use crate::shutdown;
use crate::supervisor::{GRACE, Supervisor};

pub use spec::ExperimentSpec;

/// Runs (or resumes) `spec` in `spec.dir` with `slots` learners at once.
pub fn run(spec: &ExperimentSpec) -> anyhow::Result<()> {
    let mut resolved = spec.clone();
    resolved.resolve_python_dts()?;
    let spec = &resolved;
    let dir = spec.dir.clone();
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    write_toml(&dir.join("experiment.toml"), spec)?;
    let started = Instant::now();
    let stop = shutdown::signal_flag()?;
    let glob = dataset::ensure_dataset(spec, &dir)?;
    dataset::ensure_reference(spec, &dir, &glob, &stop)?;

    // One replay serves the fixed dataset to every learner.
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs)?;
    let mut replay = spec.replay.clone();
    replay.load = vec![glob];
    replay.record = None;
    replay.service_prefix = format!("stride/experiment-{}", std::process::id());
    let exe: PathBuf = std::env::current_exe().context("locating the stride binary")?;
    let mut sup = Supervisor::default();
    let launch = Launch { exe: &exe, dir: &dir, logs: &logs, stop: &stop };
    let (replay_idx, addr) = launch.start_server(&mut sup, "replay", &replay)?;
    info!(%addr, "replay serving the dataset");

    let ctx = unit_run::UnitContext {
        spec,
        dir: &dir,
        replay_url: format!("http://{addr}"),
        exe: exe.clone(),
        stop: &stop,
        slots: spec.slots(),
    };
    let units = grid::units(spec);
    let outcome = scheduler::run_grid(&ctx, &units, &mut || sup.check(&[replay_idx], &[]));
    sup.stop_all(&[replay_idx], GRACE);
    if let Some(reason) = &outcome.aborted {
        bail!("experiment stopped: {reason}; rerun the same command to continue (finished units are kept)");
    }
    for (name, reason) in &outcome.failed {
        emit(&format!("failed: {name}: {reason}\n"))?;
    }
    if stop.load(std::sync::atomic::Ordering::Relaxed) {
        bail!("interrupted; rerun the same command to continue (finished units are kept)");
    }
    let report = stride_analysis::write_experiment_report(&dir).context("writing the results")?;
    emit(&format!("{}\n", report.markdown))?;
    emit(&format!(
        "{} units trained now, {} reused, {} failed; results: {}/results.md, figures: {}/figures ({:.0} s)\n",
        outcome.trained.len(),
        outcome.skipped.len(),
        outcome.failed.len(),
        dir.display(),
        dir.display(),
        started.elapsed().as_secs_f64()
    ))?;
    if !outcome.failed.is_empty() {
        bail!("{} unit(s) failed; rerun to retry them", outcome.failed.len());
    }
    Ok(())
}
