//! The training loop: n-step batches streamed from the replay, CQL updates on
//! a blocking thread, a new policy version every `publish_every` updates.
//!
//! Batches arrive on `SampleStream` (the replay keeps `prefetch` in flight;
//! with a sharded replay, one stream per shard, merged: `shards`) and
//! are decoded on the async side into a bounded queue, so the update thread
//! waits only when the replay cannot keep up; that wait is measured and
//! reported as the batch-wait fraction of wall time.
//!
//! With `hold_for_evaluators = k` the loop stops at each publication until k
//! evaluators have reported the previous version played (`ReportPlayed`), so
//! evaluators see every version; held time is reported apart and left out of
//! the update rate.
//!
//! # Layout
//! - [`TrainReport`] — what a run did.
//! - [`train`] — connect, discover tables, stream, update, publish.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use stride_proto::metric_lines::{ResumeRecord, TrainRecord, append, finite, unix_time};
use tracing::{info, warn};

use crate::batch_decode::{OwnedBatch, RewardTransform};
use crate::checkpoint;
use crate::config::LearnerConfig;
use crate::cql::{Cql, UpdateMetrics};
use crate::error::{LearnerError, Result};
use crate::metrics::LearnerStats;
use crate::policy_service::{HoldOutcome, PolicyHub};
use crate::shards::{self, FeedContext};
use stride_policy::weights::{DtFeature, PolicyWeights};
/// Updates between two progress log lines.
const LOG_EVERY: u64 = 500;

/// What a training run did.
#[derive(Debug, Clone, Default)]
pub struct TrainReport {
    /// Updates done.
    pub updates: u64,
    /// Policy versions published.
    pub versions: u64,
    /// Fraction of the update thread's wall time spent waiting for a batch.
    pub batch_wait_fraction: f64,
    /// Updates per second over the run, time held for evaluators left out.
    pub updates_per_second: f64,
    /// Seconds held at publications for evaluators (`hold_for_evaluators`).
    pub held_seconds: f64,
    /// Holds that ended at `hold_timeout_seconds` without every report.
    pub hold_timeouts: u64,
    /// Metrics of the last update.
    pub last: UpdateMetrics,
}

/// The mean of `values` over the batch rows of each δt, in order of first appearance.
fn per_dt_means(values: &[f32], dts: &[f32]) -> Vec<(f32, f32)> {
    let mut sums: Vec<(f32, f64, usize)> = Vec::new();
    for (value, &dt) in values.iter().zip(dts) {
        match sums.iter_mut().find(|(d, _, _)| *d == dt) {
            Some(entry) => {
                entry.1 += f64::from(*value);
                entry.2 += 1;
            }
            None => sums.push((dt, f64::from(*value), 1)),
        }
    }
    sums.into_iter().map(|(dt, sum, n)| (dt, (sum / n as f64) as f32)).collect()
}

/// Per-δt diagnostics of one batch: mean Q₁(s, a) (the paper's figure 5),
/// squared TD error of the update just made, and |π(s) − a| (policy units).
/// Behaviour cloning trains no critic: its Q and TD maps stay empty.
struct PerDt {
    mean_q: Vec<(f32, f32)>,
    td_error: Vec<(f32, f32)>,
    policy_gap: Vec<(f32, f32)>,
}

impl PerDt {
    fn of(cql: &Cql, batch: &OwnedBatch) -> Self {
        let view = batch.view();
        let critics = !cql.config.bc_only;
        Self {
            mean_q: if critics { per_dt_means(&cql.q_values(&view), &batch.dt) } else { Vec::new() },
            td_error: per_dt_means(&cql.last_td_errors(), &batch.dt),
            policy_gap: per_dt_means(&cql.policy_gaps(&view), &batch.dt),
        }
    }
}

/// `(δt, value)` pairs as a metric line's map, keyed by the δt's `f32` display.
fn dt_map(values: &[(f32, f32)]) -> std::collections::BTreeMap<String, Option<f32>> {
    values.iter().map(|(dt, v)| (dt.to_string(), finite(*v))).collect()
}

/// Training metrics as JSON lines; a failing file is logged once, not fatal.
struct MetricsSink {
    file: Option<std::fs::File>,
}

