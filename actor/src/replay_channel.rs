//! An actor's channel to its replay, whichever transport: iceoryx2 on this
//! host or gRPC `Insert` to another. Rust actors ([`crate::run`]) and Python
//! actors (the `stride_actor._native` extension) open their channel here, so
//! both follow the one protocol of `docs/PROTOCOL.md`.
//!
//! # Layout
//! - [`Target`], [`ChannelSpec`] — where the chunks go and how long to wait.
//! - [`ReplayChannel`] — open, wait for the replay, publish, confirm at exit.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use stride_proto::ChunkView;

use crate::chunk_publisher::{ChunkPublisher, PublisherSettings, PublisherStats, SubscriberWait};
use crate::error::{ActorError, Result};
use crate::insert_publisher::InsertPublisher;

/// Where an actor's chunks go.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// A replay on this host, over iceoryx2.
    Shm {
        /// Prefix of the iceoryx2 service names, e.g. `stride/default`.
        service_prefix: String,
        /// Largest payload expected (floats); larger ones still work.
        max_payload_len: usize,
        /// Minimum gap between two "chunks ready" notifications.
        notify_interval: Duration,
    },
    /// A replay on another host, over gRPC `Insert`.
    Insert {
        /// `http://host:port` or `https://host:port`.
        addr: String,
        /// File with the bearer token the replay requires.
        token_file: Option<PathBuf>,
        /// PEM CA that signed the replay's certificate (`https://`).
        tls_ca: Option<PathBuf>,
    },
}

/// How to open a [`ReplayChannel`].
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelSpec {
    /// The publishing actor.
    pub actor_id: u32,
    /// Where the chunks go.
    pub target: Target,
    /// S4: how long a full backlog waits for confirmations before publishing
    /// fails; also how long [`ReplayChannel::wait_for_replay`] waits.
    pub confirm_timeout: Duration,
}

/// The bearer token in `path`, if one is given (the replay's and the learner's).
pub(crate) fn load_token(path: Option<&std::path::Path>) -> Result<Option<stride_service::auth::BearerToken>> {
    stride_service::auth::BearerToken::from_optional_file(path)
        .map_err(|e| ActorError::InvalidConfig { problems: vec![format!("token_file: {e}")] })
}

/// An open channel to the replay.
#[derive(Debug)]
pub enum ReplayChannel {
    /// iceoryx2.
    Shm(Box<ChunkPublisher>),
    /// gRPC `Insert`.
    Insert(Box<InsertPublisher>),
}

impl ReplayChannel {
    /// Opens the channel `spec` describes (an `Insert` channel connects lazily).
    pub fn open(spec: &ChannelSpec) -> Result<Self> {
        match &spec.target {
            Target::Shm { service_prefix, max_payload_len, notify_interval } => {
                let mut publisher = ChunkPublisher::new(&PublisherSettings {
                    actor_id: spec.actor_id,
                    service_prefix: service_prefix.clone(),
                    max_payload_len: *max_payload_len,
                    notify_interval: *notify_interval,
                })?;
                publisher.set_confirm_timeout(spec.confirm_timeout);
                Ok(Self::Shm(Box::new(publisher)))
            }
            Target::Insert { addr, token_file, tls_ca } => {
                let token = load_token(token_file.as_deref())?;
                let publisher = InsertPublisher::new(addr, spec.confirm_timeout, token, tls_ca.as_deref())?;
                Ok(Self::Insert(Box::new(publisher)))
            }
        }
    }

    /// What the channel reaches, for logs: the chunk service or the address.
    pub fn describe(&self) -> String {
        match self {
            Self::Shm(p) => p.names().chunks.clone(),
            Self::Insert(p) => p.addr().to_owned(),
        }
    }

    /// Waits until a replay is there to take chunks (iceoryx2: subscribed;
    /// `Insert` connects on the first call, so at once).
    pub fn wait_for_replay(&self, timeout: Duration, shutdown: &AtomicBool) -> Result<SubscriberWait> {
        match self {
            Self::Shm(p) => p.wait_for_subscriber(timeout, shutdown),
            Self::Insert(_) => Ok(SubscriberWait::Connected),
        }
    }

    /// Publishes one chunk (S3–S11); blocks while the backlog is full.
    pub fn publish(&mut self, chunk: &ChunkView<'_>) -> Result<()> {
        match self {
            Self::Shm(p) => p.publish(chunk),
            Self::Insert(p) => p.publish(chunk),
        }
    }

    /// S12: sends what is held and waits up to `timeout` (or until `shutdown`)
    /// for the confirmation of everything published; whether it came.
    pub fn confirm(&mut self, timeout: Duration, shutdown: &AtomicBool) -> Result<bool> {
        match self {
            Self::Shm(p) => p.wait_for_receipt(timeout, shutdown),
            Self::Insert(p) => p.flush(timeout, shutdown),
        }
    }

    /// Setting it makes a publish blocked on the replay give up with
    /// [`ActorError::Interrupted`].
    pub fn abort_flag(&self) -> Arc<AtomicBool> {
        match self {
            Self::Shm(p) => p.abort_flag(),
            Self::Insert(p) => p.abort_flag(),
        }
    }

    /// Chunks published so far.
    pub fn chunks(&self) -> u64 {
        match self {
            Self::Shm(p) => p.stats().chunks_sent,
            Self::Insert(p) => p.stats().chunks,
        }
    }

    /// Chunks no confirmation covers yet.
    pub fn unconfirmed(&self) -> u64 {
        match self {
            Self::Shm(p) => p.stats().unconfirmed,
            Self::Insert(p) => p.stats().unconfirmed,
        }
    }

    /// The iceoryx2 publisher's counters (iceoryx2 only).
    pub fn shm_stats(&self) -> Option<PublisherStats> {
        match self {
            Self::Shm(p) => Some(p.stats()),
            Self::Insert(_) => None,
        }
    }

    /// Sends a pending "chunks ready" notification (iceoryx2; nothing for `Insert`).
    pub fn flush_notify(&mut self) -> Result<()> {
        match self {
            Self::Shm(p) => p.flush_notify(),
            Self::Insert(_) => Ok(()),
        }
    }
}
