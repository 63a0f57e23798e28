//! Tolerant reading of JSONL metrics files.
//!
//! Metrics files are appended to by running processes, so a killed run leaves a torn last
//! line. Each line is parsed strictly as its `stride_records::metric_lines` record; a line
//! that is not JSON, or is a line of the wanted `kind` whose fields are not exactly the
//! record's, is skipped and counted; lines of other kinds are ignored silently, as the
//! format allows them. Each skipped line is logged with its
//! file and line number (the first few of a file; then one count for the file) so a
//! broken writer is visible without flooding the log.

use std::path::Path;

use stride_records::metric_lines::{MetricRecord, parse_line};
use tracing::warn;

use crate::error::{AnalysisError, Result};

/// Skipped lines logged one by one per file before only the total is reported.
const LOGGED_PER_FILE: usize = 5;

/// Lines of one kind from one file, and how many lines were skipped as malformed.
#[derive(Debug)]
pub(crate) struct Lines<T> {
    /// The parsed lines, in file order.
    pub records: Vec<T>,
    /// Lines that were not JSON objects or did not fit `T`.
    pub malformed: usize,
}

/// Reads the lines of `path` whose `kind` field is `T::KIND` as `T`.
///
/// `check` can reject a record that parsed but is inconsistent (say, a grid whose rows
/// have the wrong length); it counts as malformed, with the reason in the log.
pub(crate) fn read_kind<T: MetricRecord>(
    path: &Path,
    check: impl Fn(&T) -> std::result::Result<(), String>,
) -> Result<Lines<T>> {
    let text = std::fs::read_to_string(path).map_err(|e| AnalysisError::io("reading", path, e))?;
    let mut lines = Lines { records: Vec::new(), malformed: 0 };
    for (index, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let outcome = match parse_line::<T>(line) {
            Err(e) => Err(e.to_string()),
            Ok(None) => continue,
            Ok(Some(record)) => check(&record).map(|()| record),
        };
        match outcome {
            Ok(record) => lines.records.push(record),
            Err(reason) => {
                lines.malformed += 1;
                if lines.malformed <= LOGGED_PER_FILE {
                    warn!(file = %path.display(), line = index + 1, %reason, "skipping malformed metrics line");
                }
            }
        }
    }
    if lines.malformed > LOGGED_PER_FILE {
        warn!(file = %path.display(), skipped = lines.malformed, "skipped malformed metrics lines in total");
    }
    Ok(lines)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Point {
        x: f64,
    }

    impl MetricRecord for Point {
        const KIND: &'static str = "p";
    }

    #[test]
    fn skips_torn_and_mistyped_lines_and_ignores_other_kinds() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.jsonl");
        let text = concat!(
            "{\"kind\":\"p\",\"x\":1}\n",
            "{\"kind\":\"other\",\"y\":2}\n",
            "\n",
            "{\"kind\":\"p\",\"x\":\"two\"}\n",
            "[1,2]\n",
            "{\"kind\":\"p\",\"x\":-3}\n",
            "{\"kind\":\"p\",\"x\":5,\"y\":1}\n",
            "{\"kind\":\"p\",\"x\":4",
        );
        std::fs::write(&path, text).unwrap();
        let lines = read_kind::<Point>(&path, |p| if p.x < 0.0 { Err("negative".into()) } else { Ok(()) }).unwrap();
        assert_eq!(lines.records.iter().map(|p| p.x).collect::<Vec<_>>(), vec![1.0]);
        assert_eq!(lines.malformed, 5, "torn, mistyped, not an object, rejected by the check, unknown field");
    }
}