impl MetricsSink {
    fn open(path: Option<&std::path::Path>) -> Self {
        let file = path.and_then(|p| {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)
                .inspect_err(|e| warn!(path = %p.display(), error = %e, "training metrics disabled"))
                .ok()
        });
        Self { file }
    }

    /// Marks a restart: lines after this one continue from `step`; lines of
    /// the earlier run with a larger step were trained again.
    fn resume_line(&mut self, step: u64, version: u64, last_version: u64) {
        let Some(file) = &mut self.file else { return };
        let record =
            ResumeRecord { step, policy_version: version, last_version_before: last_version, time: unix_time() };
        if let Err(e) = append(file, &record) {
            warn!(error = %e, "training metrics line not written");
            self.file = None;
        }
    }

    fn train_line(&mut self, step: u64, m: &UpdateMetrics, per_dt: &PerDt, rate: f64, wait: f64, stats: &LearnerStats) {
        let Some(file) = &mut self.file else { return };
        let record = TrainRecord {
            step,
            td_loss: m.td_loss.map(finite),
            cql_loss: m.cql_loss.map(finite),
            policy_loss: finite(m.policy_loss),
            alpha_loss: finite(m.alpha_loss),
            alpha: finite(m.alpha),
            mean_q: finite(m.mean_q),
            mean_q_per_dt: dt_map(&per_dt.mean_q),
            td_error_per_dt: dt_map(&per_dt.td_error),
            policy_gap_per_dt: dt_map(&per_dt.policy_gap),
            mean_log_pi: finite(m.mean_log_pi),
            updates_per_second: rate,
            batch_wait_fraction: wait,
            policy_version: stats.policy_version(),
            rows_by_shard: stats.rows_by_shard(),
        };
        if let Err(e) = append(file, &record) {
            warn!(error = %e, "training metrics line not written");
            self.file = None;
        }
    }
}

