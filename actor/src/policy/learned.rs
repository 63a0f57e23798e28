//! Acting with the learner's policy.
//!
//! A [`PolicyWatch`] subscribes to the learner's `WatchPolicy` stream on a
//! background thread and keeps the newest version; every [`LearnedPolicy`]
//! built from it switches to the newest version at the start of each episode,
//! so an episode is played by one version (evaluation returns are per version)
//! and no restart is needed when the learner publishes.
//!
//! # Layout
//! - [`PolicySource`] — supplies a policy with the learner's parameters.
//! - [`PolicyWatch`] — the subscription and the latest version.
//! - [`LearnedPolicy`] — a [`BehaviourPolicy`] over the watched version.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use parking_lot::Mutex;
use rand::RngCore;
use stride_learner::policy_weights::PolicyWeights;
use stride_learner::tanh_gaussian::standard_normal;
use stride_proto::pb::WatchPolicyRequest;
use stride_proto::pb::policy_service_client::PolicyServiceClient;
use tracing::{info, warn};

use crate::env::EnvSpec;
use crate::error::{ActorError, Result};
use crate::policy::BehaviourPolicy;

/// Supplies a behaviour policy built from a learner's parameters.
pub trait PolicySource: Send {
    /// A policy for `spec` acting with the newest parameters available.
    fn policy(&mut self, spec: &EnvSpec) -> Result<Box<dyn BehaviourPolicy>>;
}

type Latest = Arc<Mutex<Option<Arc<PolicyWeights>>>>;

/// The learner's newest policy version, kept current by a background thread.
#[derive(Debug)]
pub struct PolicyWatch {
    latest: Latest,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    deterministic: bool,
}

impl PolicyWatch {
    /// Subscribes to the learner at `addr` (reconnecting if it goes away).
    pub fn start(addr: &str, deterministic: bool) -> Result<Self> {
        let latest: Latest = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let (addr, shared, flag) = (addr.to_owned(), Arc::clone(&latest), Arc::clone(&stop));
        let thread = std::thread::Builder::new()
            .name("policy-watch".into())
            .spawn(move || {
                let runtime = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
                    Ok(r) => r,
                    Err(e) => return warn!(error = %e, "policy watch cannot start"),
                };
                runtime.block_on(watch_loop(addr, shared, flag));
            })
            .map_err(ActorError::Thread)?;
        Ok(Self { latest, stop, thread: Some(thread), deterministic })
    }

    /// Waits until a first version arrived; false on `timeout` or `shutdown`.
    pub fn wait_for_first(&self, timeout: Duration, shutdown: &AtomicBool) -> bool {
        let start = Instant::now();
        while self.latest.lock().is_none() {
            if shutdown.load(Ordering::Relaxed) || start.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        true
    }

    /// The newest version received.
    pub fn latest(&self) -> Option<Arc<PolicyWeights>> {
        self.latest.lock().clone()
    }
}

impl Drop for PolicyWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

async fn watch_loop(addr: String, latest: Latest, stop: Arc<AtomicBool>) {
    let mut after = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let mut client = match PolicyServiceClient::connect(addr.clone()).await {
            Ok(c) => c.max_decoding_message_size(64 << 20),
            Err(_) => {
                tokio::time::sleep(Duration::from_millis(200)).await;
                continue;
            }
        };
        let mut stream = match client.watch_policy(WatchPolicyRequest { after_version: after }).await {
            Ok(s) => s.into_inner(),
            Err(e) => {
                warn!(learner = %addr, error = %e, "watch refused; retrying");
                tokio::time::sleep(Duration::from_millis(500)).await;
                continue;
            }
        };
        loop {
            // Wake up regularly to notice `stop`.
            let next = tokio::time::timeout(Duration::from_millis(200), stream.message()).await;
            if stop.load(Ordering::Relaxed) {
                return;
            }
            match next {
                Err(_) => continue,
                Ok(Ok(Some(version))) => match PolicyWeights::from_safetensors(&version.safetensors) {
                    Ok(weights) => {
                        after = version.version;
                        info!(version = version.version, step = version.step, "policy version received");
                        *latest.lock() = Some(Arc::new(weights));
                    }
                    Err(e) => warn!(version = version.version, error = %e, "unusable policy version skipped"),
                },
                Ok(Ok(None)) | Ok(Err(_)) => break,
            }
        }
    }
}

impl PolicySource for PolicyWatch {
    fn policy(&mut self, spec: &EnvSpec) -> Result<Box<dyn BehaviourPolicy>> {
        Ok(Box::new(LearnedPolicy {
            latest: Arc::clone(&self.latest),
            current: None,
            deterministic: self.deterministic,
            dt: spec.dt,
            act_dim: spec.act_dim,
            eps: Vec::new(),
        }))
    }
}

/// Acts with the version that was newest when the episode started.
#[derive(Debug)]
pub struct LearnedPolicy {
    latest: Latest,
    current: Option<Arc<PolicyWeights>>,
    deterministic: bool,
    dt: f64,
    act_dim: usize,
    eps: Vec<f32>,
}

impl LearnedPolicy {
    /// The version acting now (0 before the first episode).
    pub fn version(&self) -> u64 {
        self.current.as_ref().map_or(0, |w| w.version)
    }
}

impl BehaviourPolicy for LearnedPolicy {
    fn reset(&mut self) {
        self.current = self.latest.lock().clone();
    }

    fn act(&mut self, obs: &[f32], rng: &mut dyn RngCore, action_out: &mut [f32]) -> Result<()> {
        if self.current.is_none() {
            self.reset();
        }
        let weights = self.current.as_ref().ok_or(ActorError::NeedsLearner)?;
        if !self.deterministic {
            self.eps.resize(self.act_dim, 0.0);
            // `&mut dyn RngCore` is itself a sized `Rng`.
            let mut rng = rng;
            standard_normal(&mut rng, &mut self.eps);
        }
        let action =
            weights.act(obs, self.dt, self.deterministic, &self.eps).map_err(|e| ActorError::Policy(e.to_string()))?;
        action_out.copy_from_slice(&action);
        Ok(())
    }

    fn version(&self) -> Option<u64> {
        Some(LearnedPolicy::version(self))
    }

    fn policy_step(&self) -> Option<u64> {
        self.current.as_ref().map(|w| w.step)
    }
}
