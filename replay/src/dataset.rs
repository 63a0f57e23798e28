//! Loading recorded MCAP datasets back into a store.
//!
//! Files are read in name order (segments of one recording sort by index). Every
//! message on a `stride.v1.Chunk` channel is decoded and offered to the same
//! ingest path as live data, so a dataset is validated exactly like a live
//! stream. Sequence numbers are tracked per recording (the channel's `run_id`),
//! so datasets from different runs do not collide.
//!
//! A file that is not a stride recording (not MCAP at all, empty, or an MCAP
//! with no `stride.v1.Chunk` message that stride did not write) is an error
//! naming the file and the reason; [`load_files`] can skip such files instead
//! (`--skip-bad`). A stride segment cut short by a crash is read up to its
//! last whole message, with a warning.
//!
//! # Layout
//! - [`expand_patterns`] — glob patterns to a sorted file list.
//! - [`for_each_chunk`] — decode every chunk of one file.
//! - [`load_files`] — every file of some patterns, bad ones refused or skipped.
//! - [`LoadStats`] — what a load found.

use std::path::{Path, PathBuf};

use prost::Message as _;
use stride_proto::pb;
use tracing::warn;

use crate::error::{ReplayError, Result};
use crate::store::Origin;

/// What loading found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoadStats {
    /// Files read.
    pub files: usize,
    /// Chunk messages decoded.
    pub chunks: u64,
    /// Messages that were not valid protobuf chunks.
    pub undecodable: u64,
    /// Files that ended early (e.g. the recorder was killed).
    pub damaged_files: usize,
    /// Files that are not stride recordings, skipped on request.
    pub skipped_files: usize,
}

/// The first bytes of every MCAP file.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Expands glob patterns into a sorted, de-duplicated file list; a pattern that
/// matches nothing is an error (a typo should not silently serve no data).
pub fn expand_patterns(patterns: &[String]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for pattern in patterns {
        let paths = glob::glob(pattern)
            .map_err(|e| ReplayError::Dataset { pattern: pattern.clone(), message: e.to_string() })?;
        let before = files.len();
        for path in paths {
            let path = path.map_err(|e| ReplayError::Dataset { pattern: pattern.clone(), message: e.to_string() })?;
            if path.is_file() {
                files.push(path);
            }
        }
        if files.len() == before {
            return Err(ReplayError::Dataset { pattern: pattern.clone(), message: "matches no file".into() });
        }
    }
    files.sort();
    files.dedup();
    Ok(files)
}

/// True when the file's MCAP header names stride as its writer (read from
/// its first bytes only).
pub fn is_stride_recording(path: &Path) -> bool {
    use std::io::Read;
    let mut head = Vec::with_capacity(4096);
    let read = std::fs::File::open(path).and_then(|f| f.take(4096).read_to_end(&mut head));
    read.is_ok() && header_library(&head).is_some_and(|l| l.starts_with("stride"))
}

/// The `library` of the file's MCAP header, if its first record is one.
fn header_library(bytes: &[u8]) -> Option<String> {
    let mut records =
        mcap::read::LinearReader::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into()).ok()?;
    match records.next()? {
        Ok(mcap::records::Record::Header(header)) => Some(header.library),
        _ => None,
    }
}

/// Calls `f` with each chunk of one MCAP file and its origin; an error if the
/// file is not a stride recording.
pub fn for_each_chunk(path: &Path, stats: &mut LoadStats, mut f: impl FnMut(&Origin, &pb::Chunk)) -> Result<()> {
    let bad = |message: String| ReplayError::Mcap { path: path.display().to_string(), message };
    let bytes = std::fs::read(path).map_err(|e| ReplayError::io(format!("reading {}", path.display()), e))?;
    if bytes.is_empty() {
        return Err(bad("empty file, not an MCAP recording".into()));
    }
    if !bytes.starts_with(MCAP_MAGIC) {
        return Err(bad("not an MCAP file (it does not start with the MCAP magic bytes)".into()));
    }
    let library = header_library(&bytes);
    let fallback = Origin::Recording(path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
    let stream = mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| bad(e.to_string()))?;
    stats.files += 1;
    let (mut chunks, mut other_schemas) = (0u64, std::collections::BTreeSet::new());
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                warn!(path = %path.display(), error = %e, chunks, "mcap file ends early; keeping every whole message before it");
                stats.damaged_files += 1;
                break;
            }
        };
        let schema = message.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
        if schema != stride_proto::CHUNK_MESSAGE_NAME {
            other_schemas.insert(schema);
            continue;
        }
        chunks += 1;
        let chunk = match pb::Chunk::decode(message.data.as_ref()) {
            Ok(c) => c,
            Err(e) => {
                stats.undecodable += 1;
                warn!(path = %path.display(), error = %e, "undecodable chunk message skipped");
                continue;
            }
        };
        stats.chunks += 1;
        // One sequence state per recording lineage (a record dir across
        // replay restarts); files from before lineages per run.
        let metadata = &message.channel.metadata;
        let origin =
            metadata.get("lineage").or_else(|| metadata.get("run_id")).map(|run| Origin::Recording(run.clone()));
        f(origin.as_ref().unwrap_or(&fallback), &chunk);
    }
    let by_stride = library.as_deref().is_some_and(|l| l.starts_with("stride"));
    if chunks == 0 && !by_stride {
        stats.files -= 1;
        let schemas = if other_schemas.is_empty() {
            "no message at all".to_string()
        } else {
            format!("messages of {}", other_schemas.into_iter().collect::<Vec<_>>().join(", "))
        };
        return Err(bad(format!(
            "not a stride recording: no {} message ({schemas}; written by `{}`)",
            stride_proto::CHUNK_MESSAGE_NAME,
            library.unwrap_or_default()
        )));
    }
    if chunks == 0 {
        warn!(path = %path.display(), "stride segment holds no chunk (its recorder stopped before the first one)");
    }
    Ok(())
}

/// Calls `f` with every chunk of every file matching `patterns`, in name
/// order. A file that is not a stride recording is an error, or, with
/// `skip_bad`, a warning and [`LoadStats::skipped_files`].
pub fn load_files(
    patterns: &[String],
    skip_bad: bool,
    stats: &mut LoadStats,
    mut f: impl FnMut(&Origin, &pb::Chunk),
) -> Result<()> {
    for path in expand_patterns(patterns)? {
        match for_each_chunk(&path, stats, &mut f) {
            Err(e @ ReplayError::Mcap { .. }) if skip_bad => {
                warn!(error = %e, "skipping a file that is not a stride recording");
                stats.skipped_files += 1;
            }
            other => other?,
        }
    }
    Ok(())
}
