//! What every stride gRPC service and client runs on, apart from the wire
//! contracts themselves (`stride-proto`) so that the contracts stay cheap to
//! depend on.
//!
//! # Layout
//! - [`auth`] — bearer tokens on writes, reads and weights; TLS for servers
//!   and clients; where a service may listen.
//! - [`serving`] — how every stride gRPC server stops (bounded grace).
//! - [`ops_ports`] — the plaintext Prometheus `/metrics` and health-only ports.
//! - [`reflection`] — gRPC server reflection, for `grpcurl list`.

pub mod auth;
pub mod ops_ports;
pub mod reflection;
pub mod serving;

pub use tonic_health;
