//! The iceoryx2 services that carry chunks from actors to the replay.
//!
//! Every party opens the services through these functions so that all of them
//! request the same QoS: iceoryx2 refuses to open a service whose settings differ
//! from the creator's, and the defaults (2 publishers, subscriber buffer 2, safe
//! overflow on) would lose data. Here: many publishers, overflow off, and
//! publishers retry until delivered (back-pressure instead of dropping).
//!
//! # Layout
//! - [`ChannelNames`] — service names under one prefix (tests use a unique prefix).
//! - [`open_chunk_service`] — publish-subscribe `[f32]` with [`ChunkHeader`].
//! - [`open_ready_event`] — the event actors notify after publishing, so the
//!   replay sleeps instead of polling.
//! - [`open_ack_service`] — receipts from the replay back to the actors: an actor
//!   exits only once its last chunk is consumed (iceoryx2 discards samples that
//!   a subscriber never opened when their publisher goes away).

use iceoryx2::node::Node;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::chunk_layout::{ChunkAck, ChunkHeader};

/// Most actors (publishers) one replay can serve.
pub const MAX_PUBLISHERS: usize = 64;
/// Subscribers: the replay plus monitors and benchmarks.
pub const MAX_SUBSCRIBERS: usize = 4;
/// Chunks queued per publisher-subscriber pair before back-pressure.
pub const SUBSCRIBER_BUFFER: usize = 64;
/// Nodes that may hold the services.
pub const MAX_NODES: usize = MAX_PUBLISHERS + MAX_SUBSCRIBERS + 8;

/// The publish-subscribe service type for chunks.
pub type ChunkService = publish_subscribe::PortFactory<ipc::Service, [f32], ChunkHeader>;
/// The publish-subscribe service type for receipts.
pub type AckService = publish_subscribe::PortFactory<ipc::Service, ChunkAck, ()>;
/// The event service type for "chunks ready".
pub type ReadyEvent = event::PortFactory<ipc::Service>;

/// Service names of one stride data plane.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelNames {
    /// Pub-sub service carrying chunks.
    pub chunks: String,
    /// Event service signalling new chunks.
    pub ready: String,
    /// Pub-sub service carrying receipts back to actors.
    pub acks: String,
}

impl ChannelNames {
    /// Names under `prefix`, e.g. `stride/default`.
    pub fn new(prefix: &str) -> Self {
        Self {
            chunks: format!("{prefix}/chunks"),
            ready: format!("{prefix}/chunks_ready"),
            acks: format!("{prefix}/chunk_acks"),
        }
    }
}

/// Errors opening the chunk services.
#[derive(Debug, thiserror::Error)]
pub enum ChannelError {
    /// The service name is not a valid iceoryx2 name.
    #[error("invalid iceoryx2 service name `{name}`: {source}")]
    Name {
        /// The name.
        name: String,
        /// iceoryx2's error.
        #[source]
        source: iceoryx2::service::service_name::ServiceNameError,
    },
    /// iceoryx2 refused to open or create the service.
    #[error("cannot open iceoryx2 service `{name}`: {source}")]
    Open {
        /// The name.
        name: String,
        /// iceoryx2's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

fn service_name(name: &str) -> Result<ServiceName, ChannelError> {
    ServiceName::new(name).map_err(|source| ChannelError::Name { name: name.into(), source })
}

/// Opens (or creates) the chunk publish-subscribe service with the zero-loss QoS.
pub fn open_chunk_service(node: &Node<ipc::Service>, names: &ChannelNames) -> Result<ChunkService, ChannelError> {
    node.service_builder(&service_name(&names.chunks)?)
        .publish_subscribe::<[f32]>()
        .user_header::<ChunkHeader>()
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        .history_size(0)
        .enable_safe_overflow(false)
        .open_or_create()
        .map_err(|e| ChannelError::Open { name: names.chunks.clone(), source: Box::new(e) })
}

/// Opens (or creates) the "chunks ready" event service.
pub fn open_ready_event(node: &Node<ipc::Service>, names: &ChannelNames) -> Result<ReadyEvent, ChannelError> {
    node.service_builder(&service_name(&names.ready)?)
        .event()
        .max_notifiers(MAX_PUBLISHERS)
        .max_listeners(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| ChannelError::Open { name: names.ready.clone(), source: Box::new(e) })
}

/// Receipts kept per actor subscriber; only the newest matters, so the oldest
/// are overwritten (safe overflow on) and the replay never blocks on a slow actor.
pub const ACK_BUFFER: usize = 8;

/// Opens (or creates) the receipt service: one publisher (the replay), one
/// subscriber per actor.
pub fn open_ack_service(node: &Node<ipc::Service>, names: &ChannelNames) -> Result<AckService, ChannelError> {
    node.service_builder(&service_name(&names.acks)?)
        .publish_subscribe::<ChunkAck>()
        .max_publishers(MAX_SUBSCRIBERS)
        .max_subscribers(MAX_PUBLISHERS)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(ACK_BUFFER)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| ChannelError::Open { name: names.acks.clone(), source: Box::new(e) })
}
