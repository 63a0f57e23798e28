//! `stride_actor._native`: Python actors publish through the Rust actor client.
//!
//! A Python actor (`actor/python/stride_actor`) keeps what is Python's — the
//! Gymnasium env, the behaviour noise, the episode loop — and hands each
//! chunk to a [`Publisher`] of this module; a learned behaviour acts through
//! a [`LearnedPolicy`]. The publisher owns a
//! [`stride_actor::ReplayChannel`] (iceoryx2 or gRPC `Insert`, TLS, token): the
//! sender core and transports of `docs/PROTOCOL.md`, the same code the Rust
//! actors run, so the protocol exists once.
//!
//! iceoryx2 ports must stay on the thread that made them, and a publish may
//! block (back-pressure, re-sends), so the channel lives on a thread of its
//! own: Python's calls send it commands and wait for replies with the GIL
//! released, so the actor's other Python threads (the policy follower, the
//! parent watch) keep running. A publish is queued (a queue of one chunk:
//! back-pressure still reaches the env), and an error it met is raised by the
//! next call.
//!
//! # Layout
//! - [`Publisher`] — `shm(…)`, `insert(…)`, `wait_for_replay`, `begin`,
//!   `set_episode_record`, `step`, `flush`, `publish`, `confirm`, `abort`,
//!   `chunks`, `unconfirmed`.
//! - [`LearnedPolicy`] — `watch(…)` (the learner's versions) or `file(…)`,
//!   `wait_first`, `begin_episode`, `act`: the Rust forward pass.
//! - Exceptions: `ActorError` and its kinds `InvalidConfig`, `NoReplay`,
//!   `Interrupted`, `Unconfirmed`, `Refused`.
//! - `check_endpoint` — an address and its CA, by the Rust clients' rule.
//! - `load_config`, `default_config`, `config_toml`, `DEFAULT_EPISODE_SECONDS` —
//!   the actor config, parsed, defaulted and validated by Rust (one set of
//!   defaults), and as the TOML an episode record keeps.
//! - `PROCESS_INCARNATION`, `CHUNK_SCHEMA_VERSION`, `EPISODE_RECORD_SCHEMA`,
//!   `STRIDE_VERSION`, `STRIDE_COMMIT` — what this process's chunks carry.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock, mpsc};
use std::time::Duration;

use pyo3::buffer::PyBuffer;
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use stride_actor::{ActorError as RustError, ChannelSpec, ReplayChannel, SubscriberWait, Target};
use stride_proto::episode_record::EpisodeRecord;
use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkFlags, ChunkMeta, ChunkView};

create_exception!(_native, ActorError, PyRuntimeError, "A Python actor's channel to the replay failed.");
create_exception!(_native, InvalidConfig, ActorError, "A setting of the channel is invalid (the message names it).");
create_exception!(_native, NoReplay, ActorError, "No replay subscribed within the wait.");
create_exception!(_native, Interrupted, ActorError, "Stopped while the replay held the actor back.");
create_exception!(_native, Unconfirmed, ActorError, "The replay confirmed no chunk for the confirm timeout (S4).");
create_exception!(
    _native,
    Refused,
    ActorError,
    "The replay refused the chunks for good: token, permission, TLS (S11)."
);

/// The Python exception for an actor error, with its message.
fn to_py(err: &RustError) -> PyErr {
    let message = err.to_string();
    match err {
        RustError::InvalidConfig { .. } | RustError::EnvId(_) => InvalidConfig::new_err(message),
        RustError::NoReplay { .. } => NoReplay::new_err(message),
        RustError::Interrupted => Interrupted::new_err(message),
        RustError::Unconfirmed { .. } => Unconfirmed::new_err(message),
        RustError::Refused { .. } => Refused::new_err(message),
        _ => ActorError::new_err(message),
    }
}

/// A chunk copied out of Python, owned by the channel thread.
struct OwnedChunk {
    meta: ChunkMeta,
    obs: Vec<f32>,
    act: Vec<f32>,
    reward: Vec<f32>,
    final_obs: Option<Vec<f32>>,
    episode_record: Option<Vec<u8>>,
}

