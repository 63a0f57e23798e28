//! Actors: an environment at one control frequency, a behaviour policy, and the
//! trajectory chunks they produce, published zero-copy over iceoryx2 to the replay.
//!
//! An actor process runs one environment at one control period δt (the paper
//! collects pendulum data at δt = 0.02, 0.01 and 0.005 s), chooses actions with a
//! behaviour policy, cuts the steps into chunks in the layout of
//! [`stride_proto::chunk_layout`] and publishes them to the replay with
//! back-pressure instead of loss. The binary (`stride actor`) parses a config and
//! calls [`run`] with its shutdown flag.
//!
//! # Layout
//! - [`config`] — [`ActorConfig`], the serde settings, and their validation.
//! - [`actor`] — [`run`] (over iceoryx2, or `Insert` with `replay` set) and
//!   [`collect`] (the loop, any [`ChunkSink`]).
//! - [`env`] — the [`Env`] trait; [`pendulum`] — Gym's Pendulum-v1 at any δt.
//! - [`episode`] — [`TimeLimit`]: truncation, as opposed to terminal states.
//! - [`policy`] — [`BehaviourPolicy`]: scripted expert, random, noise, the learned seam.
//! - [`chunk_builder`] — steps to chunks.
//! - [`provenance`] — the episode records every episode's first chunk carries;
//!   [`resimulate`] — a recorded episode played again from its record.
//! - [`sender`] — the zero-loss protocol (`docs/PROTOCOL.md`) as a state
//!   machine free of I/O, driven by its two transports: [`chunk_publisher`]
//!   (iceoryx2) and [`insert_publisher`] (a replay on another host over gRPC
//!   `Insert`); [`replay_channel`] — either, as one channel (Rust and Python actors).
//! - [`python`] — actors in Python (`actor/python`): any Gymnasium env, run
//!   as a `stride_actor` process from the same config.
//! - [`error`] — [`ActorError`] and [`Result`].

pub mod actor;
pub mod chunk_builder;
pub mod chunk_publisher;
pub mod config;
pub mod env;
pub mod episode;
pub mod error;
pub mod insert_publisher;
pub mod pendulum;
pub mod policy;
pub mod provenance;
pub mod python;
pub mod replay_channel;
pub mod resimulate;
pub mod sender;

pub use actor::{ActorReport, ChunkSink, StopReason, build_env, collect, run};
pub use chunk_builder::ChunkBuilder;
pub use chunk_publisher::{ChunkPublisher, PublisherSettings, PublisherStats, SubscriberWait};
pub use config::{ActorConfig, EnvConfig, EnvName};
pub use env::{Env, EnvSpec, StepResult};
pub use episode::{EpisodeEnd, EpisodeLength, TimeLimit};
pub use error::{ActorError, Result};
pub use pendulum::{Pendulum, PendulumReward};
pub use policy::{BehaviourPolicy, PolicyConfig, PolicyKind, PolicySource};
pub use replay_channel::{ChannelSpec, ReplayChannel, Target};
