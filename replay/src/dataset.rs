//! Loading recorded MCAP datasets back into a store.
//!
//! Files are read in name order (segments of one recording sort by index). Every
//! message on a `stride.v1.Chunk` channel is decoded and offered to the same
//! ingest path as live data, so a dataset is validated exactly like a live
//! stream. Sequence numbers are tracked per recording (the channel's `run_id`),
//! so datasets from different runs do not collide. A file cut short by a crash
//! is read up to the damage and reported.
//!
//! # Layout
//! - [`expand_patterns`] — glob patterns to a sorted file list.
//! - [`for_each_chunk`] — decode every chunk of one file.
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
}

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

/// Calls `f` with each chunk of one MCAP file and its origin.
pub fn for_each_chunk(path: &Path, stats: &mut LoadStats, mut f: impl FnMut(&Origin, &pb::Chunk)) -> Result<()> {
    let bytes = std::fs::read(path).map_err(|e| ReplayError::io(format!("reading {}", path.display()), e))?;
    let fallback = Origin::Recording(path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
    let stream = mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| ReplayError::Mcap { path: path.display().to_string(), message: e.to_string() })?;
    stats.files += 1;
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                warn!(path = %path.display(), error = %e, chunks = stats.chunks, "mcap file ends early; keeping what was read");
                stats.damaged_files += 1;
                break;
            }
        };
        let is_chunk = message.channel.schema.as_ref().is_some_and(|s| s.name == stride_proto::CHUNK_MESSAGE_NAME);
        if !is_chunk {
            continue;
        }
        let chunk = match pb::Chunk::decode(message.data.as_ref()) {
            Ok(c) => c,
            Err(e) => {
                stats.undecodable += 1;
                warn!(path = %path.display(), error = %e, "undecodable chunk message skipped");
                continue;
            }
        };
        stats.chunks += 1;
        let origin = message.channel.metadata.get("run_id").map(|run| Origin::Recording(run.clone()));
        f(origin.as_ref().unwrap_or(&fallback), &chunk);
    }
    Ok(())
}