impl OwnedChunk {
    fn of(view: &ChunkView<'_>) -> Self {
        Self {
            meta: view.meta.clone(),
            obs: view.obs.to_vec(),
            act: view.act.to_vec(),
            reward: view.reward.to_vec(),
            final_obs: view.final_obs.map(<[f32]>::to_vec),
            episode_record: view.episode_record.map(<[u8]>::to_vec),
        }
    }

    fn view(&self) -> ChunkView<'_> {
        ChunkView {
            meta: self.meta.clone(),
            obs: &self.obs,
            act: &self.act,
            reward: &self.reward,
            final_obs: self.final_obs.as_deref(),
            episode_record: self.episode_record.as_deref(),
        }
    }
}

/// What a Python call asks of the channel thread.
enum Command {
    Publish(Box<OwnedChunk>),
    WaitForReplay { timeout: Duration, reply: mpsc::Sender<Result<bool, RustError>> },
    Confirm { timeout: Duration, reply: mpsc::Sender<Result<bool, RustError>> },
    Counts { reply: mpsc::Sender<(u64, u64)> },
}

/// The channel thread: opens the channel, then carries out commands until
/// the publisher is closed.
fn serve(
    spec: ChannelSpec,
    commands: mpsc::Receiver<Command>,
    opened: mpsc::Sender<Result<Arc<AtomicBool>, RustError>>,
    failure: Arc<Mutex<Option<RustError>>>,
) {
    let mut channel = match ReplayChannel::open(&spec) {
        Ok(channel) => channel,
        Err(e) => {
            let _ = opened.send(Err(e));
            return;
        }
    };
    let abort = channel.abort_flag();
    if opened.send(Ok(Arc::clone(&abort))).is_err() {
        return;
    }
    // Waits end early once the actor aborts (its stop).
    for command in commands {
        match command {
            Command::Publish(chunk) => {
                let failed = failure.lock().map(|f| f.is_some()).unwrap_or(true);
                if !failed && let Err(e) = channel.publish(&chunk.view()) {
                    tracing::debug!(error = %e, "publish failed; raised by the next call");
                    if let Ok(mut slot) = failure.lock() {
                        *slot = Some(e);
                    }
                }
            }
            Command::WaitForReplay { timeout, reply } => {
                let waited = channel.wait_for_replay(timeout, &abort).map(|w| w == SubscriberWait::Connected);
                let _ = reply.send(waited);
            }
            Command::Confirm { timeout, reply } => {
                // S12, as the Rust actor: after a stop the confirmation is still
                // awaited (for the short timeout the caller gives then); a stop
                // during the wait ends it.
                let never = AtomicBool::new(false);
                let stop = if abort.load(Ordering::Relaxed) { &never } else { &*abort };
                let _ = reply.send(channel.flush_notify().and_then(|()| channel.confirm(timeout, stop)));
            }
            Command::Counts { reply } => {
                let _ = reply.send((channel.chunks(), channel.unconfirmed()));
            }
        }
    }
}

