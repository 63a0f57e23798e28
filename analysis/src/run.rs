//! The metrics of one run directory, grouped for analysis: training lines, evaluation
//! points per δt, and Q-grids per δt.
//!
//! An evaluation point is the set of episodes played by one policy version; its x position
//! is the update step of that policy (`policy_step`, else `policy_version × eval_every`,
//! else the version itself, flagged so axes can say so).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tracing::warn;

use crate::dt::Dt;
use crate::error::{AnalysisError, Result};
use crate::jsonl::read_kind;
use stride_records::experiment_records::TaskScore;
use stride_records::metric_lines::{EpisodeRecord, QGridRecord, TrainRecord};

/// Name of the learner's metrics file in a run directory.
pub const LEARNER_METRICS: &str = "learner-metrics.jsonl";
/// Name of the optional Q-grid file in a run directory.
pub const Q_GRID: &str = "q-grid.jsonl";

/// One evaluation of one policy version at one δt.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalPoint {
    /// Update step of the evaluated policy (or its version; see [`RunData::step_is_version`]).
    pub step: u64,
    /// Undiscounted returns of its episodes, in file order.
    pub returns: Vec<f64>,
    /// Longest episode seen, in seconds (`steps × δt`); `None` if no line had `steps`.
    pub episode_seconds: Option<f64>,
    /// Each episode's max success (tasks with a success signal: Meta-World,
    /// FrankaKitchen), parallel to `returns`; `None` where a line had none.
    pub max_success: Vec<Option<f64>>,
}

impl EvalPoint {
    /// Whether every episode has a success signal: the task is scored by it.
    pub fn has_success(&self) -> bool {
        !self.max_success.is_empty() && self.max_success.iter().all(Option::is_some)
    }

    /// The per-episode scores by `score` (see [`TaskScore`]); `None` where they
    /// cannot be had: no success signal for max success, an unknown episode length
    /// (`seconds`) for the normalized return.
    pub fn scores(&self, score: TaskScore, seconds: Option<f64>) -> Option<Vec<f64>> {
        match score {
            TaskScore::MaxSuccess => {
                self.has_success().then(|| self.max_success.iter().map(|s| 100.0 * s.unwrap_or(0.0)).collect())
            }
            TaskScore::NormalizedReturn => {
                let seconds = seconds?;
                Some(self.returns.iter().map(|r| crate::normalize::normalized_return(*r, seconds)).collect())
            }
            TaskScore::SubTasks(n) => {
                Some(self.returns.iter().map(|r| crate::normalize::sub_tasks_score(*r, n)).collect())
            }
        }
    }
}

/// Q(s, π(s)) over the (θ, θ̇) grid at one δt.
#[derive(Debug, Clone, PartialEq)]
pub struct QGrid {
    /// Update step the grid was taken at, if written.
    pub step: Option<u64>,
    /// Angle of each column.
    pub theta: Vec<f64>,
    /// Angular velocity of each row.
    pub theta_dot: Vec<f64>,
    /// `q[row][column]`; NaN where the writer had no finite value.
    pub q: Vec<Vec<f64>>,
}

/// `(update step, value)` per δt, in step order: one series of the learner's train lines.
pub type TrainSeries = BTreeMap<Dt, Vec<(u64, f64)>>;

/// One [`TrainSeries`] of a run (mean Q, TD error, policy gap).
pub type PickSeries = fn(&RunData) -> &TrainSeries;

/// Everything read from one run directory.
#[derive(Debug, Clone, Default)]
pub struct RunData {
    /// The directory read.
    pub dir: PathBuf,
    /// `(update step, mean Q)` per δt from the learner's train lines, in step order.
    pub mean_q: TrainSeries,
    /// `(update step, mean squared TD error)` per δt, in step order.
    pub td_error: TrainSeries,
    /// `(update step, mean |π(s) − a|)` per δt (policy units), in step order.
    pub policy_gap: TrainSeries,
    /// Evaluation points per δt, in step order.
    pub evals: BTreeMap<Dt, Vec<EvalPoint>>,
    /// The last Q-grid written per δt.
    pub q_grids: BTreeMap<Dt, QGrid>,
    /// True when some evaluation point's step had to be taken from its policy version.
    pub step_is_version: bool,
    /// Lines skipped as malformed across all files.
    pub malformed_lines: usize,
}

impl RunData {
    /// True when the directory has anything to analyse.
    pub fn is_empty(&self) -> bool {
        self.mean_q.is_empty() && self.evals.is_empty() && self.q_grids.is_empty()
    }