/// Trains until `config.updates` or `stop`, publishing into `hub`.
pub async fn train(
    config: &LearnerConfig,
    hub: Arc<PolicyHub>,
    stats: Arc<LearnerStats>,
    stop: Arc<AtomicBool>,
) -> Result<TrainReport> {
    config.validate().map_err(LearnerError::Config)?;
    let mut clients = shards::connect(config, &stop).await?;
    let mut plan = shards::discover(&mut clients, config, &stop).await?;
    if config.dt_conditioning {
        // The network's δt feature is fixed now: tables at other δts are not sampled.
        plan.pin_dts();
    }
    let (obs_dim, act_dim) = (plan.obs_dim, plan.act_dim);
    let feature = config.dt_conditioning.then(|| DtFeature::new(&plan.dts));
    info!(dts = ?plan.dts, obs_dim, act_dim, shards = config.replay.len(), dt_conditioning = config.dt_conditioning,
        mode = %config.sampler.mode, "learner training");
    let cql_config = config.cql_config(obs_dim, act_dim);

    let (tx, rx) = std::sync::mpsc::sync_channel::<Result<OwnedBatch>>(config.sampler.prefetch.max(1) as usize);
    let action_scale = config.action_scale;
    let context = FeedContext {
        action_scale,
        reward_transform: RewardTransform { scale: config.reward_scale, bias: config.reward_bias },
        feature: feature.clone(),
        addresses: config.replay.clone(),
        shard_timeout: Duration::from_secs_f64(config.shard_timeout_seconds),
        stats: Arc::clone(&stats),
        seed: config.seed,
    };
    let feeder = shards::spawn_feed(clients, &plan, context, tx, Arc::clone(&stop)).await?;

    let updates = config.updates;
    let publish_every = config.publish_every;
    let (hold_for, hold_timeout) = (config.hold_for_evaluators, Duration::from_secs_f64(config.hold_timeout_seconds));
    let base = PolicyWeights {
        net: stride_policy::mlp::Mlp { layers: Vec::new() },
        head: stride_policy::tanh_gaussian::TanhGaussianHead::new(act_dim),
        obs_dim,
        dt: feature,
        action_scale,
        version: 0,
        step: 0,
    };
    let checkpoint_dir = config.checkpoint_dir.clone();
    let (checkpoint_every, metrics_every, resume) = (config.checkpoint_every, config.metrics_every, config.resume);
    let mut metrics = MetricsSink::open(config.metrics_path.as_deref());
    let report = tokio::task::spawn_blocking(move || -> Result<TrainReport> {
        let mut cql = Cql::new(cql_config);
        let mut report = TrainReport::default();
        let mut resumed = None;
        if resume && let Some(dir) = &checkpoint_dir {
            resumed = checkpoint::load(&mut cql, dir)?;
        }
        // Every version is checkpointed before it is published, so a resumed
        // learner can always continue the numbering without reusing a number.
        let publish = |cql: &Cql, version: u64| -> Result<()> {
            if let Some(dir) = &checkpoint_dir {
                checkpoint::save(cql, version, cql.step, dir)?;
            }
            let weights =
                PolicyWeights { net: cql.policy.clone(), head: cql.head, version, step: cql.step, ..base.clone() };
            hub.publish(weights)?;
            stats.published(version);
            Ok(())
        };
        // The step at which the latest version was published.
        let mut version_step = cql.step;
        match resumed {
            None => publish(&cql, 0)?,
            Some(r) => {
                info!(step = r.step, version = r.version, rng_restored = r.rng_restored, "resumed from checkpoint");
                report.versions = r.version;
                if r.version_step == Some(r.step) {
                    // The checkpoint is that version: serve it again, same number, same weights.
                    let weights = PolicyWeights {
                        net: cql.policy.clone(),
                        head: cql.head,
                        version: r.version,
                        step: cql.step,
                        ..base.clone()
                    };
                    hub.publish(weights)?;
                    stats.published(r.version);
                } else {
                    // Trained past its last version: these weights are a new one.
                    report.versions += 1;
                    publish(&cql, report.versions)?;
                }
                metrics.resume_line(r.step, report.versions, r.version);
            }
        }
        let start = Instant::now();
        let first_step = cql.step;
        let mut waited = Duration::ZERO;
        let mut held = Duration::ZERO;
        // Wall time training, holds left out.
        let training_time = |held: Duration| start.elapsed().saturating_sub(held).as_secs_f64().max(1e-9);
        while cql.step < updates && !stop.load(Ordering::Relaxed) {
            let wait_start = Instant::now();
            let batch = match rx.recv_timeout(Duration::from_millis(200)) {
                Ok(batch) => batch?,
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                    let wait = wait_start.elapsed();
                    waited += wait;
                    stats.waited(wait);
                    continue;
                }
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                    return Err(LearnerError::Replay("batch feed stopped".into()));
                }
            };
            let wait = wait_start.elapsed();
            waited += wait;
            stats.waited(wait);
            report.last = cql.update(&batch.view());
            report.updates = cql.step;
            let step = cql.step;
            stats.updated(step, (step - first_step) as f64 / training_time(held));
            if step.is_multiple_of(publish_every) || step == updates {
                if hold_for > 0 {
                    let hold_start = Instant::now();
                    let outcome = hub.wait_played(report.versions, hold_for, hold_timeout, &stop);
                    let hold = hold_start.elapsed();
                    held += hold;
                    stats.held(hold, outcome == HoldOutcome::TimedOut);
                    match outcome {
                        HoldOutcome::Played => {}
                        HoldOutcome::TimedOut => {
                            report.hold_timeouts += 1;
                            warn!(
                                version = report.versions,
                                evaluators = hold_for,
                                timeout_seconds = hold_timeout.as_secs_f64(),
                                "evaluators did not report the version played in time; training on without them"
                            );
                        }
                        // The loop ends; the version trained so far is not published.
                        HoldOutcome::Stopped => break,
                    }
                }
                report.versions += 1;
                publish(&cql, report.versions)?;
                version_step = step;
            } else if let Some(dir) = &checkpoint_dir
                && step.is_multiple_of(checkpoint_every)
            {
                checkpoint::save(&cql, report.versions, version_step, dir)?;
            }
            if step.is_multiple_of(metrics_every) || step.is_multiple_of(LOG_EVERY) {
                let elapsed = training_time(held);
                let rate = (step - first_step) as f64 / elapsed;
                let wait_fraction = waited.as_secs_f64() / elapsed;
                let m = &report.last;
                if step.is_multiple_of(metrics_every) {
                    let per_dt = PerDt::of(&cql, &batch);
                    metrics.train_line(step, m, &per_dt, rate, wait_fraction, &stats);
                }
                if step.is_multiple_of(LOG_EVERY) {
                    info!(
                        step,
                        td_loss = m.td_loss[0],
                        cql_loss = m.cql_loss[0],
                        policy_loss = m.policy_loss,
                        alpha = m.alpha,
                        mean_q = m.mean_q,
                        updates_per_second = rate,
                        batch_wait_fraction = wait_fraction,
                        version = report.versions,
                        "training"
                    );
                }
            }
        }
        let elapsed = training_time(held);
        report.updates_per_second = (cql.step - first_step) as f64 / elapsed;
        report.batch_wait_fraction = waited.as_secs_f64() / elapsed;
        report.held_seconds = held.as_secs_f64();
        Ok(report)
    })
    .await;
    // The feed goes with the training, whatever became of it.
    feeder.abort();
    let report = report.map_err(LearnerError::Training)??;
    info!(
        updates = report.updates,
        versions = report.versions,
        updates_per_second = report.updates_per_second,
        batch_wait_fraction = report.batch_wait_fraction,
        held_seconds = report.held_seconds,
        hold_timeouts = report.hold_timeouts,
        "training finished"
    );
    Ok(report)
}
