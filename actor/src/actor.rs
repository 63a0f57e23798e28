//! The actor loop: episodes of env and policy, cut into chunks, sent to the replay.
//!
//! [`run`] is what the `stride actor` binary calls: it validates the config,
//! opens the [`ReplayChannel`] (iceoryx2, or `Insert` with `replay` set), waits
//! for the replay, and then
//! [`collect`]s until a budget is reached or `shutdown` is set. `collect` is the
//! loop itself, written against [`ChunkSink`] so that it can be tested without
//! shared memory.
//!
//! Budgets (`episodes`, `total_steps`) are checked between episodes, so a
//! budgeted run only publishes complete episodes. Shutdown is checked before
//! every step: the steps of the unfinished episode are published as a last
//! chunk *without* an episode-end flag (the replay treats such an episode as
//! unfinished: its steps are usable for n-step windows that do not reach past
//! the last step, and nothing is marked terminal or truncated that was not).
//! If the replay applies back-pressure at that moment, the blocked send is
//! abandoned so that shutdown never hangs on a stalled replay.
//!
//! Before returning, [`run`] waits for the replay's receipt of the last chunk:
//! iceoryx2 discards samples a subscriber has not opened yet when their
//! publisher goes away. [`ActorReport::confirmed`] says whether it came.
//!
//! # Layout
//! - [`ChunkSink`] — where chunks go ([`ReplayChannel`] or a test collector).
//! - [`ActorReport`], [`StopReason`] — what a run did.
//! - [`build_env`] — the environment a config names.
//! - [`collect`] — the loop; [`run`] — the loop over the replay channel.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use stride_proto::ChunkView;
use tracing::{debug, info};

use crate::chunk_builder::ChunkBuilder;
use crate::chunk_publisher::{PublisherStats, SubscriberWait};
use crate::config::{ActorConfig, EnvConfig, EnvName};
use crate::env::Env;
use crate::episode::{EpisodeEnd, TimeLimit};
use crate::error::{ActorError, Result};
use crate::pendulum::Pendulum;
use crate::policy::{BehaviourPolicy, build_policy};
use crate::replay_channel::{ChannelSpec, ReplayChannel, Target};

/// How often the watcher thread forwards `shutdown` to a blocked publisher.
const SHUTDOWN_POLL: Duration = Duration::from_millis(10);

/// How long an actor stopped by a signal waits for the replay's last receipt.
const SHUTDOWN_RECEIPT_WAIT: Duration = Duration::from_secs(2);

/// Receives the chunks an actor produces.
pub trait ChunkSink {
    /// Delivers one chunk (blocking under back-pressure).
    fn send_chunk(&mut self, chunk: &ChunkView<'_>) -> Result<()>;

    /// Called once when the loop ends (e.g. to send a pending notification).
    fn finish(&mut self) -> Result<()> {
        Ok(())
    }
}

impl ChunkSink for ReplayChannel {
    fn send_chunk(&mut self, chunk: &ChunkView<'_>) -> Result<()> {
        self.publish(chunk)
    }

    fn finish(&mut self) -> Result<()> {
        self.flush_notify()
    }
}

/// A sink that keeps nothing (evaluators).
struct DiscardSink;

impl ChunkSink for DiscardSink {
    fn send_chunk(&mut self, _chunk: &ChunkView<'_>) -> Result<()> {
        Ok(())
    }
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The `episodes` or `total_steps` budget was reached.
    Budget,
    /// `shutdown` was set.
    Shutdown,
}

/// What a run did.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorReport {
    /// The actor's id.
    pub actor_id: u32,
    /// Control period, seconds.
    pub dt: f64,
    /// Complete episodes (ended by a terminal state or the time limit).
    pub episodes: u64,
    /// Steps taken, including those of an unfinished last episode.
    pub steps: u64,
    /// Steps of the unfinished episode published on shutdown (0 if none).
    pub unfinished_episode_steps: u64,
    /// Chunks delivered to the sink.
    pub chunks: u64,
    /// Mean undiscounted return of the complete episodes; `None` without any.
    pub mean_return: Option<f64>,
    /// Why the run ended.
    pub stop: StopReason,
    /// Wall-clock time of the loop.
    pub elapsed: Duration,
    /// The replay confirmed every chunk before exit ([`run`] only; always true for other sinks).
    pub confirmed: bool,
    /// iceoryx2 publisher counters ([`run`] over iceoryx2 only).
    pub publisher: Option<PublisherStats>,
    /// Chunks the replay had not confirmed at exit ([`run`] only).
    pub unconfirmed_chunks: u64,
}

