//! Finishing MCAP segments that a crash cut short.
//!
//! A replay killed with `kill -9` leaves its open segment without the summary
//! and footer that MCAP writers add on close. Nothing is lost — every whole
//! record before the cut reads back with a streaming reader, which is how the
//! replay loads it — but tools that read the summary first (the Python
//! `mcap` package's default reader, Foxglove's indexed view) refuse the file.
//! [`repair_segment`] rewrites such a file into a valid MCAP with a summary:
//! the same header, schemas, channels (with their ids and metadata), metadata
//! records and every whole message, in order. The new file is written beside
//! the original, synced, and only then renamed over it (and the directory
//! synced), so a crash during the repair leaves the original bytes. A
//! recorder holds an exclusive lock on the segment it writes, and a segment
//! that another process holds locked is live, not cut: it is never touched.
//!
//! # Layout
//! - [`is_cut`] — a file that starts as MCAP but lacks its footer.
//! - [`repair_segment`] — the rewrite; [`Repaired`] what it kept.
//! - [`repair_cut_segments`] — every cut `*.mcap` of a directory.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use tracing::{info, warn};

use crate::error::{ReplayError, Result};

const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// What a repair kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Repaired {
    /// Whole messages written to the finished file.
    pub messages: u64,
    /// Bytes of the finished file.
    pub bytes: u64,
}

/// True for a file that starts with the MCAP magic but does not end with a
/// readable summary (a writer that never finished it).
pub fn is_cut(bytes: &[u8]) -> bool {
    bytes.starts_with(MCAP_MAGIC) && (!bytes.ends_with(MCAP_MAGIC) || mcap::Summary::read(bytes).is_err())
}

fn mcap_err(path: &Path, e: impl std::fmt::Display) -> ReplayError {
    ReplayError::Mcap { path: path.display().to_string(), message: e.to_string() }
}

/// Rewrites the cut segment at `path` into a finished MCAP file (see the
/// module docs). Returns what was kept.
pub fn repair_segment(path: &Path) -> Result<Repaired> {
    let bytes = std::fs::read(path).map_err(|e| ReplayError::io(format!("reading {}", path.display()), e))?;
    let records = mcap::read::ChunkFlattener::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| mcap_err(path, e))?;
    let tmp = PathBuf::from(format!("{}.repairing", path.display()));
    let file = File::create(&tmp).map_err(|e| ReplayError::io(format!("creating {}", tmp.display()), e))?;
    let mut options = mcap::WriteOptions::new().compression(Some(mcap::Compression::Zstd));
    let mut writer: Option<mcap::Writer<BufWriter<File>>> = None;
    let mut pending_file = Some(file);
    let mut kept = Repaired::default();
    // Schemas are written when the first channel that uses them is.
    let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
    let open = |options: mcap::WriteOptions, file: &mut Option<File>| -> Result<mcap::Writer<BufWriter<File>>> {
        let file = file.take().expect("opened once");
        options.create(BufWriter::new(file)).map_err(|e| mcap_err(path, e))
    };
    for record in records {
        let record = match record {
            Ok(r) => r,
            // The cut: everything after the last whole record is gone already.
            Err(_) => break,
        };
        use mcap::records::Record;
        match record {
            Record::Header(h) => {
                options = options.profile(h.profile).library(h.library);
            }
            Record::Schema { header, data } => {
                schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(c) => {
                let w = match writer.as_mut() {
                    Some(w) => w,
                    None => writer.insert(open(options.clone(), &mut pending_file)?),
                };
                if c.schema_id != 0 {
                    let (name, encoding, data) = schemas.get(&c.schema_id).ok_or_else(|| {
                        mcap_err(path, format!("channel {} uses unknown schema {}", c.id, c.schema_id))
                    })?;
                    w.add_schema_with_id(c.schema_id, name, encoding, data).map_err(|e| mcap_err(path, e))?;
                }
                w.add_channel_with_id(c.id, c.schema_id, &c.topic, &c.message_encoding, &c.metadata)
                    .map_err(|e| mcap_err(path, e))?;
            }
            Record::Message { header, data } => {
                let w = writer.as_mut().ok_or_else(|| mcap_err(path, "a message before any channel"))?;
                w.write_to_known_channel(&header, &data).map_err(|e| mcap_err(path, e))?;
                kept.messages += 1;
            }
            Record::Metadata(m) => {
                let w = match writer.as_mut() {
                    Some(w) => w,
                    None => writer.insert(open(options.clone(), &mut pending_file)?),
                };
                w.write_metadata(&m).map_err(|e| mcap_err(path, e))?;
            }
            // Chunks arrive flattened; indexes and summaries are rebuilt on finish.
            _ => {}
        }
    }
    let mut writer = match writer {
        Some(w) => w,
        None => open(options, &mut pending_file)?,
    };
    writer.finish().map_err(|e| mcap_err(path, e))?;
    let file = writer
        .into_inner()
        .into_inner()
        .map_err(|e| ReplayError::io("flushing the repaired segment", e.into_error()))?;
    file.sync_all().map_err(|e| ReplayError::io(format!("syncing {}", tmp.display()), e))?;
    drop(file);
    kept.bytes = std::fs::metadata(&tmp).map(|m| m.len()).unwrap_or(0);
    std::fs::rename(&tmp, path).map_err(|e| ReplayError::io(format!("replacing {}", path.display()), e))?;
    if let Some(dir) = path.parent()
        && let Ok(dir) = File::open(if dir.as_os_str().is_empty() { Path::new(".") } else { dir })
    {
        // The rename is durable only once the directory entry is.
        let _ = dir.sync_all();
    }
    Ok(kept)
}

