//! MCAP recording of every accepted chunk, in rolling segment files.
//!
//! Each accepted chunk is one protobuf `stride.v1.Chunk` message; the schema is
//! the binary FileDescriptorSet (encoding `protobuf`), so Foxglove and Python
//! `mcap-protobuf-support` decode it without stride. One channel per table, with
//! a topic that shows env and δt (`/stride/pendulum/dt_0.01`); channel metadata
//! carries the run id, env and δt. Writing happens on its own thread behind a
//! bounded queue: a slow disk slows ingest (and, by back-pressure, the actors)
//! instead of losing data.
//!
//! Durability: every recorded chunk gets a ticket (1, 2, 3, … in queue order).
//! The writer closes the current MCAP chunk and flushes the file to the OS
//! (`mcap::Writer::flush`) as soon as the queue runs empty, and at least every
//! `flush_ms` while it is busy, then publishes the last ticket written
//! ([`DurableMark`]). A chunk whose ticket is at or below that mark is in a
//! segment that a reader can open even after `kill -9` of the replay (its
//! bytes are in the page cache; with `fsync = true` they are also on the
//! disk, which survives a machine crash). Receipts and `Insert` replies
//! confirm only such chunks.
//!
//! # Layout
//! - [`Recorder`] — the queue and the writer thread.
//! - [`DurableMark`] — the last ticket flushed, and waiting for it.
//! - `SegmentWriter` — one open segment; rolls to the next at `segment_bytes`.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use parking_lot::{Condvar, Mutex};

use mcap::records::MessageHeader;
use prost::Message as _;
use stride_proto::pb;
use tracing::{info, warn};

use crate::config::RecordConfig;
use crate::error::{ReplayError, Result};
use crate::table::TableKey;

/// Chunks queued for the writer before ingest blocks.
const QUEUE_CHUNKS: usize = 4096;

/// Name of the MCAP metadata record that repeats an episode's record in a
/// segment its first chunk is not in; keys `actor_id`, `incarnation`,
/// `episode_id` (decimal) and `episode_record` (the record's JSON).
pub const EPISODE_METADATA: &str = "stride.episode";

/// What a finished recording wrote.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordStats {
    /// Segment files written.
    pub segments: Vec<PathBuf>,
    /// Messages written.
    pub messages: u64,
}

/// Tickets issued to recorded chunks and the last one flushed to the segment file.
#[derive(Debug, Default)]
pub struct DurableMark {
    issued: AtomicU64,
    flushed: AtomicU64,
    lock: Mutex<()>,
    changed: Condvar,
}

impl DurableMark {
    /// The ticket of the last chunk queued (0 before the first).
    pub fn last_issued(&self) -> u64 {
        self.issued.load(Ordering::Acquire)
    }

    /// Every ticket up to this one is flushed.
    pub fn flushed(&self) -> u64 {
        self.flushed.load(Ordering::Acquire)
    }

    /// Waits until `ticket` is flushed; false after `timeout`.
    pub fn wait(&self, ticket: u64, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let mut guard = self.lock.lock();
        while self.flushed() < ticket {
            if self.changed.wait_until(&mut guard, deadline).timed_out() {
                return self.flushed() >= ticket;
            }
        }
        true
    }

    fn set_flushed(&self, ticket: u64) {
        let _guard = self.lock.lock();
        self.flushed.store(ticket, Ordering::Release);
        self.changed.notify_all();
    }
}

/// Handle to the recording thread.
#[derive(Debug)]
pub struct Recorder {
    tx: Option<SyncSender<(u64, pb::Chunk)>>,
    thread: Option<JoinHandle<Result<RecordStats>>>,
    mark: Arc<DurableMark>,
}

impl Recorder {
    /// Starts recording into `config.dir`, files named `<run_id>-<index>.mcap`,
    /// as a lineage of its own.
    pub fn start(config: &RecordConfig, run_id: &str) -> Result<Self> {
        Self::start_in_lineage(config, run_id, run_id)
    }