/// Builds the environment `config` names.
pub fn build_env(config: &EnvConfig) -> Result<Box<dyn Env>> {
    match config.name {
        EnvName::Pendulum => Ok(Box::new(Pendulum::new(config.dt, config.reward.clone())?)),
    }
}

/// Runs one actor against the replay over iceoryx2 until a budget is reached or
/// `shutdown` is set.
pub fn run(config: &ActorConfig, shutdown: &AtomicBool) -> Result<ActorReport> {
    config.validate()?;
    if config.python.is_some() {
        return crate::python::run(config, shutdown);
    }
    if !config.publish {
        // An evaluator: episodes and their returns, no data for the replay.
        return collect(config, &mut DiscardSink, shutdown);
    }
    let spec = build_env(&config.env)?.spec().clone();
    let target = match &config.replay {
        Some(addr) => {
            Target::Insert { addr: addr.clone(), token_file: config.token_file.clone(), tls_ca: config.tls_ca.clone() }
        }
        None => Target::Shm {
            service_prefix: config.service_prefix.clone(),
            max_payload_len: ChunkBuilder::new(config.actor_id, &spec, config.chunk_steps)?.max_payload_len(),
            notify_interval: config.notify_interval(),
        },
    };
    let mut channel = ReplayChannel::open(&ChannelSpec {
        actor_id: config.actor_id,
        target,
        confirm_timeout: config.wait_for_replay(),
    })?;
    let actor_id = config.actor_id;
    info!(actor_id, dt = spec.dt, replay = %channel.describe(), "waiting for the replay");
    if channel.wait_for_replay(config.wait_for_replay(), shutdown)? == SubscriberWait::Shutdown {
        info!(actor_id, "shutdown before the replay subscribed");
        return Ok(empty_report(config, spec.dt, StopReason::Shutdown));
    }
    let abort = channel.abort_flag();
    let mut report =
        with_shutdown_forwarded(config.actor_id, &abort, shutdown, || collect(config, &mut channel, shutdown))?;
    // S12: wait for the confirmation of the last chunk (iceoryx2 discards
    // chunks the replay has not opened yet when the publisher goes away).
    // After a shutdown request the wait is short: the replay may be stopping too.
    report.confirmed = if shutdown.load(Ordering::Relaxed) {
        channel.confirm(SHUTDOWN_RECEIPT_WAIT, &AtomicBool::new(false))?
    } else {
        channel.confirm(config.wait_for_replay(), shutdown)?
    };
    report.publisher = channel.shm_stats();
    report.unconfirmed_chunks = channel.unconfirmed();
    info!(
        actor_id,
        confirmed = report.confirmed,
        unconfirmed = report.unconfirmed_chunks,
        "chunks confirmed by the replay"
    );
    Ok(report)
}

/// The bearer token of `config.token_file`, if set.
fn read_token(config: &ActorConfig) -> Result<Option<stride_service::auth::BearerToken>> {
    crate::replay_channel::load_token(config.token_file.as_deref())
}

