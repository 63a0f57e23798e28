//! The episode records an actor writes: what made each episode and how to
//! make it again (`stride_proto::episode_record`, the schema in
//! docs/DATA_PLANE.md).
//!
//! The [`Source`] part is the same for every episode of a process (stride's
//! version and commit, the actor, the env's provenance, the behaviour, the
//! config as it ran); the [`EpisodeStart`] part is each episode's reset.
//! Python actors build theirs through the extension with the same functions.
//!
//! # Layout
//! - [`STRIDE_VERSION`], [`STRIDE_COMMIT`] — what built this binary.
//! - [`behaviour`] — a policy config as the record's behaviour.
//! - [`source`] — the source of a Rust actor's episodes.

use stride_proto::episode_record::{Behaviour, EnvProvenance, Source};

use crate::config::ActorConfig;
use crate::error::Result;
use crate::policy::{PolicyConfig, PolicyKind};

/// stride's version (the workspace's Cargo version).
pub const STRIDE_VERSION: &str = env!("CARGO_PKG_VERSION");
/// The git commit this crate was built from (`build.rs`), `unknown` outside a checkout.
pub const STRIDE_COMMIT: &str = env!("STRIDE_COMMIT");

/// The behaviour a Rust actor's policy config describes.
pub fn behaviour(policy: &PolicyConfig) -> Behaviour {
    let kind = match policy.kind {
        PolicyKind::Scripted => "scripted",
        PolicyKind::Random => "random",
        PolicyKind::Learned => "learned",
    };
    let settings = serde_json::to_value(policy).unwrap_or_else(|_| serde_json::json!({}));
    Behaviour { kind: kind.into(), settings }
}

/// The source of every episode of a Rust actor run by `config` on an env
/// described by `env`.
pub fn source(config: &ActorConfig, env: EnvProvenance) -> Result<Source> {
    Ok(Source {
        stride_version: STRIDE_VERSION.into(),
        stride_commit: STRIDE_COMMIT.into(),
        actor_id: config.actor_id,
        env,
        behaviour: behaviour(&config.policy),
        actor_config: config.to_toml()?,
    })
}
