//! Trains one unit: a learner process pulling batches from the experiment's
//! replay, one evaluator actor process per evaluated δt following its
//! versions, then Q over the state grid from the final checkpoint and
//! `unit.json`.
//!
//! A unit that does not finish (error, Ctrl-C) leaves `complete: false`, and
//! the next `stride experiment` trains it again from scratch.
//!
//! # Layout
//! - [`UnitContext`] — what every unit shares (replay, spec, binary, stop flag).
//! - [`run_unit`] — one unit, start to `unit.json`.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use tracing::info;

use crate::companion_ids::Companion;
use crate::experiment::grid::{Unit, UnitFile, UnitRecord};
use crate::experiment::spec::{ExperimentSpec, Method};
use crate::launch::{self, EvaluationPlan, Launch};
use crate::q_grid;
use crate::supervisor::Supervisor;

/// How often a unit looks for its final checkpoint.
const POLL: Duration = Duration::from_millis(250);

/// What every unit of one experiment shares.
#[derive(Debug)]
pub struct UnitContext<'a> {
    /// The spec.
    pub spec: &'a ExperimentSpec,
    /// The experiment directory.
    pub dir: &'a Path,
    /// The replay serving the dataset, `http://host:port`.
    pub replay_url: String,
    /// The stride binary (children run its subcommands).
    pub exe: PathBuf,
    /// Set on Ctrl-C / SIGTERM.
    pub stop: &'a AtomicBool,
    /// Learners training at once (each gets its own core when > 1).
    pub slots: usize,
}

/// The learner config of `unit`.
pub fn learner_config(ctx: &UnitContext<'_>, unit: &Unit, dir: &Path) -> stride_learner::LearnerConfig {
    let spec = ctx.spec;
    let mut learner = spec.learner.clone();
    learner.replay = vec![ctx.replay_url.clone()];
    learner.listen = "127.0.0.1:0".into();
    learner.sampler.mode = unit.method.sample_mode();
    learner.sampler.dt_filter = unit.dt_filter.into_iter().collect();
    // One δt alone needs no δt feature (it would be constant).
    learner.dt_conditioning = spec.learner.dt_conditioning && unit.method != Method::Individual;
    if unit.method == Method::Bc {
        learner.objective = stride_learner::config::Objective::Bc;
        learner.bc_warmup_updates = 0;
        learner.policy_mse_weight = 0.0;
    }
    learner.seed = unit.seed;
    learner.updates = spec.updates;
    learner.publish_every = spec.eval_every;
    // Every evaluator plays every version: behaviour cloning trains a version
    // in seconds, faster than its evaluators play it.
    learner.hold_for_evaluators = u32::try_from(unit.eval_dts.len()).unwrap_or(u32::MAX);
    learner.checkpoint_dir = Some(dir.join("checkpoints"));
    learner.checkpoint_every = spec.updates;
    learner.resume = false;
    learner.metrics_path = Some(dir.join("learner-metrics.jsonl"));
    // Several learners at once: one core each, no oversubscription.
    learner.parallel_critics = ctx.slots == 1;
    learner
}

/// Trains `unit` and writes its `unit.json`; `progress` follows its update step.
pub fn run_unit(ctx: &UnitContext<'_>, unit: &Unit, progress: &AtomicU64) -> anyhow::Result<UnitRecord> {
    let spec = ctx.spec;
    let dir = unit.dir(ctx.dir);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("clearing the unfinished run {}", dir.display()))?;
    }
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let episode_seconds = spec.episode_seconds();
    let mut record = UnitRecord {
        method: unit.method.name().into(),
        seed: unit.seed,
        dt_filter: unit.dt_filter,
        eval_dts: unit.eval_dts.clone(),
        updates: spec.updates,
        eval_every: spec.eval_every,
        episode_seconds,
        complete: false,
        seconds: 0.0,
        score: Some(spec.score()),
    };
    record.write(&dir)?;
    let started = Instant::now();

    let learner = learner_config(ctx, unit, &dir);
    let mut plan = EvaluationPlan {
        learner: learner.clone(),
        evaluators: Vec::new(),
        companions: Vec::new(),
        final_episodes: spec.eval_episodes,
    };
    for (i, &dt) in unit.eval_dts.iter().enumerate() {
        let Some(actor) = spec.actor_at(dt) else {
            bail!("no dataset actor at δt {dt} to evaluate with");
        };
        let metrics = dir.join(format!("eval-{dt}.jsonl"));
        let id = Companion::Evaluator.actor_id(i).context("more evaluation δts than evaluator ids")?;
        plan.evaluators.push((format!("eval-{dt}"), launch::evaluator(actor, id, spec.eval_episodes, &metrics)));
    }
    let launch = Launch { exe: &ctx.exe, dir: &dir, logs: &logs, stop: ctx.stop };
    let mut sup = Supervisor::default();
    launch
        .train_with_evaluators(&mut sup, &plan, &[], &mut |latest| progress.store(latest.step, Ordering::Relaxed))
        .with_context(|| unit.name())?;

    let train_dts: Vec<f64> = unit.dt_filter.map_or_else(|| spec.dts(), |dt| vec![dt]);
    if spec.is_pendulum() {
        write_pendulum_q_grid(spec, unit, &learner, &dir, &train_dts)?;
    }
    record.complete = true;
    record.seconds = started.elapsed().as_secs_f64();
    record.write(&dir)?;
    info!(unit = %unit.name(), seconds = record.seconds, "unit finished");
    Ok(record)
}

/// Q over the pendulum's (θ, θ̇) grid from the final checkpoint (figure 9).
fn write_pendulum_q_grid(
    spec: &ExperimentSpec,
    unit: &Unit,
    learner: &stride_learner::LearnerConfig,
    dir: &Path,
    train_dts: &[f64],
) -> anyhow::Result<()> {
    // The final checkpoint follows the final version by a few milliseconds.
    let deadline = Instant::now() + Duration::from_secs(10);
    let grids = loop {
        let grids = q_grid::pendulum_q_grid(learner, &dir.join("checkpoints"), train_dts, &unit.eval_dts)
            .with_context(|| format!("Q over the state grid of {}", unit.name()));
        match grids {
            Ok(g) if g.first().is_some_and(|g| g.step == spec.updates) => break g,
            Ok(_) | Err(_) if Instant::now() < deadline => std::thread::sleep(POLL),
            Ok(_) => bail!("the last checkpoint of {} is not at step {}", unit.name(), spec.updates),
            Err(e) => return Err(e),
        }
    };
    q_grid::write_q_grid(&dir.join("q-grid.jsonl"), &grids)?;
    Ok(())
}
