//! The JSONL metric lines stride's processes write and its analysis reads.
//!
//! A run directory holds append-only JSONL files: `learner-metrics.jsonl`
//! (written by the learner), one `eval-*.jsonl` / `actor-*.jsonl` per actor
//! (written by the actors) and `q-grid.jsonl` (written by `stride experiment`).
//! Each line is one JSON object whose `kind` field names its record type; the
//! other fields are exactly those of the record. These types are the only
//! definition of the lines: every writer serialises them with [`to_line`] / [`append`] and
//! every reader parses them with [`parse_line`], which refuses a line of a
//! known kind with a missing or an unknown field (a renamed field is an error,
//! not a silent `None`). Lines of other kinds are left to other readers.
//!
//! serde_json writes a non-finite float as `null`, so every float a writer may
//! not have (a loss before the first update, a NaN Q value) is an `Option`.
//!
//! # Layout
//! - [`MetricRecord`] — a record type and its `kind` tag.
//! - [`TrainRecord`] (`train`), [`ResumeRecord`] (`resume`) — the learner's lines.
//! - [`EpisodeRecord`] (`episode`) — one line per episode an actor played.
//! - [`QGridRecord`] (`q_grid`) — Q over the pendulum's state space.
//! - [`to_line`], [`append`], [`parse_line`], [`read_records`], [`unix_time`] — writing and reading.
//! - [`MetricLineError`] — why a line could not be read.

use std::collections::BTreeMap;
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// The name of the tag field of every line.
pub const KIND_FIELD: &str = "kind";

/// A metric record type: its fields, and the `kind` tag its lines carry.
pub trait MetricRecord: Serialize + DeserializeOwned {
    /// The value of the line's `kind` field.
    const KIND: &'static str;
}

/// A `{"kind":"train"}` line of `learner-metrics.jsonl`: one every
/// `metrics_every` updates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainRecord {
    /// Update step.
    pub step: u64,
    /// Mean TD loss over the batch, per critic.
    pub td_loss: [Option<f32>; 2],
    /// CQL regulariser, per critic.
    pub cql_loss: [Option<f32>; 2],
    /// Actor loss.
    pub policy_loss: Option<f32>,
    /// Entropy temperature loss.
    pub alpha_loss: Option<f32>,
    /// Entropy temperature.
    pub alpha: Option<f32>,
    /// Mean Q over the batch.
    pub mean_q: Option<f32>,
    /// Mean Q over the batch rows of each δt, keyed by the δt as written by
    /// Rust's `f32` display (`"0.02"`).
    pub mean_q_per_dt: BTreeMap<String, Option<f32>>,
    /// Mean squared TD error (Q₁(s, a) − y)² of the batch rows of each δt,
    /// from the update at `step` (empty for behaviour cloning and in older lines).
    #[serde(default)]
    pub td_error_per_dt: BTreeMap<String, Option<f32>>,
    /// Mean |π(s) − a| over action dimensions (policy units, deterministic
    /// policy against the data action) of the batch rows of each δt.
    #[serde(default)]
    pub policy_gap_per_dt: BTreeMap<String, Option<f32>>,
    /// Mean log π of the policy's sampled actions.
    pub mean_log_pi: Option<f32>,
    /// Updates per second since the last line.
    pub updates_per_second: f64,
    /// Fraction of the time since the last line spent waiting for batches.
    pub batch_wait_fraction: f64,
    /// The latest published policy version.
    pub policy_version: u64,
    /// Batch rows received so far from each replay shard, in the learner's
    /// `replay` order (one entry with one replay; absent in older lines).
    #[serde(default)]
    pub rows_by_shard: Vec<u64>,
}

impl MetricRecord for TrainRecord {
    const KIND: &'static str = "train";
}

/// A `{"kind":"resume"}` line: the learner restarted from a checkpoint. Lines
/// after it continue from `step`; earlier lines with a larger step were
/// trained again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResumeRecord {
    /// The checkpoint's update step.
    pub step: u64,
    /// The version served after the restart.
    pub policy_version: u64,
    /// The last version published before the restart.
    pub last_version_before: u64,
    /// Seconds since the Unix epoch.
    pub time: f64,
}

impl MetricRecord for ResumeRecord {
    const KIND: &'static str = "resume";
}

/// A `{"kind":"episode"}` line of an actor's metrics file: one per episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRecord {
    /// The actor that played it.
    pub actor_id: u32,
    /// Control interval of the episode (seconds).
    pub dt: f64,
    /// Episode index within the actor.
    pub episode: u64,
    /// Undiscounted return.
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// Steps the episode lasted; with `dt` it gives the episode length.
    pub steps: u64,
    /// Version of the learned policy that played it (`null` for scripted or
    /// random behaviour); episodes of one version are one evaluation.
    pub policy_version: Option<u64>,
    /// Update step of that policy.
    pub policy_step: Option<u64>,
    /// Seconds since the Unix epoch at the episode's end.
    pub time: f64,
    /// Tasks with a success signal (Meta-World's `info["success"]`): the mean
    /// of that signal over the episode's steps. Absent for other tasks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub success: Option<f64>,
    /// The same tasks: its maximum within the episode (the paper's metric
    /// for door-open: did the episode succeed at any step).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_success: Option<f64>,
}

