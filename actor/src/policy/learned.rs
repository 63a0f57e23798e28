//! Acting with the learner's policy.
//!
//! A [`PolicyWatch`] subscribes to the learner's `WatchPolicy` stream on a
//! background thread and keeps the newest version; every [`LearnedPolicy`]
//! built from it switches to the newest version at the start of each episode,
//! so an episode is played by one version (evaluation returns are per version)
//! and no restart is needed when the learner publishes.
//!
//! The learner serves version 0 (the untrained policy) as soon as it has found
//! its tables, but that can take as long as the replay needs to fill up. So an
//! actor waits for the first version for as long as the learner is alive
//! (its stream is open or its gRPC health check answers), says what it waits
//! for, and gives up only on a learner that has not answered for
//! `give_up_after`.
//!
//! An evaluator reports each version it has finished playing
//! ([`PolicyWatch::report_played`], the `ReportPlayed` RPC, sent by the watch
//! thread), so a learner that holds for its evaluators can publish the next.
//!
//! # Layout
//! - [`PolicySource`] — supplies a policy with the learner's parameters.
//! - [`PolicyWatch`] — the subscription, the latest version and the learner's liveness.
//! - [`PolicyFile`] — one policy from a safetensors file (a saved or converted policy).
//! - [`LearnedPolicy`] — a [`BehaviourPolicy`] over the watched version.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use parking_lot::Mutex;
use rand::RngCore;
use stride_policy::tanh_gaussian::standard_normal;
use stride_policy::weights::PolicyWeights;
use stride_proto::pb::policy_service_client::PolicyServiceClient;
use stride_proto::pb::{ReportPlayedRequest, WatchPolicyRequest};
use stride_proto::tonic::transport::Channel;
use stride_service::tonic_health::pb::health_check_response::ServingStatus;
use stride_service::tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
use tracing::{debug, info, warn};

use crate::env::EnvSpec;
use crate::error::{ActorError, Result};
use crate::policy::BehaviourPolicy;

/// How often the learner's health is checked while its stream is quiet.
const HEALTH_EVERY: Duration = Duration::from_secs(2);
/// Bound on one connection attempt or health check.
const CALL_TIMEOUT: Duration = Duration::from_secs(2);
/// When a waiting actor first says what it waits for, and how often after that.
const WAITING_FIRST_LOG: Duration = Duration::from_secs(2);
const WAITING_LOG_EVERY: Duration = Duration::from_secs(10);
/// The gRPC health service name of the learner's policy service.
const POLICY_SERVICE: &str = "stride.v1.PolicyService";

/// Supplies a behaviour policy built from a learner's parameters.
pub trait PolicySource: Send {
    /// A policy for `spec` acting with the newest parameters available.
    fn policy(&mut self, spec: &EnvSpec) -> Result<Box<dyn BehaviourPolicy>>;
}

type Latest = Arc<Mutex<Option<Arc<PolicyWeights>>>>;

/// When the learner last answered, and why it did not since.
#[derive(Debug)]
struct Liveness {
    last_answer: Instant,
    connected: bool,
    last_error: Option<String>,
}

impl Liveness {
    fn answered(&mut self) {
        self.last_answer = Instant::now();
        self.connected = true;
        self.last_error = None;
    }

    fn failed(&mut self, error: String) {
        self.connected = false;
        self.last_error = Some(error);
    }
}

/// The learner's newest policy version, kept current by a background thread.
#[derive(Debug)]
pub struct PolicyWatch {
    addr: String,
    latest: Latest,
    liveness: Arc<Mutex<Liveness>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    deterministic: bool,
    reports: tokio::sync::mpsc::UnboundedSender<Played>,
}

/// An evaluator's report that it played a version.
#[derive(Debug, Clone, Copy)]
struct Played {
    actor_id: u32,
    version: u64,
}

