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
//! # Layout
//! - [`Recorder`] — the queue and the writer thread.
//! - `SegmentWriter` — one open segment; rolls to the next at `segment_bytes`.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::{SystemTime, UNIX_EPOCH};

use mcap::records::MessageHeader;
use prost::Message as _;
use stride_proto::pb;
use tracing::{info, warn};

use crate::config::RecordConfig;
use crate::error::{ReplayError, Result};
use crate::table::TableKey;

/// Chunks queued for the writer before ingest blocks.
const QUEUE_CHUNKS: usize = 4096;

/// What a finished recording wrote.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordStats {
    /// Segment files written.
    pub segments: Vec<PathBuf>,
    /// Messages written.
    pub messages: u64,
}

/// Handle to the recording thread.
#[derive(Debug)]
pub struct Recorder {
    tx: Option<SyncSender<pb::Chunk>>,
    thread: Option<JoinHandle<Result<RecordStats>>>,
}

impl Recorder {
    /// Starts recording into `config.dir`, files named `<run_id>-<index>.mcap`.
    pub fn start(config: &RecordConfig, run_id: &str) -> Result<Self> {
        std::fs::create_dir_all(&config.dir)
            .map_err(|e| ReplayError::io(format!("creating record dir {}", config.dir.display()), e))?;
        let (tx, rx) = sync_channel(QUEUE_CHUNKS);
        let mut writer = SegmentWriter::new(config.clone(), run_id.to_owned());
        // Open the first segment now so a bad directory fails at start, not later.
        writer.open_segment()?;
        let thread = std::thread::Builder::new()
            .name("mcap-recorder".into())
            .spawn(move || writer.run(rx))
            .map_err(|e| ReplayError::io("spawning the recorder thread", e))?;
        Ok(Self { tx: Some(tx), thread: Some(thread) })
    }

    /// Queues one accepted chunk; blocks while the queue is full.
    pub fn record(&self, chunk: pb::Chunk) -> Result<()> {
        let tx = self
            .tx
            .as_ref()
            .ok_or_else(|| ReplayError::Mcap { path: "-".into(), message: "recorder finished".into() })?;
        tx.send(chunk).map_err(|_| ReplayError::Mcap { path: "-".into(), message: "recorder thread stopped".into() })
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
    run_id: String,
    index: u32,
    current: Option<(PathBuf, mcap::Writer<BufWriter<File>>)>,
    schema_id: u16,
    channels: HashMap<(String, u64), u16>,
    bytes: u64,
    stats: RecordStats,
}

impl SegmentWriter {
    fn new(config: RecordConfig, run_id: String) -> Self {
        Self {
            config,
            run_id,
            index: 0,
            current: None,
            schema_id: 0,
            channels: HashMap::new(),
            bytes: 0,
            stats: RecordStats::default(),
        }
    }

    fn run(mut self, rx: Receiver<pb::Chunk>) -> Result<RecordStats> {
        let mut buf = Vec::new();
        while let Ok(chunk) = rx.recv() {
            buf.clear();
            chunk.encode(&mut buf).map_err(|e| ReplayError::Mcap { path: "-".into(), message: e.to_string() })?;
            if self.bytes >= self.config.segment_bytes {
                self.close_segment()?;
            }
            if self.current.is_none() {
                self.open_segment()?;
            }
            let channel_id = self.channel(&chunk)?;
            let now = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0);
            let header =
                MessageHeader { channel_id, sequence: chunk.sequence as u32, log_time: now, publish_time: now };
            let (path, writer) = self.current.as_mut().expect("opened above");
            writer
                .write_to_known_channel(&header, &buf)
                .map_err(|e| ReplayError::Mcap { path: path.display().to_string(), message: e.to_string() })?;
            self.bytes += buf.len() as u64;
            self.stats.messages += 1;
        }
        self.close_segment()?;
        info!(segments = self.stats.segments.len(), messages = self.stats.messages, "mcap recording finished");
        Ok(self.stats)
    }

    fn open_segment(&mut self) -> Result<()> {
        let path = self.config.dir.join(format!("{}-{:05}.mcap", self.run_id, self.index));
        self.index += 1;
        let file = File::create(&path).map_err(|e| ReplayError::io(format!("creating {}", path.display()), e))?;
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
            metadata: BTreeMap::from([("run_id".to_string(), self.run_id.clone())]),
        };
        writer.write_metadata(&metadata).map_err(mcap_err)?;
        self.channels.clear();
        self.bytes = 0;
        info!(path = %path.display(), "mcap segment opened");
        self.current = Some((path, writer));
        Ok(())
    }

    fn channel(&mut self, chunk: &pb::Chunk) -> Result<u16> {
        let key = (chunk.env_id.clone(), chunk.dt.to_bits());
        if let Some(&id) = self.channels.get(&key) {
            return Ok(id);
        }
        let (path, writer) = self.current.as_mut().expect("segment open");
        let topic = TableKey { env_id: chunk.env_id.clone(), dt: chunk.dt }.topic();
        let metadata = BTreeMap::from([
            ("run_id".to_string(), self.run_id.clone()),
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
        }
        Ok(())
    }
}