/// Runs `body` while a watcher thread turns `shutdown` into `abort`, so a
/// publisher blocked on the replay gives up when the actor is asked to stop.
fn with_shutdown_forwarded<T>(
    actor_id: u32,
    abort: &AtomicBool,
    shutdown: &AtomicBool,
    body: impl FnOnce() -> Result<T>,
) -> Result<T> {
    let done = AtomicBool::new(false);
    std::thread::scope(|scope| {
        std::thread::Builder::new()
            .name(format!("stride-actor-{actor_id}-shutdown"))
            .spawn_scoped(scope, || {
                while !done.load(Ordering::Relaxed) {
                    if shutdown.load(Ordering::Relaxed) {
                        abort.store(true, Ordering::Relaxed);
                        return;
                    }
                    std::thread::sleep(SHUTDOWN_POLL);
                }
            })
            .map_err(ActorError::Thread)?;
        let result = body();
        done.store(true, Ordering::Relaxed);
        result
    })
}

/// Counters the loop updates, kept outside it so that an interrupted loop still reports.
#[derive(Debug, Default)]
struct Tally {
    episodes: u64,
    steps: u64,
    unfinished_episode_steps: u64,
    chunks: u64,
    return_sum: f64,
}

/// The actor loop: steps the configured env and policy and sends every chunk to `sink`.
pub fn collect(config: &ActorConfig, sink: &mut dyn ChunkSink, shutdown: &AtomicBool) -> Result<ActorReport> {
    config.validate()?;
    let started = Instant::now();
    let mut tally = Tally::default();
    let outcome = collect_into(config, sink, shutdown, &mut tally);
    let stop = match outcome {
        Ok(stop) => stop,
        Err(ActorError::Interrupted) => StopReason::Shutdown,
        Err(e) => return Err(e),
    };
    sink.finish()?;
    let report = ActorReport {
        episodes: tally.episodes,
        steps: tally.steps,
        unfinished_episode_steps: tally.unfinished_episode_steps,
        chunks: tally.chunks,
        mean_return: (tally.episodes > 0).then(|| tally.return_sum / tally.episodes as f64),
        elapsed: started.elapsed(),
        ..empty_report(config, config.env.dt, stop)
    };
    // The one summary line of a run, for publishing actors and evaluators alike.
    info!(
        actor_id = config.actor_id,
        dt = report.dt,
        episodes = report.episodes,
        steps = report.steps,
        chunks = report.chunks,
        mean_return = report.mean_return.unwrap_or(f64::NAN),
        stop = ?report.stop,
        "actor finished"
    );
    Ok(report)
}

/// One JSON line per episode; a failed write is logged, not fatal.
fn append_metrics(
    path: &std::path::Path,
    actor_id: u32,
    dt: f64,
    episode: u64,
    episode_return: f64,
    steps: u64,
    policy: &dyn BehaviourPolicy,
) {
    let record = stride_proto::metric_lines::EpisodeRecord {
        actor_id,
        dt,
        episode,
        episode_return,
        steps,
        policy_version: policy.version(),
        policy_step: policy.policy_step(),
        time: stride_proto::metric_lines::unix_time(),
        success: None,
        max_success: None,
    };
    let written = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .and_then(|mut f| stride_proto::metric_lines::append(&mut f, &record));
    if let Err(e) = written {
        tracing::warn!(path = %path.display(), error = %e, "episode metrics not written");
    }
}