    /// Starts recording as part of `lineage`: the run id of the first replay
    /// that recorded into this directory, which a replay resuming it adopts.
    /// `--load` keeps one sequence state per (lineage, actor), so a stream an
    /// actor sent across replay restarts reads back as the one stream the
    /// live replays held.
    pub fn start_in_lineage(config: &RecordConfig, run_id: &str, lineage: &str) -> Result<Self> {
        std::fs::create_dir_all(&config.dir)
            .map_err(|e| ReplayError::io(format!("creating record dir {}", config.dir.display()), e))?;
        let (tx, rx) = sync_channel(QUEUE_CHUNKS);
        let mark = Arc::new(DurableMark::default());
        let mut writer = SegmentWriter::new(config.clone(), run_id.to_owned(), lineage.to_owned(), Arc::clone(&mark));
        // Open the first segment now so a bad directory fails at start, not later.
        writer.open_segment()?;
        let thread = std::thread::Builder::new()
            .name("mcap-recorder".into())
            .spawn(move || writer.run(rx))
            .map_err(|e| ReplayError::io("spawning the recorder thread", e))?;
        Ok(Self { tx: Some(tx), thread: Some(thread), mark })
    }

    /// The durability mark of this recording.
    pub fn mark(&self) -> Arc<DurableMark> {
        Arc::clone(&self.mark)
    }

    /// Queues one accepted chunk (blocking while the queue is full); returns
    /// its ticket. Callers serialise their calls (the core holds a lock), so
    /// tickets follow queue order.
    pub fn record(&self, chunk: pb::Chunk) -> Result<u64> {
        let tx = self
            .tx
            .as_ref()
            .ok_or_else(|| ReplayError::Mcap { path: "-".into(), message: "recorder finished".into() })?;
        let ticket = self.mark.issued.load(Ordering::Acquire) + 1;
        tx.send((ticket, chunk))
            .map_err(|_| ReplayError::Mcap { path: "-".into(), message: "recorder thread stopped".into() })?;
        self.mark.issued.store(ticket, Ordering::Release);
        Ok(ticket)
    }

    /// Drains the queue, closes the last segment and reports what was written.
    pub fn finish(mut self) -> Result<RecordStats> {
        self.finish_inner()
    }

    fn finish_inner(&mut self) -> Result<RecordStats> {
        drop(self.tx.take());
        match self.thread.take() {
            Some(thread) => thread
                .join()
                .map_err(|_| ReplayError::Mcap { path: "-".into(), message: "recorder thread panicked".into() })?,
            None => Ok(RecordStats::default()),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.thread.is_some()
            && let Err(e) = self.finish_inner()
        {
            warn!(error = %e, "mcap recording did not finish cleanly");
        }
    }
}

struct SegmentWriter {
    config: RecordConfig,
    mark: Arc<DurableMark>,
    run_id: String,
    lineage: String,
    index: u32,
    current: Option<(PathBuf, mcap::Writer<BufWriter<File>>)>,
    schema_id: u16,
    channels: HashMap<(String, stride_proto::dt::Dt), u16>,
    bytes: u64,
    stats: RecordStats,
    /// A second handle on the open segment, for `fsync`.
    sync_handle: Option<File>,
    /// Per actor process (actor, incarnation): its open episode and that episode's record.
    records: HashMap<(u32, u64), (u64, Vec<u8>)>,
    /// Episodes (actor, incarnation, episode) whose record the open segment holds.
    records_here: std::collections::HashSet<(u32, u64, u64)>,
}

impl SegmentWriter {
    fn new(config: RecordConfig, run_id: String, lineage: String, mark: Arc<DurableMark>) -> Self {
        Self {
            config,
            mark,
            run_id,
            lineage,
            index: 0,
            current: None,
            schema_id: 0,
            channels: HashMap::new(),
            bytes: 0,
            stats: RecordStats::default(),
            sync_handle: None,
            records: HashMap::new(),
            records_here: std::collections::HashSet::new(),
        }
    }