/// A Python actor's channel to its replay.
///
/// Open with `Publisher.shm(...)` (iceoryx2 on this host) or
/// `Publisher.insert(...)` (gRPC `Insert`); `publish` every chunk; `confirm`
/// before exiting; `abort` (from any thread) when the actor is asked to stop.
#[pyclass(module = "stride_actor._native")]
struct Publisher {
    actor_id: u32,
    /// Cuts `step`s into chunks (set by `begin`): the Rust actors' rule.
    builder: Mutex<Option<stride_actor::ChunkBuilder>>,
    commands: Option<mpsc::SyncSender<Command>>,
    abort: Arc<AtomicBool>,
    failure: Arc<Mutex<Option<RustError>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Publisher {
    fn open(py: Python<'_>, spec: ChannelSpec) -> PyResult<Self> {
        let actor_id = spec.actor_id;
        let (commands, receiver) = mpsc::sync_channel(1);
        let (opened_tx, opened) = mpsc::channel();
        let failure = Arc::new(Mutex::new(None));
        let thread_failure = Arc::clone(&failure);
        let thread = std::thread::Builder::new()
            .name(format!("stride-actor-{actor_id}-channel"))
            .spawn(move || serve(spec, receiver, opened_tx, thread_failure))
            .map_err(|e| ActorError::new_err(format!("cannot start the channel thread: {e}")))?;
        let abort = py
            .detach(move || opened.recv())
            .map_err(|_| ActorError::new_err("the channel thread ended while opening"))?
            .map_err(|e| to_py(&e))?;
        Ok(Self { actor_id, builder: Mutex::new(None), commands: Some(commands), abort, failure, thread: Some(thread) })
    }

    /// Queues `command`, waiting while the channel thread is busy (a publish
    /// the replay holds back); Python's signal handlers run meanwhile.
    fn send(&self, py: Python<'_>, mut command: Command) -> PyResult<()> {
        let commands = self.commands.as_ref().ok_or_else(|| ActorError::new_err("the publisher is closed"))?;
        loop {
            match commands.try_send(command) {
                Ok(()) => return Ok(()),
                Err(mpsc::TrySendError::Full(back)) => {
                    command = back;
                    py.detach(|| std::thread::sleep(QUEUE_POLL));
                    py.check_signals()?;
                }
                Err(mpsc::TrySendError::Disconnected(_)) => {
                    return Err(ActorError::new_err("the channel thread has stopped"));
                }
            }
        }
    }

    /// Raises the error a queued publish met, if any.
    fn raise_failure(&self) -> PyResult<()> {
        match self.failure.lock() {
            Ok(slot) => slot.as_ref().map_or(Ok(()), |e| Err(to_py(e))),
            Err(_) => Err(ActorError::new_err("the channel thread panicked")),
        }
    }

    fn ask<T: Send>(&self, py: Python<'_>, make: impl FnOnce(mpsc::Sender<T>) -> Command) -> PyResult<T> {
        let (reply, answer) = mpsc::channel();
        self.send(py, make(reply))?;
        receive(py, answer)
    }
}

/// How often a Python call blocked in Rust lets Python's signal handlers run
/// (a SIGTERM sets the actor's stop, which aborts the wait): Python runs
/// handlers only between bytecodes of the main thread, never while it waits
/// in Rust.
const SIGNAL_POLL: Duration = Duration::from_millis(50);
/// Pause between two tries to queue a command for a busy channel thread.
const QUEUE_POLL: Duration = Duration::from_millis(1);

/// The answer on `answer`, with the GIL released, running Python's signal
/// handlers every [`SIGNAL_POLL`].
fn receive<T: Send>(py: Python<'_>, answer: mpsc::Receiver<T>) -> PyResult<T> {
    let mut answer = answer;
    loop {
        let (got, back) = py.detach(move || (answer.recv_timeout(SIGNAL_POLL), answer));
        answer = back;
        match got {
            Ok(value) => return Ok(value),
            Err(mpsc::RecvTimeoutError::Timeout) => py.check_signals()?,
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                return Err(ActorError::new_err("the channel thread has stopped"));
            }
        }
    }
}

fn seconds(value: f64, field: &str) -> PyResult<Duration> {
    Duration::try_from_secs_f64(value)
        .map_err(|_| PyValueError::new_err(format!("{field}: {value} is not a duration in seconds")))
}

/// A float32 array's values, C order, and its shape.
fn floats(obj: &Bound<'_, PyAny>, field: &str) -> PyResult<(Vec<f32>, Vec<usize>)> {
    let buffer = PyBuffer::<f32>::get(obj)
        .map_err(|e| PyValueError::new_err(format!("{field}: expected a float32 array ({e})")))?;
    let values = buffer.to_vec(obj.py()).map_err(|e| PyValueError::new_err(format!("{field}: {e}")))?;
    Ok((values, buffer.shape().to_vec()))
}

/// The width of a `[steps, width]` array (a 1-D array of steps has width 1).
fn width(shape: &[usize]) -> u32 {
    shape.get(1).copied().unwrap_or(1).try_into().unwrap_or(u32::MAX)
}