/// Repairs every cut `*.mcap` file directly in `dir`; returns how many.
/// A file that cannot be rewritten (read-only, a full disk) is left as it
/// is with a warning: it still loads, by streaming.
pub fn repair_cut_segments(dir: &Path) -> Result<u64> {
    let mut repaired = 0;
    let entries = std::fs::read_dir(dir).map_err(|e| ReplayError::io(format!("listing {}", dir.display()), e))?;
    let mut paths: Vec<PathBuf> =
        entries.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "mcap")).collect();
    paths.sort();
    for path in paths {
        repaired += u64::from(repair_if_cut(&path));
    }
    Ok(repaired)
}

/// Repairs `path` if it is cut; true if it was (and now is whole). A segment
/// a live recorder holds locked (it is being written, not cut) is left alone.
pub fn repair_if_cut(path: &Path) -> bool {
    let Ok(bytes) = std::fs::read(path) else { return false };
    if !is_cut(&bytes) {
        return false;
    }
    drop(bytes);
    let Ok(guard) = File::open(path) else { return false };
    match guard.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            info!(path = %path.display(), "mcap segment is being written by a live recorder; not repaired");
            return false;
        }
        // No locks on this filesystem: nothing tells a live segment from a cut one.
        Err(std::fs::TryLockError::Error(e)) => {
            warn!(path = %path.display(), error = %e, "cannot lock the segment to check it is not live; not repaired");
            return false;
        }
    }
    match repair_segment(path) {
        Ok(kept) => {
            info!(path = %path.display(), messages = kept.messages, "cut mcap segment finished: it now has a summary");
            true
        }
        Err(e) => {
            let _ = std::fs::remove_file(format!("{}.repairing", path.display()));
            warn!(path = %path.display(), error = %e, "cut mcap segment left as it is (it still loads by streaming)");
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::RecordConfig;
    use crate::recorder::Recorder;
    use stride_proto::CHUNK_SCHEMA_VERSION;
    use stride_proto::pb::Chunk;

    fn record(dir: &Path, chunks: u64) -> PathBuf {
        let config = RecordConfig { dir: dir.to_owned(), ..RecordConfig::default() };
        let recorder = Recorder::start(&config, "run-1").expect("recorder");
        for seq in 0..chunks {
            recorder
                .record(Chunk {
                    schema_version: CHUNK_SCHEMA_VERSION,
                    incarnation: 1,
                    actor_id: 1,
                    sequence: seq,
                    first_step: seq * 8,
                    env_id: "pendulum".into(),
                    dt: 0.01,
                    obs_dim: 3,
                    act_dim: 1,
                    step_count: 8,
                    episode_start: seq == 0,
                    obs: (0..24).map(|i| (i as f32 + seq as f32).cos()).collect(),
                    act: vec![0.1; 8],
                    reward: vec![1.0; 8],
                    ..Chunk::default()
                })
                .expect("record");
        }
        let stats = recorder.finish().expect("finish");
        stats.segments[0].clone()
    }

    fn messages(bytes: &[u8]) -> Vec<Vec<u8>> {
        mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
            .expect("stream")
            .map_while(|m| m.ok())
            .map(|m| m.data.into_owned())
            .collect()
    }

    #[test]
    fn a_cut_segment_becomes_a_finished_file_with_every_whole_message() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = record(dir.path(), 300);
        let whole = std::fs::read(&path).expect("read");
        assert!(!is_cut(&whole));
        let all = messages(&whole);
        // Cut it as a crash would, at several places.
        let mut kept_some = false;
        for cut in [whole.len() / 3, whole.len() / 2, whole.len() - 40] {
            std::fs::write(&path, &whole[..cut]).expect("cut");
            let before = messages(&whole[..cut]);
            assert!(is_cut(&whole[..cut]));
            let kept = repair_segment(&path).expect("repair");
            let after = std::fs::read(&path).expect("read");
            assert!(!is_cut(&after), "finished");
            let summary = mcap::Summary::read(&after).expect("summary parses").expect("has a summary");
            assert_eq!(messages(&after), before, "every whole message, in order");
            assert_eq!(kept.messages as usize, before.len());
            assert!(before.len() <= all.len());
            if let Some(channel) = summary.channels.values().next() {
                assert_eq!(channel.metadata.get("run_id").map(String::as_str), Some("run-1"));
            }
            assert_eq!(summary.channels.len(), usize::from(!before.is_empty()));
            kept_some |= !before.is_empty();
        }
        assert!(kept_some, "some cut keeps messages");
    }

    #[test]
    fn a_live_segment_is_never_rewritten() {
        let dir = tempfile::tempdir().expect("tmp");
        let config = RecordConfig { dir: dir.path().to_owned(), ..RecordConfig::default() };
        let recorder = Recorder::start(&config, "live").expect("recorder");
        let live = std::fs::read_dir(dir.path()).expect("ls").next().expect("a segment").expect("entry").path();
        let before = std::fs::read(&live).expect("read");
        assert!(is_cut(&before), "an open segment has no footer yet");
        // The lock is per open file: another open of the file sees it held.
        assert_eq!(repair_cut_segments(dir.path()).expect("scan"), 0);
        assert_eq!(std::fs::read(&live).expect("read"), before, "untouched");
        recorder.finish().expect("finish");
        assert!(!is_cut(&std::fs::read(&live).expect("read")));
    }

    #[test]
    fn a_whole_file_is_left_alone_and_a_cut_directory_is_repaired() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = record(dir.path(), 50);
        let whole = std::fs::read(&path).expect("read");
        assert_eq!(repair_cut_segments(dir.path()).expect("scan"), 0);
        assert_eq!(std::fs::read(&path).expect("read"), whole, "untouched");
        std::fs::write(&path, &whole[..whole.len() / 2]).expect("cut");
        assert_eq!(repair_cut_segments(dir.path()).expect("scan"), 1);
        assert!(!is_cut(&std::fs::read(&path).expect("read")));
        assert!(!Path::new(&format!("{}.repairing", path.display())).exists());
    }
}