    /// How this run's episodes are scored when nothing says: by max success where
    /// every evaluation point has a success signal, else by normalized return.
    /// One rule for the whole run, so every point of a plot is scored alike and
    /// its axis label is true of all of them.
    pub fn inferred_score(&self) -> TaskScore {
        inferred_score(self.evals.values().flatten())
    }

    /// The evaluation point with the highest step at `dt`.
    pub fn final_eval(&self, dt: Dt) -> Option<&EvalPoint> {
        self.evals.get(&dt).and_then(|points| points.last())
    }
}

/// Max success where there are points and every one has a success signal, else
/// normalized return: how points are scored when nothing says.
pub(crate) fn inferred_score<'a>(points: impl Iterator<Item = &'a EvalPoint>) -> TaskScore {
    let mut points = points.peekable();
    if points.peek().is_some() && points.all(EvalPoint::has_success) {
        TaskScore::MaxSuccess
    } else {
        TaskScore::NormalizedReturn
    }
}

/// True if `dir` looks like a run directory: it has learner metrics or an evaluation file.
pub fn is_run_dir(dir: &Path) -> bool {
    dir.join(LEARNER_METRICS).is_file() || !eval_files(dir).unwrap_or_default().is_empty()
}

/// The `eval-*.jsonl` files of `dir`, sorted by name.
fn eval_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|e| AnalysisError::io("reading", dir, e))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|path| {
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            path.is_file() && name.starts_with("eval-") && name.ends_with(".jsonl")
        })
        .collect();
    files.sort();
    Ok(files)
}