#[pymethods]
impl Publisher {
    /// A channel to the replay on this host over iceoryx2: services
    /// `<service_prefix>/chunks`, `/chunks_ready` and `/chunk_acks`;
    /// `max_payload` floats per chunk expected; publishing fails when no chunk
    /// is confirmed for `confirm_timeout` seconds (S4).
    #[staticmethod]
    #[pyo3(signature = (actor_id, service_prefix, max_payload, confirm_timeout = 30.0, notify_interval = 0.001))]
    fn shm(
        py: Python<'_>,
        actor_id: u32,
        service_prefix: String,
        max_payload: usize,
        confirm_timeout: f64,
        notify_interval: f64,
    ) -> PyResult<Self> {
        let target = Target::Shm {
            service_prefix,
            max_payload_len: max_payload,
            notify_interval: seconds(notify_interval, "notify_interval")?,
        };
        Self::open(py, ChannelSpec { actor_id, target, confirm_timeout: seconds(confirm_timeout, "confirm_timeout")? })
    }

    /// A channel to a replay on another host over gRPC `Insert`:
    /// `http://host:port`, or `https://host:port` verified against the PEM CA
    /// `tls_ca`; `token_file` holds the bearer token the replay requires.
    #[staticmethod]
    #[pyo3(signature = (actor_id, replay, token_file = None, tls_ca = None, confirm_timeout = 30.0))]
    fn insert(
        py: Python<'_>,
        actor_id: u32,
        replay: String,
        token_file: Option<PathBuf>,
        tls_ca: Option<PathBuf>,
        confirm_timeout: f64,
    ) -> PyResult<Self> {
        let target = Target::Insert { addr: replay, token_file, tls_ca };
        Self::open(py, ChannelSpec { actor_id, target, confirm_timeout: seconds(confirm_timeout, "confirm_timeout")? })
    }

    /// Waits up to `timeout` seconds for the replay (iceoryx2: until it
    /// subscribes; `Insert`: at once). False if aborted first; raises
    /// `NoReplay` when the wait runs out.
    fn wait_for_replay(&self, py: Python<'_>, timeout: f64) -> PyResult<bool> {
        let timeout = seconds(timeout, "timeout")?;
        self.ask(py, |reply| Command::WaitForReplay { timeout, reply })?.map_err(|e| to_py(&e))
    }

    /// Publishes one chunk: an object with the fields of
    /// `stride_actor.actor.Chunk` (`sequence`, `episode_id`, `first_step`,
    /// `env_id`, `dt`, float32 `obs` `[steps, obs_dim]`, `act` `[steps,
    /// act_dim]`, `reward` `[steps]`, `episode_start`, `terminal`,
    /// `truncated`, `final_obs` `[obs_dim]` or None). Its layout is not checked
    /// here: the replay refuses a bad chunk, naming the field. Blocks while the
    /// replay holds the actor back; raises what an earlier publish met.
    fn publish(&self, py: Python<'_>, chunk: &Bound<'_, PyAny>) -> PyResult<()> {
        self.raise_failure()?;
        let (obs, obs_shape) = floats(&chunk.getattr("obs")?, "obs")?;
        let (act, act_shape) = floats(&chunk.getattr("act")?, "act")?;
        let (reward, _) = floats(&chunk.getattr("reward")?, "reward")?;
        let final_obs = chunk.getattr("final_obs")?;
        let final_obs = if final_obs.is_none() { None } else { Some(floats(&final_obs, "final_obs")?.0) };
        let meta = ChunkMeta {
            schema_version: CHUNK_SCHEMA_VERSION,
            actor_id: self.actor_id,
            incarnation: stride_actor::chunk_builder::process_incarnation(),
            sequence: chunk.getattr("sequence")?.extract()?,
            episode_id: chunk.getattr("episode_id")?.extract()?,
            first_step: chunk.getattr("first_step")?.extract()?,
            env_id: chunk.getattr("env_id")?.extract()?,
            dt: chunk.getattr("dt")?.extract()?,
            obs_dim: width(&obs_shape),
            act_dim: width(&act_shape),
            step_count: reward.len().try_into().map_err(|_| PyValueError::new_err("reward: too many steps"))?,
            flags: ChunkFlags::new(
                chunk.getattr("episode_start")?.extract()?,
                chunk.getattr("terminal")?.extract()?,
                chunk.getattr("truncated")?.extract()?,
            ),
        };
        // A raw chunk may carry a record (bytes, or None): unchecked here, as its layout.
        let episode_record = match chunk.getattr("episode_record") {
            Ok(value) if !value.is_none() => Some(value.extract::<Vec<u8>>()?),
            _ => None,
        };
        self.send(py, Command::Publish(Box::new(OwnedChunk { meta, obs, act, reward, final_obs, episode_record })))?;
        self.raise_failure()
    }