fn collect_into(
    config: &ActorConfig,
    sink: &mut dyn ChunkSink,
    shutdown: &AtomicBool,
    tally: &mut Tally,
) -> Result<StopReason> {
    let actor_id = config.actor_id;
    let mut env = build_env(&config.env)?;
    let spec = env.spec().clone();
    let dt = spec.dt;
    // A learned policy follows the learner's newest version (switching at
    // episode starts); wait for the first one rather than act without it.
    let mut watch = match (&config.policy.kind, &config.policy.learner) {
        (crate::policy::PolicyKind::Learned, Some(addr)) => {
            let watch = crate::policy::PolicyWatch::start(
                addr,
                config.policy.deterministic,
                read_token(config)?,
                config.tls_ca.clone(),
            )?;
            if !watch.wait_for_first(config.wait_for_learner(), shutdown)? {
                return Ok(StopReason::Shutdown);
            }
            Some(watch)
        }
        _ => None,
    };
    let mut file = match (&config.policy.kind, &config.policy.weights) {
        (crate::policy::PolicyKind::Learned, Some(path)) => {
            Some(crate::policy::PolicyFile::open(path, config.policy.deterministic)?)
        }
        _ => None,
    };
    let source = match (watch.as_mut(), file.as_mut()) {
        (Some(w), _) => Some(w as &mut dyn crate::policy::PolicySource),
        (None, Some(f)) => Some(f as &mut dyn crate::policy::PolicySource),
        (None, None) => None,
    };
    let mut policy = build_policy(&config.policy, &spec, source)?;
    let limit = TimeLimit::new(config.env.episode_length(), dt)?;
    let mut builder = ChunkBuilder::new(actor_id, &spec, config.chunk_steps)?.starting_at_episode(config.first_episode);
    let source = crate::provenance::source(config, env.provenance(limit.max_steps()))?;
    let mut rng = Pcg64Mcg::seed_from_u64(config.seed);
    let mut obs = vec![0.0_f32; spec.obs_dim];
    let mut next_obs = vec![0.0_f32; spec.obs_dim];
    let mut act = vec![0.0_f32; spec.act_dim];
    // Episode k's start state is the k-th reset of the generator (the policy
    // below draws nothing when deterministic): skip to `first_episode`'s.
    for _ in 0..config.first_episode {
        env.reset(&mut rng, &mut obs)?;
    }
    let mut pacer = config.realtime.then(|| Pacer::new(dt));
    let log_interval = config.log_interval();
    let mut last_info: Option<Instant> = None;
    let (mut last_version, mut played_of_version) = (None, 0u64);
    // The last version this evaluator reported played to the learner.
    let mut reported: Option<u64> = None;
    debug!(actor_id, dt, max_steps = limit.max_steps(), "collecting");

    loop {
        let budget_reached = config.episodes.is_some_and(|n| tally.episodes >= n)
            || config.total_steps.is_some_and(|n| tally.steps >= n);
        if budget_reached {
            return Ok(StopReason::Budget);
        }
        if shutdown.load(Ordering::Relaxed) {
            return Ok(StopReason::Shutdown);
        }
        // An evaluator plays `episodes_per_version` episodes of each policy
        // version, tells the learner (which may be holding for it), then idles
        // until the learner publishes a newer one, so it does not take CPU from
        // the learner for repeated measurements.
        if let (Some(per_version), Some(watch)) = (config.policy.episodes_per_version, watch.as_ref()) {
            let played = policy.version();
            if played.is_some() && played_of_version >= per_version {
                if played != reported
                    && let Some(version) = played
                {
                    watch.report_played(actor_id, version);
                    reported = played;
                }
                while watch.latest().map(|w| w.version) == played {
                    if shutdown.load(Ordering::Relaxed) {
                        return Ok(StopReason::Shutdown);
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        }
        policy.reset();
        if policy.version() != last_version {
            last_version = policy.version();
            played_of_version = 0;
        }
        played_of_version += 1;
        env.reset(&mut rng, &mut obs)?;
        let episode = builder.next_episode_id();
        // Resets draw from the actor's one generator, so the record keeps the
        // state it produced rather than a seed.
        builder.set_episode_record(stride_proto::episode_record::EpisodeRecord::new(
            source.clone(),
            stride_proto::episode_record::EpisodeStart {
                index: episode,
                seed: None,
                reset_state: env.reset_state(),
                task: None,
                policy_version: policy.version(),
            },
        ))?;
        let mut episode_return = 0.0_f64;
        let mut t = 0_u64;
        loop {
            if shutdown.load(Ordering::Relaxed) {
                tally.unfinished_episode_steps = t;
                if let Some(chunk) = builder.flush() {
                    sink.send_chunk(&chunk)?;
                    tally.chunks += 1;
                }
                debug!(actor_id, episode, steps = t, "shutdown mid-episode, unfinished episode published");
                return Ok(StopReason::Shutdown);
            }
            policy.act(&obs, &mut rng, &mut act)?;
            let result = env.step(&act, &mut next_obs)?;
            t += 1;
            tally.steps += 1;
            episode_return += f64::from(result.reward);
            let end = if result.terminal {
                Some(EpisodeEnd::Terminal)
            } else if limit.reached(t) {
                Some(EpisodeEnd::Truncated)
            } else {
                None
            };
            if let Some(chunk) = builder.push_step(&obs, &act, result.reward, end.map(|e| (e, next_obs.as_slice())))? {
                sink.send_chunk(&chunk)?;
                tally.chunks += 1;
            }
            std::mem::swap(&mut obs, &mut next_obs);
            if let Some(pacer) = &mut pacer {
                pacer.wait(tally.steps);
            }
            if end.is_some() {
                break;
            }
        }
        tally.episodes += 1;
        tally.return_sum += episode_return;
        let policy_version = policy.version();
        if let Some(path) = &config.metrics_path {
            append_metrics(path, actor_id, dt, episode, episode_return, t, policy.as_ref());
        }
        let due = last_info.is_none_or(|at| at.elapsed() >= log_interval);
        if due {
            last_info = Some(Instant::now());
            info!(
                actor_id,
                dt,
                episode,
                episode_return,
                steps = t,
                total_steps = tally.steps,
                ?policy_version,
                "episode finished"
            );
        } else {
            debug!(actor_id, dt, episode, episode_return, steps = t, "episode finished");
        }
    }
}

fn empty_report(config: &ActorConfig, dt: f64, stop: StopReason) -> ActorReport {
    ActorReport {
        actor_id: config.actor_id,
        dt,
        episodes: 0,
        steps: 0,
        unfinished_episode_steps: 0,
        chunks: 0,
        mean_return: None,
        stop,
        elapsed: Duration::ZERO,
        confirmed: true,
        publisher: None,
        unconfirmed_chunks: 0,
    }
}

/// Sleeps so that step k ends no earlier than k·δt after the start (realtime mode).
#[derive(Debug)]
struct Pacer {
    start: Instant,
    dt: f64,
}

impl Pacer {
    fn new(dt: f64) -> Self {
        Self { start: Instant::now(), dt }
    }

    fn wait(&mut self, steps: u64) {
        let Ok(target) = Duration::try_from_secs_f64(self.dt * steps as f64) else {
            return;
        };
        if let Some(ahead) = target.checked_sub(self.start.elapsed()) {
            std::thread::sleep(ahead);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_proto::ChunkMeta;

    /// Keeps every chunk's meta and step count.
    #[derive(Default)]
    struct Collector {
        chunks: Vec<(ChunkMeta, Vec<f32>, Vec<f32>)>,
        actions: Vec<f32>,
        finished: bool,
        stop_after: Option<(usize, &'static AtomicBool)>,
    }

    impl ChunkSink for Collector {
        fn send_chunk(&mut self, chunk: &ChunkView<'_>) -> Result<()> {
            self.chunks.push((chunk.meta.clone(), chunk.reward.to_vec(), chunk.obs.to_vec()));
            self.actions.extend_from_slice(chunk.act);
            if let Some((n, flag)) = self.stop_after
                && self.chunks.len() >= n
            {
                flag.store(true, Ordering::Relaxed);
            }
            Ok(())
        }
        fn finish(&mut self) -> Result<()> {
            self.finished = true;
            Ok(())
        }
    }

    fn config() -> ActorConfig {
        let mut config = ActorConfig::new(5, 99);
        config.env.dt = 0.01;
        config.env.episode_steps = Some(150);
        config.chunk_steps = 64;
        config
    }

    #[test]
    fn episode_budget_gives_complete_episodes() {
        let mut config = config();
        config.episodes = Some(3);
        let mut sink = Collector::default();
        let report = collect(&config, &mut sink, &AtomicBool::new(false)).expect("runs");
        assert_eq!(report.stop, StopReason::Budget);
        assert_eq!((report.episodes, report.steps, report.chunks), (3, 450, 9));
        assert_eq!(report.unfinished_episode_steps, 0);
        assert!(sink.finished);
        let counts: Vec<u32> = sink.chunks.iter().map(|(m, ..)| m.step_count).collect();
        assert_eq!(counts, [64, 64, 22, 64, 64, 22, 64, 64, 22]);
        let total: f64 = sink.chunks.iter().flat_map(|(_, r, _)| r).map(|&r| f64::from(r)).sum();
        let mean = report.mean_return.expect("episodes");
        assert!((mean - total / 3.0).abs() < 1e-6, "{mean} vs {}", total / 3.0);
    }

    #[test]
    fn step_budget_is_checked_between_episodes() {
        let mut config = config();
        config.total_steps = Some(200);
        let mut sink = Collector::default();
        let report = collect(&config, &mut sink, &AtomicBool::new(false)).expect("runs");
        assert_eq!((report.episodes, report.steps), (2, 300));
        assert!(sink.chunks.last().is_some_and(|(m, ..)| m.flags.truncated()));
    }

    #[test]
    fn shutdown_publishes_the_unfinished_episode_without_end_flags() {
        static SHUTDOWN: AtomicBool = AtomicBool::new(false);
        let mut config = config();
        config.chunk_steps = 10;
        let mut sink = Collector { stop_after: Some((4, &SHUTDOWN)), ..Collector::default() };
        let report = collect(&config, &mut sink, &SHUTDOWN).expect("runs");
        assert_eq!(report.stop, StopReason::Shutdown);
        assert_eq!((report.episodes, report.steps, report.unfinished_episode_steps), (0, 40, 40));
        assert_eq!(sink.chunks.len(), 4, "nothing pending after a full chunk, so no extra chunk");
        assert!(sink.chunks.iter().all(|(m, ..)| !m.flags.ends_episode()));
        assert_eq!(report.mean_return, None);
    }

    #[test]
    fn a_policy_file_acts_as_its_weights_say() {
        use rand::SeedableRng;
        use stride_policy::linear::Init;
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let weights = stride_policy::weights::PolicyWeights {
            net: stride_policy::mlp::Mlp::new(
                &[3, 8, 2],
                Init::LecunNormal,
                Init::VarianceScalingUniform(1.0),
                &mut rng,
            ),
            head: stride_policy::tanh_gaussian::TanhGaussianHead::new(1),
            obs_dim: 3,
            dt: None,
            action_scale: 2.0,
            version: 7,
            step: 70,
        };
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("policy.safetensors");
        std::fs::write(&path, weights.to_safetensors().expect("bytes")).expect("write");
        let mut config = config();
        config.episodes = Some(1);
        config.policy.kind = crate::policy::PolicyKind::Learned;
        config.policy.weights = Some(path.clone());
        config.policy.deterministic = true;
        assert!(config.policy.problems("policy").is_empty());
        let mut sink = Collector::default();
        let report = collect(&config, &mut sink, &AtomicBool::new(false)).expect("runs");
        assert_eq!(report.steps, 150);
        // Every recorded action is the file's deterministic action at the recorded observation.
        let obs: Vec<f32> = sink.chunks.iter().flat_map(|(_, _, o)| o.iter().copied()).collect();
        for (step, (o, a)) in obs.chunks_exact(3).zip(&sink.actions).enumerate() {
            let want = weights.act(o, 0.01, true, &[]).expect("act")[0];
            assert!((want - a).abs() < 1e-6, "step {step}: {a} vs {want}");
        }
        // Both a learner and a file, or a file for a scripted policy: refused naming the field.
        config.policy.learner = Some("http://127.0.0.1:1".into());
        assert!(config.policy.problems("policy").iter().any(|p| p.contains("policy.weights")));
        config.policy.learner = None;
        config.policy.kind = crate::policy::PolicyKind::Scripted;
        assert!(config.policy.problems("policy").iter().any(|p| p.contains("policy.weights")));
        // A file that is not a policy is an error naming it.
        std::fs::write(&path, b"not a policy").expect("write");
        config.policy.kind = crate::policy::PolicyKind::Learned;
        let err = collect(&config, &mut Collector::default(), &AtomicBool::new(false)).unwrap_err();
        assert!(err.to_string().contains("policy.weights"), "{err}");
    }

    #[test]
    fn same_seed_same_data() {
        let mut config = config();
        config.episodes = Some(2);
        config.policy.noise.epsilon = 0.2;
        let run = |config: &ActorConfig| {
            let mut sink = Collector::default();
            collect(config, &mut sink, &AtomicBool::new(false)).expect("runs");
            // Each run is its own process incarnation; the data must not differ.
            let incarnations: std::collections::BTreeSet<u64> = sink.chunks.iter().map(|c| c.0.incarnation).collect();
            assert_eq!(incarnations.len(), 1, "one incarnation per run");
            sink.chunks.into_iter().map(|(meta, a, b)| (ChunkMeta { incarnation: 0, ..meta }, a, b)).collect::<Vec<_>>()
        };
        assert_eq!(run(&config), run(&config));
        let mut other = config.clone();
        other.seed += 1;
        assert_ne!(run(&config), run(&other));
    }

    #[test]
    fn first_episode_plays_a_long_runs_later_episodes() {
        // A policy that draws no random numbers: the scripted controller, noise off.
        let mut long = config();
        long.policy.noise =
            crate::policy::NoiseConfig { ou_sigma: 0.0, epsilon: 0.0, segment_rate_hz: 0.0, ..long.policy.noise };
        long.episodes = Some(5);
        let mut later = long.clone();
        later.first_episode = 3;
        later.episodes = Some(2);
        let run = |config: &ActorConfig| {
            let mut sink = Collector::default();
            let report = collect(config, &mut sink, &AtomicBool::new(false)).expect("runs");
            assert_eq!(report.episodes, config.episodes.expect("a budget"));
            sink.chunks.into_iter().map(|(meta, r, o)| (meta.episode_id, meta.first_step, r, o)).collect::<Vec<_>>()
        };
        let (all, tail) = (run(&long), run(&later));
        let expected: Vec<_> = all.into_iter().filter(|c| c.0 >= 3).collect();
        assert_eq!(expected.iter().map(|c| c.0).collect::<std::collections::BTreeSet<_>>(), [3, 4].into());
        assert_eq!(tail, expected, "episodes 3 and 4, numbered 3 and 4, with the same start states and steps");
        // Without the skip the same budget plays episodes 0 and 1: different starts.
        later.first_episode = 0;
        assert_ne!(run(&later)[0].3, tail[0].3);
        later.first_episode = crate::config::MAX_FIRST_EPISODE + 1;
        let err = collect(&later, &mut Collector::default(), &AtomicBool::new(false)).unwrap_err();
        assert!(err.to_string().contains("first_episode"), "{err}");
    }

    #[test]
    fn invalid_config_fails_before_any_step() {
        let mut config = config();
        config.policy.kind = crate::policy::PolicyKind::Learned;
        let mut sink = Collector::default();
        let err = collect(&config, &mut sink, &AtomicBool::new(false)).unwrap_err();
        assert!(err.to_string().contains("needs a learner"), "{err}");
        assert!(sink.chunks.is_empty());
        assert!(matches!(run(&config, &AtomicBool::new(false)), Err(ActorError::InvalidConfig { .. })));
    }

    #[test]
    fn realtime_pacing_follows_dt() {
        let mut config = config();
        config.realtime = true;
        config.env.dt = 0.005;
        config.env.episode_steps = Some(20);
        config.episodes = Some(1);
        let report = collect(&config, &mut Collector::default(), &AtomicBool::new(false)).expect("runs");
        assert!(report.elapsed >= Duration::from_millis(100), "{:?}", report.elapsed);
    }
}