    fn run(mut self, rx: Receiver<(u64, pb::Chunk)>) -> Result<RecordStats> {
        let mut buf = Vec::new();
        let flush_every = Duration::from_millis(self.config.flush_ms);
        // The last ticket written, and whether it is flushed yet.
        let (mut written, mut dirty, mut last_flush) = (0u64, false, Instant::now());
        loop {
            // Idle with unflushed chunks: flush now. Busy: at the latest every `flush_every`.
            let next = if dirty {
                match rx.try_recv() {
                    Ok(item) => Some(item),
                    Err(std::sync::mpsc::TryRecvError::Empty) => None,
                    Err(std::sync::mpsc::TryRecvError::Disconnected) => break,
                }
            } else {
                match rx.recv_timeout(Duration::from_secs(1)) {
                    Ok(item) => Some(item),
                    Err(RecvTimeoutError::Timeout) => continue,
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            };
            let Some((ticket, chunk)) = next else {
                self.flush(written)?;
                (dirty, last_flush) = (false, Instant::now());
                continue;
            };
            self.write(&chunk, &mut buf)?;
            (written, dirty) = (ticket, true);
            if last_flush.elapsed() >= flush_every {
                self.flush(written)?;
                (dirty, last_flush) = (false, Instant::now());
            }
        }
        self.close_segment()?;
        self.mark.set_flushed(written);
        info!(segments = self.stats.segments.len(), messages = self.stats.messages, "mcap recording finished");
        Ok(self.stats)
    }

    fn write(&mut self, chunk: &pb::Chunk, buf: &mut Vec<u8>) -> Result<()> {
        buf.clear();
        chunk.encode(buf).map_err(|e| ReplayError::Mcap { path: "-".into(), message: e.to_string() })?;
        if self.bytes >= self.config.segment_bytes {
            self.close_segment()?;
        }
        if self.current.is_none() {
            self.open_segment()?;
        }
        let channel_id = self.channel(chunk)?;
        self.episode_record(chunk)?;
        let now = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0);
        let header = MessageHeader { channel_id, sequence: chunk.sequence as u32, log_time: now, publish_time: now };
        let (path, writer) = self.current.as_mut().expect("opened above");
        writer
            .write_to_known_channel(&header, buf)
            .map_err(|e| ReplayError::Mcap { path: path.display().to_string(), message: e.to_string() })?;
        self.bytes += buf.len() as u64;
        self.stats.messages += 1;
        Ok(())
    }

    /// Keeps an episode's record from its first chunk, and writes it into a
    /// segment the episode continues in before its first chunk there.
    fn episode_record(&mut self, chunk: &pb::Chunk) -> Result<()> {
        let process = (chunk.actor_id, chunk.incarnation);
        let episode = (chunk.actor_id, chunk.incarnation, chunk.episode_id);
        if chunk.episode_start {
            if chunk.episode_record.is_empty() {
                self.records.remove(&process);
            } else {
                self.records.insert(process, (chunk.episode_id, chunk.episode_record.clone()));
                self.records_here.insert(episode);
            }
            return Ok(());
        }
        let Some((open, record)) = self.records.get(&process) else { return Ok(()) };
        if *open != chunk.episode_id || self.records_here.contains(&episode) {
            return Ok(());
        }
        let metadata = mcap::records::Metadata {
            name: EPISODE_METADATA.into(),
            metadata: BTreeMap::from([
                ("actor_id".to_string(), chunk.actor_id.to_string()),
                ("incarnation".to_string(), chunk.incarnation.to_string()),
                ("episode_id".to_string(), chunk.episode_id.to_string()),
                // Validated as JSON at ingest, so UTF-8.
                ("episode_record".to_string(), String::from_utf8_lossy(record).into_owned()),
            ]),
        };
        let (path, writer) = self.current.as_mut().expect("opened by write");
        writer
            .write_metadata(&metadata)
            .map_err(|e| ReplayError::Mcap { path: path.display().to_string(), message: e.to_string() })?;
        self.records_here.insert(episode);
        Ok(())
    }