    /// Starts cutting steps into chunks for an env `env_id` at control period
    /// `dt` with `obs_dim`-float observations and `act_dim`-float actions,
    /// `chunk_steps` steps per chunk (the Rust `ChunkBuilder`: a chunk at every
    /// `chunk_steps` steps and at every episode end, sequence numbers and
    /// episode ids counted in Rust).
    #[pyo3(signature = (env_id, dt, obs_dim, act_dim, chunk_steps = 64))]
    fn begin(&self, env_id: String, dt: f64, obs_dim: usize, act_dim: usize, chunk_steps: usize) -> PyResult<()> {
        let spec = stride_actor::EnvSpec {
            env_id,
            obs_dim,
            act_dim,
            dt,
            action_low: vec![-1.0; act_dim],
            action_high: vec![1.0; act_dim],
        };
        let builder = stride_actor::ChunkBuilder::new(self.actor_id, &spec, chunk_steps).map_err(|e| to_py(&e))?;
        *self.builder.lock().map_err(|_| ActorError::new_err("the chunk builder panicked"))? = Some(builder);
        Ok(())
    }

    /// Sets the record the next episode's first chunk carries: JSON of
    /// schema `EPISODE_RECORD_SCHEMA` (the Rust `EpisodeRecord`; its
    /// `episode.index` is set to the episode's id). Call it between episodes;
    /// raises `ValueError` naming the field of a record that does not parse.
    fn set_episode_record(&self, record: &str) -> PyResult<()> {
        let record = EpisodeRecord::parse(record.as_bytes()).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let mut slot = self.builder.lock().map_err(|_| ActorError::new_err("the chunk builder panicked"))?;
        let builder = slot.as_mut().ok_or_else(|| ActorError::new_err("set_episode_record before begin"))?;
        builder.set_episode_record(record).map_err(|e| to_py(&e))
    }

    /// Records one step (float32 `obs` the action was taken from, `act`, the
    /// reward) and publishes the chunk it completes. `end` is `"terminal"` or
    /// `"truncated"` on an episode's last step, with `final_obs` the
    /// observation after it; the next step starts a new episode. Blocks while
    /// the replay holds the actor back.
    #[pyo3(signature = (obs, act, reward, end = None, final_obs = None))]
    fn step(
        &self,
        py: Python<'_>,
        obs: &Bound<'_, PyAny>,
        act: &Bound<'_, PyAny>,
        reward: f32,
        end: Option<&str>,
        final_obs: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        self.raise_failure()?;
        let (obs, _) = floats(obs, "obs")?;
        let (act, _) = floats(act, "act")?;
        let kind = match end {
            None => None,
            Some("terminal") => Some(stride_actor::EpisodeEnd::Terminal),
            Some("truncated") => Some(stride_actor::EpisodeEnd::Truncated),
            Some(other) => return Err(PyValueError::new_err(format!("end: `{other}` is not terminal or truncated"))),
        };
        let final_obs = match (kind, final_obs) {
            (Some(_), Some(f)) => Some(floats(f, "final_obs")?.0),
            (Some(_), None) => {
                return Err(PyValueError::new_err("final_obs: an episode end needs the observation after it"));
            }
            (None, _) => None,
        };
        let chunk = {
            let mut slot = self.builder.lock().map_err(|_| ActorError::new_err("the chunk builder panicked"))?;
            let builder = slot.as_mut().ok_or_else(|| ActorError::new_err("step before begin"))?;
            let end = kind.zip(final_obs.as_deref());
            builder.push_step(&obs, &act, reward, end).map_err(|e| to_py(&e))?.map(|view| OwnedChunk::of(&view))
        };
        if let Some(chunk) = chunk {
            self.send(py, Command::Publish(Box::new(chunk)))?;
        }
        self.raise_failure()
    }

    /// Publishes the steps of the unfinished episode as a chunk without an
    /// end (on a stop); nothing if none are pending.
    fn flush(&self, py: Python<'_>) -> PyResult<()> {
        let chunk = {
            let mut slot = self.builder.lock().map_err(|_| ActorError::new_err("the chunk builder panicked"))?;
            slot.as_mut().and_then(|b| b.flush().map(|view| OwnedChunk::of(&view)))
        };
        if let Some(chunk) = chunk {
            self.send(py, Command::Publish(Box::new(chunk)))?;
        }
        self.raise_failure()
    }