/// Reads a run directory. Missing files are simply absent from the result; `eval_every`
/// turns policy versions into steps when episodes lack `policy_step`.
pub fn load_run(dir: &Path, eval_every: Option<u64>) -> Result<RunData> {
    let mut run = RunData { dir: dir.to_path_buf(), ..RunData::default() };

    let learner = dir.join(LEARNER_METRICS);
    if learner.is_file() {
        let lines = read_kind::<TrainRecord>(&learner, |_| Ok(()))?;
        run.malformed_lines += lines.malformed;
        for line in lines.records {
            for (map, into) in [
                (line.mean_q_per_dt, &mut run.mean_q),
                (line.td_error_per_dt, &mut run.td_error),
                (line.policy_gap_per_dt, &mut run.policy_gap),
            ] {
                for (key, value) in map {
                    let (Some(dt), Some(value)) = (Dt::parse(&key), value) else { continue };
                    into.entry(dt).or_default().push((line.step, f64::from(value)));
                }
            }
        }
        for series in [&mut run.mean_q, &mut run.td_error, &mut run.policy_gap].into_iter().flat_map(|m| m.values_mut())
        {
            series.sort_by_key(|(step, _)| *step);
        }
    }

    // (δt, policy version or step) → episodes; versions are what group episodes.
    let mut groups: BTreeMap<(Dt, u64), EvalPoint> = BTreeMap::new();
    for file in eval_files(dir)? {
        let lines = read_kind::<EpisodeRecord>(&file, |e| {
            if e.policy_version.is_none() && e.policy_step.is_none() {
                return Err("neither policy_version nor policy_step".into());
            }
            if !e.dt.is_finite() || e.dt <= 0.0 {
                return Err(format!("dt {} is not positive", e.dt));
            }
            Ok(())
        })?;
        run.malformed_lines += lines.malformed;
        for e in lines.records {
            let dt = Dt::new(e.dt);
            let group_key = e.policy_version.or(e.policy_step).unwrap_or_default();
            let step = match (e.policy_step, e.policy_version) {
                (Some(step), _) => step,
                (None, Some(version)) => match eval_every {
                    Some(every) => version * every,
                    None => {
                        run.step_is_version = true;
                        version
                    }
                },
                (None, None) => continue,
            };
            let seconds = Some(e.steps as f64 * e.dt);
            let point = groups.entry((dt, group_key)).or_insert_with(|| EvalPoint {
                step,
                returns: Vec::new(),
                episode_seconds: None,
                max_success: Vec::new(),
            });
            point.step = point.step.max(step);
            point.returns.push(e.episode_return);
            point.max_success.push(e.max_success);
            point.episode_seconds = match (point.episode_seconds, seconds) {
                (Some(a), Some(b)) => Some(a.max(b)),
                (a, b) => a.or(b),
            };
        }
    }
    for ((dt, _), point) in groups {
        run.evals.entry(dt).or_default().push(point);
    }
    for points in run.evals.values_mut() {
        points.sort_by_key(|p| p.step);
    }

    let grid_file = dir.join(Q_GRID);
    if grid_file.is_file() {
        let lines = read_kind::<QGridRecord>(&grid_file, QGridRecord::check)?;
        run.malformed_lines += lines.malformed;
        for line in lines.records {
            let dt = Dt::new(line.dt);
            let grid = QGrid {
                step: Some(line.step),
                theta: line.theta,
                theta_dot: line.theta_dot,
                q: line.q.into_iter().map(|row| row.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect()).collect(),
            };
            // Later lines at a higher (or equal) step replace earlier ones: the figure shows
            // the end of training.
            let replace = run.q_grids.get(&dt).is_none_or(|old| grid.step >= old.step);
            if replace {
                run.q_grids.insert(dt, grid);
            }
        }
    }
    if run.is_empty() {
        warn!(dir = %dir.display(), "no metrics found in run directory");
    }
    Ok(run)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_episodes_by_version_and_falls_back_to_version_times_interval() {
        let dir = tempfile::tempdir().unwrap();
        let episode = |episode: u64, episode_return: f64, version: u64| {
            stride_records::metric_lines::to_line(&EpisodeRecord {
                actor_id: 1000,
                dt: 0.02,
                episode,
                episode_return,
                steps: 500,
                policy_version: Some(version),
                policy_step: None,
                time: 0.0,
                success: None,
                max_success: None,
            })
        };
        let lines = [
            episode(0, 100.0, 1),
            episode(1, 300.0, 1),
            episode(2, 500.0, 2),
            r#"{"kind":"summary","episodes":3}"#.into(),
        ];
        std::fs::write(dir.path().join("eval-a.jsonl"), lines.join("\n")).unwrap();
        let run = load_run(dir.path(), Some(1000)).unwrap();
        let points = &run.evals[&Dt::new(0.02)];
        assert_eq!(points.len(), 2);
        assert_eq!((points[0].step, points[0].returns.clone()), (1000, vec![100.0, 300.0]));
        assert_eq!(points[1].step, 2000);
        assert_eq!(points[0].episode_seconds, Some(10.0));
        assert!(!run.step_is_version);

        let without_interval = load_run(dir.path(), None).unwrap();
        assert!(without_interval.step_is_version);
        assert_eq!(without_interval.evals[&Dt::new(0.02)][1].step, 2);
    }

    #[test]
    fn reads_mean_q_per_dt_from_f32_keys() {
        let dir = tempfile::tempdir().unwrap();
        let train = |step: u64, q: [(&str, Option<f32>); 2]| {
            stride_records::metric_lines::to_line(&TrainRecord {
                step,
                td_loss: [Some(1.0); 2],
                cql_loss: [Some(0.5); 2],
                policy_loss: Some(-1.0),
                alpha_loss: Some(0.0),
                alpha: Some(1.0),
                mean_q: Some(1.0),
                mean_q_per_dt: q.iter().map(|(k, v)| ((*k).to_string(), *v)).collect(),
                td_error_per_dt: q.iter().map(|(k, v)| ((*k).to_string(), v.map(|v| 10.0 * v))).collect(),
                policy_gap_per_dt: BTreeMap::from([((*q[0].0).to_string(), Some(0.25))]),
                mean_log_pi: Some(0.0),
                updates_per_second: 100.0,
                batch_wait_fraction: 0.0,
                policy_version: 1,
                rows_by_shard: Vec::new(),
            })
        };
        let lines = [
            train(1000, [("0.02", Some(2.0)), ("0.005", Some(1.0))]),
            train(500, [("0.02", Some(1.5)), ("0.005", None)]),
        ];
        std::fs::write(dir.path().join(LEARNER_METRICS), lines.join("\n")).unwrap();
        let run = load_run(dir.path(), None).unwrap();
        assert_eq!(run.mean_q[&Dt::new(0.02)], vec![(500, 1.5), (1000, 2.0)]);
        assert_eq!(run.mean_q[&Dt::new(0.005)], vec![(1000, 1.0)]);
        assert_eq!(run.td_error[&Dt::new(0.02)], vec![(500, 15.0), (1000, 20.0)]);
        assert_eq!(run.policy_gap[&Dt::new(0.02)], vec![(500, 0.25), (1000, 0.25)]);
        assert!(!run.policy_gap.contains_key(&Dt::new(0.005)));
        assert!(is_run_dir(dir.path()));
    }
}