impl PolicyWatch {
    /// Subscribes to the learner at `addr` (reconnecting if it goes away).
    pub fn start(
        addr: &str,
        deterministic: bool,
        token: Option<stride_service::auth::BearerToken>,
        tls_ca: Option<std::path::PathBuf>,
    ) -> Result<Self> {
        let latest: Latest = Arc::new(Mutex::new(None));
        let liveness =
            Arc::new(Mutex::new(Liveness { last_answer: Instant::now(), connected: false, last_error: None }));
        let stop = Arc::new(AtomicBool::new(false));
        let shared = Shared {
            addr: addr.to_owned(),
            latest: Arc::clone(&latest),
            liveness: Arc::clone(&liveness),
            token,
            tls_ca,
        };
        let flag = Arc::clone(&stop);
        let (reports, pending) = tokio::sync::mpsc::unbounded_channel();
        let thread = std::thread::Builder::new()
            .name("policy-watch".into())
            .spawn(move || {
                let runtime = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
                    Ok(r) => r,
                    Err(e) => {
                        shared.liveness.lock().failed(format!("policy watch cannot start: {e}"));
                        return warn!(error = %e, "policy watch cannot start");
                    }
                };
                runtime.block_on(watch_loop(shared, flag, pending));
            })
            .map_err(ActorError::Thread)?;
        Ok(Self { addr: addr.to_owned(), latest, liveness, stop, thread: Some(thread), deterministic, reports })
    }

    /// Tells the learner that evaluator `actor_id` has played `version`
    /// (sent by the watch thread; a learner that does not hold ignores it).
    pub fn report_played(&self, actor_id: u32, version: u64) {
        // The receiver lives as long as the watch thread, which lives as long as `self`.
        let _ = self.reports.send(Played { actor_id, version });
    }

    /// Waits until a first version arrived: `Ok(true)` then, `Ok(false)` on
    /// `shutdown`. Waits as long as the learner answers; an error once it has
    /// not answered for `give_up_after`.
    pub fn wait_for_first(&self, give_up_after: Duration, shutdown: &AtomicBool) -> Result<bool> {
        let waited = self.wait_for_first_until(give_up_after, shutdown, Instant::now(), None)?;
        Ok(waited.unwrap_or(false))
    }

    /// [`Self::wait_for_first`] in slices: `Ok(None)` once `deadline` passes
    /// with no version yet (the caller may look at signals and call again,
    /// passing the same `start`, which only times the log lines; the give-up is
    /// the learner's silence, not the wait).
    pub fn wait_for_first_until(
        &self,
        give_up_after: Duration,
        shutdown: &AtomicBool,
        start: Instant,
        deadline: Option<Instant>,
    ) -> Result<Option<bool>> {
        let mut next_log = start + WAITING_FIRST_LOG;
        if start.elapsed() > WAITING_FIRST_LOG {
            // A later slice: the next line at the next multiple of the period.
            let periods = (start.elapsed() - WAITING_FIRST_LOG).as_secs() / WAITING_LOG_EVERY.as_secs().max(1) + 1;
            next_log = start + WAITING_FIRST_LOG + WAITING_LOG_EVERY * u32::try_from(periods).unwrap_or(u32::MAX);
        }
        while self.latest.lock().is_none() {
            if shutdown.load(Ordering::Relaxed) {
                return Ok(Some(false));
            }
            if deadline.is_some_and(|d| Instant::now() >= d) {
                return Ok(None);
            }
            {
                let live = self.liveness.lock();
                let silent = live.last_answer.elapsed();
                let reason = live.last_error.clone().unwrap_or_else(|| "no answer yet".into());
                if !live.connected && silent >= give_up_after {
                    return Err(ActorError::LearnerUnreachable { learner: self.addr.clone(), silent, reason });
                }
                if Instant::now() >= next_log {
                    next_log = Instant::now() + WAITING_LOG_EVERY;
                    let waited_seconds = start.elapsed().as_secs();
                    if live.connected {
                        info!(learner = %self.addr, waited_seconds, "waiting for the learner's first policy version (it answers health checks; it publishes version 0 once it has found its tables)");
                    } else {
                        warn!(learner = %self.addr, waited_seconds, silent_seconds = silent.as_secs(), %reason, give_up_after_seconds = give_up_after.as_secs(), "waiting for the learner's first policy version; the learner does not answer");
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(Some(true))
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

/// What the watch thread shares with the actor.
struct Shared {
    addr: String,
    latest: Latest,
    liveness: Arc<Mutex<Liveness>>,
    token: Option<stride_service::auth::BearerToken>,
    tls_ca: Option<std::path::PathBuf>,
}

async fn connect(addr: &str, tls_ca: Option<&std::path::Path>) -> std::result::Result<Channel, String> {
    let endpoint = stride_service::auth::client_endpoint(addr, tls_ca).map_err(|e| format!("learner address: {e}"))?;
    endpoint.connect_timeout(CALL_TIMEOUT).connect().await.map_err(|e| format!("connect: {e}"))
}

/// Whether the learner's health service reports its policy service serving.
async fn healthy(health: &mut HealthClient<Channel>) -> std::result::Result<(), String> {
    let request = HealthCheckRequest { service: POLICY_SERVICE.into() };
    match tokio::time::timeout(CALL_TIMEOUT, health.check(request)).await {
        Err(_) => Err(format!("health check: no answer within {CALL_TIMEOUT:?}")),
        Ok(Err(status)) => Err(format!("health check: {status}")),
        Ok(Ok(r)) if r.get_ref().status == ServingStatus::Serving as i32 => Ok(()),
        Ok(Ok(r)) => Err(format!("health check: status {}", r.get_ref().status)),
    }
}

/// Sends one played report; `false` if it should be sent again on the next
/// connection (the learner was unreachable), `true` once answered either way.
async fn send_played(client: &mut PolicyServiceClient<stride_service::client::Authed>, played: Played) -> bool {
    let request = ReportPlayedRequest { actor_id: played.actor_id, version: played.version };
    match tokio::time::timeout(CALL_TIMEOUT, client.report_played(request)).await {
        Ok(Ok(r)) => {
            debug!(version = played.version, evaluators = r.get_ref().evaluators, "played report sent");
            true
        }
        // A learner from before `ReportPlayed` does not hold: nothing to tell it.
        Ok(Err(status)) if status.code() == stride_proto::tonic::Code::Unimplemented => true,
        Ok(Err(status)) if status.code() == stride_proto::tonic::Code::InvalidArgument => {
            warn!(version = played.version, %status, "played report refused");
            true
        }
        Ok(Err(status)) => {
            debug!(version = played.version, %status, "played report failed; sent again after reconnecting");
            false
        }
        Err(_) => false,
    }
}

async fn watch_loop(shared: Shared, stop: Arc<AtomicBool>, mut reports: tokio::sync::mpsc::UnboundedReceiver<Played>) {
    // `None` asks for the current version (0 included); after a reconnect,
    // only versions newer than the last one received.
    let mut after: Option<u64> = None;
    // A report the learner has not answered yet (it was unreachable).
    let mut unsent: Option<Played> = None;
    while !stop.load(Ordering::Relaxed) {
        let channel = match connect(&shared.addr, shared.tls_ca.as_deref()).await {
            Ok(c) => c,
            Err(e) => {
                debug!(learner = %shared.addr, error = %e, "learner not reachable; retrying");
                shared.liveness.lock().failed(e);
                tokio::time::sleep(Duration::from_millis(200)).await;
                continue;
            }
        };
        let mut client =
            PolicyServiceClient::new(stride_service::client::authed(channel.clone(), shared.token.clone()))
                .max_decoding_message_size(stride_proto::MAX_MESSAGE_BYTES);
        let mut health = HealthClient::new(channel);
        let request = stride_proto::tonic::Request::new(WatchPolicyRequest { after_version: after });
        let mut stream = match client.watch_policy(request).await {
            Ok(s) => s.into_inner(),
            Err(e) => {
                warn!(learner = %shared.addr, error = %e, "watch refused; retrying");
                shared.liveness.lock().failed(format!("watch refused: {e}"));
                tokio::time::sleep(Duration::from_millis(500)).await;
                continue;
            }
        };
        shared.liveness.lock().answered();
        if let Some(played) = unsent.take()
            && !send_played(&mut client, played).await
        {
            unsent = Some(played);
        }
        let mut last_check = Instant::now();
        loop {
            // Wake up regularly to notice `stop` and to check on a quiet
            // learner; send played reports as they come.
            let next = tokio::select! {
                played = reports.recv() => {
                    let Some(played) = played else { return };
                    if !send_played(&mut client, played).await {
                        unsent = Some(played);
                    }
                    continue;
                }
                next = tokio::time::timeout(Duration::from_millis(200), stream.message()) => next,
            };
            if stop.load(Ordering::Relaxed) {
                return;
            }
            match next {
                Err(_) => {
                    if last_check.elapsed() >= HEALTH_EVERY {
                        last_check = Instant::now();
                        match healthy(&mut health).await {
                            Ok(()) => shared.liveness.lock().answered(),
                            Err(e) => shared.liveness.lock().failed(e),
                        }
                    }
                }
                Ok(Ok(Some(version))) => {
                    shared.liveness.lock().answered();
                    match PolicyWeights::from_safetensors(&version.safetensors) {
                        Ok(weights) => {
                            after = Some(version.version);
                            info!(version = version.version, step = version.step, "policy version received");
                            *shared.latest.lock() = Some(Arc::new(weights));
                        }
                        Err(e) => warn!(version = version.version, error = %e, "unusable policy version skipped"),
                    }
                }
                Ok(Ok(None)) => {
                    shared.liveness.lock().failed("the watch stream ended".into());
                    break;
                }
                Ok(Err(status)) => {
                    shared.liveness.lock().failed(format!("watch stream: {status}"));
                    break;
                }
            }
        }
    }
}

/// One policy read from a safetensors file, for the whole run (its version
/// is the file's).
#[derive(Debug)]
pub struct PolicyFile {
    latest: Latest,
    deterministic: bool,
}

impl PolicyFile {
    /// Reads and checks the policy at `path`.
    pub fn open(path: &std::path::Path, deterministic: bool) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| ActorError::InvalidConfig {
            problems: vec![format!("policy.weights: reading {}: {e}", path.display())],
        })?;
        let weights = PolicyWeights::from_safetensors(&bytes).map_err(|e| ActorError::InvalidConfig {
            problems: vec![format!("policy.weights: {}: {e}", path.display())],
        })?;
        Ok(Self { latest: Arc::new(Mutex::new(Some(Arc::new(weights)))), deterministic })
    }
}

impl PolicySource for PolicyFile {
    fn policy(&mut self, spec: &EnvSpec) -> Result<Box<dyn BehaviourPolicy>> {
        Ok(Box::new(LearnedPolicy::over(&self.latest, self.deterministic, spec)))
    }
}

impl PolicySource for PolicyWatch {
    fn policy(&mut self, spec: &EnvSpec) -> Result<Box<dyn BehaviourPolicy>> {
        Ok(Box::new(LearnedPolicy::over(&self.latest, self.deterministic, spec)))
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
    /// A policy acting with whatever `latest` holds at each episode start.
    fn over(latest: &Latest, deterministic: bool, spec: &EnvSpec) -> Self {
        Self {
            latest: Arc::clone(latest),
            current: None,
            deterministic,
            dt: spec.dt,
            act_dim: spec.act_dim,
            eps: Vec::new(),
        }
    }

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