    /// S12: sends what is held and waits up to `timeout` seconds for the
    /// confirmation of every chunk published; whether it came. Raises what a
    /// publish met (e.g. `Refused`).
    fn confirm(&self, py: Python<'_>, timeout: f64) -> PyResult<bool> {
        self.raise_failure()?;
        let timeout = seconds(timeout, "timeout")?;
        let confirmed = self.ask(py, |reply| Command::Confirm { timeout, reply })?.map_err(|e| to_py(&e))?;
        self.raise_failure()?;
        Ok(confirmed)
    }

    /// Makes a publish blocked on the replay give up (`Interrupted`) and every
    /// later one fail; safe from any thread and from signal handlers.
    fn abort(&self) {
        self.abort.store(true, Ordering::Relaxed);
    }

    /// Chunks published so far.
    #[getter]
    fn chunks(&self, py: Python<'_>) -> PyResult<u64> {
        Ok(self.ask(py, |reply| Command::Counts { reply })?.0)
    }

    /// Chunks no confirmation covers yet.
    #[getter]
    fn unconfirmed(&self, py: Python<'_>) -> PyResult<u64> {
        Ok(self.ask(py, |reply| Command::Counts { reply })?.1)
    }

    /// Closes the channel (after `confirm`): the thread ends, the ports go.
    fn close(&mut self, py: Python<'_>) {
        self.commands = None;
        if let Some(thread) = self.thread.take() {
            let _ = py.detach(|| thread.join());
        }
    }
}

