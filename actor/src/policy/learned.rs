//! The seam for a learned behaviour policy.
//!
//! Actors will eventually act with the learner's current policy (the paper's
//! data came from trained agents, and online fine-tuning needs it). Where the
//! weights come from — a file the learner writes, an RPC, shared memory — is the
//! next issue's decision; the actor only needs something that turns an
//! [`EnvSpec`] into a [`BehaviourPolicy`]. Until such a source exists the
//! config kind `learned` fails validation instead of silently acting randomly.
//!
//! # Layout
//! - [`PolicySource`] — supplies a policy with the learner's parameters.

use crate::env::EnvSpec;
use crate::error::Result;
use crate::policy::BehaviourPolicy;

/// Supplies a behaviour policy built from a learner's parameters.
pub trait PolicySource: Send {
    /// A policy for `spec` acting with the newest parameters available.
    fn policy(&mut self, spec: &EnvSpec) -> Result<Box<dyn BehaviourPolicy>>;
}
