//! What every stride gRPC service and client runs on, apart from the wire
//! contracts themselves (`stride-proto`) so that the contracts stay cheap to
//! depend on.
//!
//! # Layout
//! - [`serving_config`] — [`ServingConfig`]: token, TLS and the operations
//!   ports, flattened into the replay's and the learner's configs.
//! - [`front`] — [`ServiceFront`]: everything a service stands behind, built once.
//! - [`client`] — [`client::Authed`]: a channel with the token on every call;
//!   [`client::Blocking`]: a command's bounded blocking calls.
//! - [`auth`] — bearer tokens on writes, reads and weights; TLS for servers
//!   and clients; where a service may listen.
//! - [`serving`] — how every stride gRPC server stops (bounded grace).
//! - [`ops_ports`] — the plaintext Prometheus `/metrics` and health-only ports.
//! - [`reflection`] — gRPC server reflection, for `grpcurl list`.

pub mod auth;
pub mod client;
pub mod front;
pub mod ops_ports;
pub mod reflection;
pub mod serving;
pub mod serving_config;

pub use front::{FrontError, ServiceFront};
pub use serving_config::ServingConfig;
pub use tonic_health;