impl MetricRecord for EpisodeRecord {
    const KIND: &'static str = "episode";
}

/// A `{"kind":"q_grid"}` line of `q-grid.jsonl`: min(Q₁, Q₂)(s, π(s)) of one
/// checkpoint over the pendulum's (θ, θ̇) grid at one δt.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QGridRecord {
    /// Control interval the Q-function was asked about.
    pub dt: f64,
    /// Update step of the checkpoint.
    pub step: u64,
    /// Angle of each column, 0 upright, in [−π, π].
    pub theta: Vec<f64>,
    /// Angular velocity of each row.
    pub theta_dot: Vec<f64>,
    /// `q[row][column]`, one row per θ̇ (`null` where not finite).
    pub q: Vec<Vec<Option<f64>>>,
}

impl MetricRecord for QGridRecord {
    const KIND: &'static str = "q_grid";
}

impl QGridRecord {
    /// The grid must be rectangular and match its axes, or it cannot be drawn.
    pub fn check(&self) -> Result<(), String> {
        if self.theta.is_empty() || self.theta_dot.is_empty() {
            return Err("empty grid axes".into());
        }
        if self.q.len() != self.theta_dot.len() {
            return Err(format!("{} rows for {} theta_dot values", self.q.len(), self.theta_dot.len()));
        }
        if let Some(row) = self.q.iter().find(|row| row.len() != self.theta.len()) {
            return Err(format!("a row of {} values for {} theta values", row.len(), self.theta.len()));
        }
        Ok(())
    }
}

/// Seconds since the Unix epoch: the `time` field of the records that have one.
pub fn unix_time() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// `Some(x)` if `x` is finite: what a reader gets back for a float serde_json
/// would write as `null`.
pub fn finite<F: Into<f64> + Copy>(x: F) -> Option<F> {
    x.into().is_finite().then_some(x)
}

/// Why a metrics line or file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum MetricLineError {
    /// Not a JSON object (a torn last line of a killed writer, say).
    #[error("not a JSON object: {0}")]
    NotAnObject(String),
    /// A line of the wanted kind whose fields do not fit its record.
    #[error("a `{kind}` line: {message}")]
    Fields {
        /// The line's kind.
        kind: &'static str,
        /// serde's message, naming the field.
        message: String,
    },
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

#[derive(Serialize)]
struct Tagged<'a, T> {
    kind: &'static str,
    #[serde(flatten)]
    record: &'a T,
}

/// One JSON line (without the newline): `{"kind": T::KIND, …fields}`.
pub fn to_line<T: MetricRecord>(record: &T) -> String {
    // Serialising plain structs of numbers, strings and maps with string keys
    // cannot fail.
    serde_json::to_string(&Tagged { kind: T::KIND, record }).unwrap_or_default()
}

/// Appends `record` as one line to `out` in a single `write_all` (line and
/// newline together), so lines of concurrent writers do not interleave. A
/// reader of a live file can still see the end of a line in progress: the
/// kernel makes one `write` visible page by page (seen in a test reading a
/// learner's metrics as it trained), so [`read_records`] leaves out a last
/// line without its newline.
pub fn append<T: MetricRecord>(out: &mut impl std::io::Write, record: &T) -> std::io::Result<()> {
    let mut line = to_line(record);
    line.push('\n');
    out.write_all(line.as_bytes())
}

/// The record on `line` if its kind is `T::KIND`, `Ok(None)` for a line of
/// another kind, an error for a line that is not a JSON object or whose fields
/// are not exactly `T`'s.
pub fn parse_line<T: MetricRecord>(line: &str) -> Result<Option<T>, MetricLineError> {
    let mut object = match serde_json::from_str::<serde_json::Value>(line) {
        Ok(serde_json::Value::Object(object)) => object,
        Ok(_) => return Err(MetricLineError::NotAnObject("not an object".into())),
        Err(e) => return Err(MetricLineError::NotAnObject(e.to_string())),
    };
    if object.get(KIND_FIELD).and_then(|k| k.as_str()) != Some(T::KIND) {
        return Ok(None);
    }
    object.remove(KIND_FIELD);
    serde_json::from_value(serde_json::Value::Object(object))
        .map(Some)
        .map_err(|e| MetricLineError::Fields { kind: T::KIND, message: e.to_string() })
}