    /// Closes the open MCAP chunk and hands the file's bytes to the OS (and
    /// the disk, with `fsync`), then marks `ticket` durable.
    fn flush(&mut self, ticket: u64) -> Result<()> {
        if let Some((path, writer)) = self.current.as_mut() {
            let err = |message: String| ReplayError::Mcap { path: path.display().to_string(), message };
            writer.flush().map_err(|e| err(e.to_string()))?;
            if self.config.fsync {
                // `mcap::Writer` owns the file; sync through the handle we keep.
                if let Some(file) = &self.sync_handle {
                    file.sync_data().map_err(|e| err(format!("fsync: {e}")))?;
                }
            }
        }
        self.mark.set_flushed(ticket);
        Ok(())
    }

    fn open_segment(&mut self) -> Result<()> {
        let path = self.config.dir.join(format!("{}-{:05}.mcap", self.run_id, self.index));
        self.index += 1;
        let file = File::create(&path).map_err(|e| ReplayError::io(format!("creating {}", path.display()), e))?;
        // An exclusive lock while the segment is written, so that another
        // process's `--load` never "repairs" (rewrites) a live segment
        // (`segment_repair`); released when the segment's handles close.
        if let Err(e) = file.try_lock() {
            warn!(path = %path.display(), error = %e, "could not lock the new segment; other processes cannot tell it is live");
        }
        self.sync_handle = file.try_clone().ok();
        let compression = match self.config.compression.as_str() {
            "zstd" => Some(mcap::Compression::Zstd),
            "lz4" => Some(mcap::Compression::Lz4),
            _ => None,
        };
        let mcap_err =
            |e: mcap::McapError| ReplayError::Mcap { path: path.display().to_string(), message: e.to_string() };
        let mut writer = mcap::WriteOptions::new()
            .compression(compression)
            .profile("")
            .library(concat!("stride ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        self.schema_id = writer
            .add_schema(stride_proto::CHUNK_MESSAGE_NAME, "protobuf", stride_proto::FILE_DESCRIPTOR_SET)
            .map_err(mcap_err)?;
        let metadata = mcap::records::Metadata {
            name: "stride".into(),
            metadata: BTreeMap::from([
                ("run_id".to_string(), self.run_id.clone()),
                ("lineage".to_string(), self.lineage.clone()),
            ]),
        };
        writer.write_metadata(&metadata).map_err(mcap_err)?;
        self.channels.clear();
        self.records_here.clear();
        self.bytes = 0;
        info!(path = %path.display(), "mcap segment opened");
        self.current = Some((path, writer));
        Ok(())
    }

    fn channel(&mut self, chunk: &pb::Chunk) -> Result<u16> {
        let key = (chunk.env_id.clone(), stride_proto::dt::Dt::new(chunk.dt));
        if let Some(&id) = self.channels.get(&key) {
            return Ok(id);
        }
        let (path, writer) = self.current.as_mut().expect("segment open");
        let topic = TableKey::new(&chunk.env_id, chunk.dt).topic();
        let metadata = BTreeMap::from([
            ("run_id".to_string(), self.run_id.clone()),
            ("lineage".to_string(), self.lineage.clone()),
            ("env_id".to_string(), chunk.env_id.clone()),
            ("dt".to_string(), chunk.dt.to_string()),
        ]);
        let id = writer
            .add_channel(self.schema_id, &topic, "protobuf", &metadata)
            .map_err(|e| ReplayError::Mcap { path: path.display().to_string(), message: e.to_string() })?;
        self.channels.insert(key, id);
        Ok(id)
    }

    fn close_segment(&mut self) -> Result<()> {
        if let Some((path, mut writer)) = self.current.take() {
            writer
                .finish()
                .map_err(|e| ReplayError::Mcap { path: path.display().to_string(), message: e.to_string() })?;
            info!(path = %path.display(), bytes = self.bytes, "mcap segment closed");
            self.stats.segments.push(path);
            self.sync_handle = None;
        }
        Ok(())
    }
}
