//! Runs the units of an experiment on `slots` worker threads, each driving
//! one learner (pinned to one core's worth of work: its critics run on one
//! thread) with its evaluators, so the cores stay busy without being
//! oversubscribed. Finished units (their `unit.json` says complete) are
//! skipped; one progress bar covers the updates of the whole grid. The first
//! unit that fails, or the shared replay dying, stops the whole grid within
//! a poll, so a broken run is reported in seconds, not at its end.
//!
//! # Layout
//! - [`Outcome`] — what happened to each unit.
//! - [`run_grid`] — the worker threads and the progress bar.

use std::collections::VecDeque;
use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use parking_lot::Mutex;
use tracing::{error, info};

use crate::experiment::grid::{Unit, UnitFile, UnitRecord};
use crate::experiment::unit_run::{UnitContext, run_unit};

/// How often the bar refreshes.
const POLL: Duration = Duration::from_millis(500);
/// How often progress is logged when stderr is not a terminal.
const LOG_EVERY: Duration = Duration::from_secs(30);

/// What happened to each unit of the grid.
#[derive(Debug, Default)]
pub struct Outcome {
    /// Units finished by an earlier invocation.
    pub skipped: Vec<String>,
    /// Units finished now.
    pub trained: Vec<String>,
    /// Units that failed, with the reason.
    pub failed: Vec<(String, String)>,
    /// Why the whole grid stopped early (a shared service or a unit's
    /// process died), if it did.
    pub aborted: Option<String>,
}

/// Trains every unfinished unit of `units`. `watch` is called on every poll
/// and checks what the units share (the replay). Its first error, or the
/// first unit that fails, stops every unit (through `ctx.stop`) and is kept
/// as [`Outcome::aborted`].
pub fn run_grid(ctx: &UnitContext<'_>, units: &[Unit], watch: &mut dyn FnMut() -> anyhow::Result<()>) -> Outcome {
    let mut outcome = Outcome::default();
    let mut todo = VecDeque::new();
    for unit in units {
        if UnitRecord::read(&unit.dir(ctx.dir)).is_some_and(|r| r.complete) {
            outcome.skipped.push(unit.name());
        } else {
            todo.push_back(unit.clone());
        }
    }
    let updates = ctx.spec.updates;
    let total = todo.len() as u64 * updates;
    info!(units = units.len(), to_train = todo.len(), already_done = outcome.skipped.len(), slots = ctx.slots, "grid");
    let queue = Mutex::new(todo);
    let finished_updates = AtomicU64::new(0);
    let current: Vec<AtomicU64> = (0..ctx.slots).map(|_| AtomicU64::new(0)).collect();
    let results: Mutex<Vec<(String, anyhow::Result<UnitRecord>)>> = Mutex::new(Vec::new());
    let abort: Mutex<Option<String>> = Mutex::new(None);

    let bar = if std::io::stderr().is_terminal() { ProgressBar::new(total) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("experiment [{bar:40}] {percent:>3}%  {msg}  eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    std::thread::scope(|scope| {
        let workers: Vec<_> = current
            .iter()
            .map(|slot| {
                let (queue, results, finished_updates, abort) = (&queue, &results, &finished_updates, &abort);
                scope.spawn(move || {
                    loop {
                        if ctx.stop.load(Ordering::Relaxed) {
                            break;
                        }
                        let Some(unit) = queue.lock().pop_front() else { break };
                        slot.store(0, Ordering::Relaxed);
                        info!(unit = %unit.name(), "unit starting");
                        let result = run_unit(ctx, &unit, slot);
                        if let Err(e) = &result
                            && !ctx.stop.load(Ordering::Relaxed)
                        {
                            // A unit whose process died stops the grid at once (a
                            // rerun resumes it) rather than hours later at the end.
                            error!(unit = %unit.name(), error = format!("{e:#}"), "unit failed; stopping the experiment");
                            abort.lock().get_or_insert_with(|| format!("{}: {e:#}", unit.name()));
                            ctx.stop.store(true, Ordering::Relaxed);
                        }
                        slot.store(0, Ordering::Relaxed);
                        finished_updates.fetch_add(updates, Ordering::Relaxed);
                        results.lock().push((unit.name(), result));
                    }
                })
            })
            .collect();
        let mut last_log = Instant::now();
        while workers.iter().any(|w| !w.is_finished()) {
            if abort.lock().is_none()
                && let Err(e) = watch()
            {
                error!(error = format!("{e:#}"), "stopping the experiment");
                *abort.lock() = Some(format!("{e:#}"));
                ctx.stop.store(true, Ordering::Relaxed);
            }
            let done = finished_updates.load(Ordering::Relaxed);
            let running: u64 = current.iter().map(|c| c.load(Ordering::Relaxed)).sum();
            let units_done = results.lock().len();
            bar.set_position((done + running).min(total));
            bar.set_message(format!("{units_done}/{} units", total / updates.max(1)));
            if bar.is_hidden() && last_log.elapsed() >= LOG_EVERY {
                last_log = Instant::now();
                info!(updates = done + running, of = total, units_done, "experiment progress");
            }
            std::thread::sleep(POLL);
        }
    });
    bar.finish_and_clear();
    outcome.aborted = abort.into_inner();
    for (name, result) in results.into_inner() {
        match result {
            Ok(_) => outcome.trained.push(name),
            Err(e) => outcome.failed.push((name, format!("{e:#}"))),
        }
    }
    outcome
}