/// Every `T` line of the file at `path`, strictly: the first complete line
/// that does not parse is an error naming its line number. A last line
/// without its newline is not a record yet (a write in progress, see
/// [`append`]) and is left out. Readers that must survive a torn line with a
/// newline after it parse line by line with [`parse_line`] instead. A missing
/// file has no records.
pub fn read_records<T: MetricRecord>(path: &Path) -> Result<Vec<T>, MetricLineError> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(MetricLineError::Io { path: path.display().to_string(), source }),
    };
    let complete = text.rfind('\n').map_or("", |end| &text[..=end]);
    let mut records = Vec::new();
    for (index, line) in complete.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        match parse_line::<T>(line) {
            Ok(Some(record)) => records.push(record),
            Ok(None) => {}
            Err(e) => {
                return Err(MetricLineError::Io {
                    path: path.display().to_string(),
                    source: std::io::Error::new(std::io::ErrorKind::InvalidData, format!("line {}: {e}", index + 1)),
                });
            }
        }
    }
    Ok(records)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode() -> EpisodeRecord {
        EpisodeRecord {
            actor_id: 1000,
            dt: 0.01,
            episode: 3,
            episode_return: -412.5,
            steps: 1000,
            policy_version: Some(4),
            policy_step: None,
            time: 1.5e9,
            success: None,
            max_success: None,
        }
    }

    #[test]
    fn a_line_reads_back_as_the_record_it_was_written_from() {
        let line = to_line(&episode());
        assert!(line.starts_with(r#"{"kind":"episode","actor_id":1000,"#), "{line}");
        assert!(line.contains(r#""return":-412.5"#), "{line}");
        assert_eq!(parse_line::<EpisodeRecord>(&line).unwrap(), Some(episode()));
        assert!(parse_line::<TrainRecord>(&line).unwrap().is_none(), "another kind is not an error");
        let mut file = Vec::new();
        append(&mut file, &episode()).unwrap();
        append(&mut file, &episode()).unwrap();
        assert_eq!(String::from_utf8(file).unwrap(), format!("{line}\n{line}\n"));
    }

    #[test]
    fn non_finite_floats_come_back_as_none() {
        let record = TrainRecord {
            step: 10,
            td_loss: [finite(f32::NAN), Some(0.5)],
            cql_loss: [Some(1.0), Some(1.5)],
            policy_loss: Some(-2.0),
            alpha_loss: Some(0.0),
            alpha: Some(1.0),
            mean_q: finite(f32::INFINITY),
            mean_q_per_dt: BTreeMap::from([("0.02".to_string(), Some(3.0)), ("0.01".to_string(), None)]),
            td_error_per_dt: BTreeMap::from([("0.02".to_string(), Some(0.5))]),
            policy_gap_per_dt: BTreeMap::from([("0.02".to_string(), Some(0.125))]),
            mean_log_pi: Some(-0.5),
            updates_per_second: 150.0,
            batch_wait_fraction: 0.01,
            policy_version: 2,
            rows_by_shard: Vec::new(),
        };
        let back = parse_line::<TrainRecord>(&to_line(&record)).unwrap().unwrap();
        assert_eq!(back, record);
        assert_eq!((back.td_loss[0], back.mean_q), (None, None));
    }

    #[test]
    fn unknown_missing_and_mistyped_fields_are_errors_naming_the_field() {
        let field_error = |line: &str| match parse_line::<EpisodeRecord>(line) {
            Err(MetricLineError::Fields { message, .. }) => message,
            other => panic!("expected a field error for {line}, got {other:?}"),
        };
        let good = to_line(&episode());
        let renamed = good.replace(r#""steps""#, r#""step_count""#);
        assert!(field_error(&renamed).contains("step_count"), "an unknown field is named");
        let missing = good.replace(r#","time":1500000000.0"#, "");
        assert!(field_error(&missing).contains("time"), "a missing field is named: {missing}");
        let mistyped = good.replace(r#""actor_id":1000"#, r#""actor_id":"a""#);
        assert!(field_error(&mistyped).contains("string"));
        assert!(matches!(parse_line::<EpisodeRecord>("[1,2]"), Err(MetricLineError::NotAnObject(_))));
        assert!(matches!(parse_line::<EpisodeRecord>(&good[..good.len() - 3]), Err(MetricLineError::NotAnObject(_))));
    }

    #[test]
    fn strict_file_reading_names_the_bad_line() {
        let dir = std::env::temp_dir().join(format!("stride-metric-lines-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("eval.jsonl");
        let good = to_line(&episode());
        std::fs::write(&path, format!("{good}\n{{\"kind\":\"other\"}}\n\n{good}\n")).unwrap();
        assert_eq!(read_records::<EpisodeRecord>(&path).unwrap().len(), 2);
        std::fs::write(&path, format!("{good}\n{}\n", &good[..20])).unwrap();
        let error = read_records::<EpisodeRecord>(&path).unwrap_err().to_string();
        assert!(error.contains("line 2"), "{error}");
        // A last line still being written (no newline yet) is not a record, and not an error.
        std::fs::write(&path, format!("{good}\n{}", &good[..20])).unwrap();
        assert_eq!(read_records::<EpisodeRecord>(&path).unwrap().len(), 1);
        std::fs::write(&path, &good[..20]).unwrap();
        assert!(read_records::<EpisodeRecord>(&path).unwrap().is_empty());
        assert!(read_records::<EpisodeRecord>(&dir.join("absent.jsonl")).unwrap().is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