impl Drop for Publisher {
    fn drop(&mut self) {
        self.commands = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Where a [`LearnedPolicy`] gets its versions.
enum Versions {
    /// The learner's `WatchPolicy` stream (reconnecting, health-checked).
    Watch(stride_actor::policy::PolicyWatch),
    /// One safetensors file, for the whole run.
    Fixed(Arc<stride_policy::weights::PolicyWeights>),
}

/// A learned policy in Rust: the learner's newest version (or a file's),
/// acting with the same forward pass as the learner's `Act` and the Rust
/// actors (`stride_policy::weights::PolicyWeights::act`).
///
/// `begin_episode` takes the newest version for the episode (one version per
/// episode line); `act` maps one observation to an action.
#[pyclass(module = "stride_actor._native")]
struct LearnedPolicy {
    versions: Option<Versions>,
    current: Option<Arc<stride_policy::weights::PolicyWeights>>,
    interrupt: Arc<AtomicBool>,
}

impl LearnedPolicy {
    fn latest(&self) -> Option<Arc<stride_policy::weights::PolicyWeights>> {
        match self.versions.as_ref()? {
            Versions::Watch(watch) => watch.latest(),
            Versions::Fixed(weights) => Some(Arc::clone(weights)),
        }
    }
}

#[pymethods]
impl LearnedPolicy {
    /// Follows the learner at `learner` (`http://host:port`, or `https://`
    /// verified against `tls_ca`), sending the bearer token of `token_file`.
    #[staticmethod]
    #[pyo3(signature = (learner, token_file = None, tls_ca = None))]
    fn watch(learner: String, token_file: Option<PathBuf>, tls_ca: Option<PathBuf>) -> PyResult<Self> {
        let token = stride_service::auth::BearerToken::from_optional_file(token_file.as_deref())
            .map_err(|e| InvalidConfig::new_err(format!("token_file: {e}")))?;
        let watch = stride_actor::policy::PolicyWatch::start(&learner, true, token, tls_ca).map_err(|e| to_py(&e))?;
        Ok(Self { versions: Some(Versions::Watch(watch)), current: None, interrupt: Arc::default() })
    }

    /// The policy in the safetensors file `path` (`policy.weights`).
    #[staticmethod]
    fn file(path: PathBuf) -> PyResult<Self> {
        let bytes = std::fs::read(&path)
            .map_err(|e| InvalidConfig::new_err(format!("policy.weights: {}: {e}", path.display())))?;
        let weights = stride_policy::weights::PolicyWeights::from_safetensors(&bytes)
            .map_err(|e| InvalidConfig::new_err(format!("policy.weights: {}: {e}", path.display())))?;
        Ok(Self { versions: Some(Versions::Fixed(Arc::new(weights))), current: None, interrupt: Arc::default() })
    }

    /// Waits for a first version: True once there is one, False if
    /// interrupted first; raises `ActorError` once the learner has not
    /// answered (stream or health check) for `give_up_after` seconds.
    fn wait_first(&self, py: Python<'_>, give_up_after: f64) -> PyResult<bool> {
        let give_up_after = seconds(give_up_after, "give_up_after")?;
        match self.versions.as_ref() {
            Some(Versions::Watch(watch)) => {
                let start = std::time::Instant::now();
                loop {
                    let deadline = std::time::Instant::now() + SIGNAL_POLL;
                    let interrupt = &self.interrupt;
                    let waited = py
                        .detach(|| watch.wait_for_first_until(give_up_after, interrupt, start, Some(deadline)))
                        .map_err(|e| to_py(&e))?;
                    match waited {
                        Some(arrived) => return Ok(arrived),
                        None => py.check_signals()?,
                    }
                }
            }
            Some(Versions::Fixed(_)) => Ok(true),
            None => Err(ActorError::new_err("the policy is closed")),
        }
    }

    /// Ends a `wait_first` (from any thread): it returns False.
    fn interrupt(&self) {
        self.interrupt.store(true, Ordering::Relaxed);
    }

    /// Tells the learner that evaluator `actor_id` has played `version`, so a
    /// learner holding for its evaluators (`hold_for_evaluators`) publishes
    /// the next; sent in the background. Nothing to tell for a file's policy.
    fn report_played(&self, actor_id: u32, version: u64) {
        if let Some(Versions::Watch(watch)) = self.versions.as_ref() {
            watch.report_played(actor_id, version);
        }
    }

    /// The newest version received (None before the first).
    #[getter]
    fn latest_version(&self) -> Option<u64> {
        self.latest().map(|w| w.version)
    }

    /// Takes the newest version for the next episode; False if there is none yet.
    fn begin_episode(&mut self) -> bool {
        self.current = self.latest();
        self.current.is_some()
    }

    /// The episode's version (None before `begin_episode` found one).
    #[getter]
    fn version(&self) -> Option<u64> {
        self.current.as_ref().map(|w| w.version)
    }

    /// The learner's update step of the episode's version.
    #[getter]
    fn step(&self) -> Option<u64> {
        self.current.as_ref().map(|w| w.step)
    }

    /// The action for one float32 observation at control period `dt`:
    /// tanh(mean) when `deterministic`, else with the standard normal draws
    /// `eps` (float32, one per action dimension).
    #[pyo3(signature = (obs, dt, deterministic, eps = None))]
    fn act(
        &self,
        obs: &Bound<'_, PyAny>,
        dt: f64,
        deterministic: bool,
        eps: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Vec<f32>> {
        let weights =
            self.current.as_ref().ok_or_else(|| ActorError::new_err("act before begin_episode found a version"))?;
        let (obs, _) = floats(obs, "obs")?;
        let eps = match eps {
            Some(eps) => floats(eps, "eps")?.0,
            None if deterministic => Vec::new(),
            None => return Err(PyValueError::new_err("eps: a stochastic action needs its normal draws")),
        };
        weights.act(&obs, dt, deterministic, &eps).map_err(|e| PyValueError::new_err(format!("learned policy: {e}")))
    }

    /// Stops following the learner.
    fn close(&mut self) {
        self.versions = None;
    }
}

/// Checks a replay or learner address and its CA the way every Rust client
/// does (`stride_service::auth::client_endpoint`): `http://host:port` plain,
/// `https://host:port` verified against the PEM CA `tls_ca` (required, read
/// now). Raises `InvalidConfig` naming the problem.
#[pyfunction]
#[pyo3(signature = (address, tls_ca = None))]
fn check_endpoint(address: &str, tls_ca: Option<PathBuf>) -> PyResult<()> {
    stride_service::auth::client_endpoint(address, tls_ca.as_deref())
        .map(drop)
        .map_err(|e| InvalidConfig::new_err(format!("{address}: {e}")))
}

/// The actor config in the TOML file `path` (the fields of the Rust
/// `ActorConfig`, one file for `stride actor` and `python -m stride_actor`),
/// parsed and validated by Rust with every default filled in, as JSON: Python
/// reads the settings, Rust owns their names, defaults and checks. Raises
/// `InvalidConfig` naming every bad field.
#[pyfunction]
fn load_config(path: PathBuf) -> PyResult<String> {
    let text =
        std::fs::read_to_string(&path).map_err(|e| InvalidConfig::new_err(format!("{}: {e}", path.display())))?;
    let config: stride_actor::ActorConfig =
        toml::from_str(&text).map_err(|e| InvalidConfig::new_err(format!("{}: {e}", path.display())))?;
    config.validate().map_err(|e| to_py(&e))?;
    serde_json::to_string(&config).map_err(|e| ActorError::new_err(format!("config as JSON: {e}")))
}

/// An actor config given as JSON (what `load_config` returns, or the same
/// fields built from a command line), validated, as the TOML it runs as: every
/// default filled in, what does not apply left out (the Rust
/// `ActorConfig::to_toml`). The `actor_config` of every episode record.
#[pyfunction]
fn config_toml(config: &str) -> PyResult<String> {
    // The error names the field (`first_episode: invalid value: integer `-1`, …`):
    // a command line's values reach Rust here.
    let config: stride_actor::ActorConfig =
        serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_str(config))
            .map_err(|e| InvalidConfig::new_err(format!("actor config: {}: {}", e.path(), e.inner())))?;
    config.validate().map_err(|e| to_py(&e))?;
    config.to_toml().map_err(|e| to_py(&e))
}

/// Every default of an actor config (`actor_id` and `seed`, which have none,
/// are 0), as JSON: the command line's defaults are these.
#[pyfunction]
fn default_config() -> PyResult<String> {
    serde_json::to_string(&stride_actor::ActorConfig::new(0, 0))
        .map_err(|e| ActorError::new_err(format!("config as JSON: {e}")))
}

/// Rust's log lines (the channel's warnings: re-sends, refusals) on stderr,
/// beside Python's; `RUST_LOG` filters them (default `info`).
fn init_logging() {
    static ONCE: OnceLock<()> = OnceLock::new();
    ONCE.get_or_init(|| {
        let filter = tracing_subscriber::EnvFilter::try_from_default_env()
            .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
        let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let _ =
            tracing_subscriber::fmt().with_env_filter(filter).with_ansi(ansi).with_writer(std::io::stderr).try_init();
    });
}

/// The module `stride_actor._native`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    init_logging();
    let py = m.py();
    m.add_class::<Publisher>()?;
    m.add_class::<LearnedPolicy>()?;
    m.add_function(wrap_pyfunction!(load_config, m)?)?;
    m.add_function(wrap_pyfunction!(check_endpoint, m)?)?;
    m.add_function(wrap_pyfunction!(default_config, m)?)?;
    m.add_function(wrap_pyfunction!(config_toml, m)?)?;
    m.add("EPISODE_RECORD_SCHEMA", stride_proto::episode_record::EPISODE_RECORD_SCHEMA)?;
    m.add("STRIDE_VERSION", stride_actor::provenance::STRIDE_VERSION)?;
    m.add("STRIDE_COMMIT", stride_actor::provenance::STRIDE_COMMIT)?;
    m.add("DEFAULT_EPISODE_SECONDS", stride_actor::config::DEFAULT_EPISODE_SECONDS)?;
    m.add("ActorError", py.get_type::<ActorError>())?;
    m.add("InvalidConfig", py.get_type::<InvalidConfig>())?;
    m.add("NoReplay", py.get_type::<NoReplay>())?;
    m.add("Interrupted", py.get_type::<Interrupted>())?;
    m.add("Unconfirmed", py.get_type::<Unconfirmed>())?;
    m.add("Refused", py.get_type::<Refused>())?;
    m.add("PROCESS_INCARNATION", stride_actor::chunk_builder::process_incarnation())?;
    m.add("CHUNK_SCHEMA_VERSION", CHUNK_SCHEMA_VERSION)?;
    Ok(())
}
