//! Drives the actor's public API over real iceoryx2 shared memory.
//!
//! The test side plays the replay: it opens the chunk service with
//! `stride_proto::chunk_channel::open_chunk_service` (the proto `ChunkHeader`
//! type, so this also proves the actor's publishing header is compatible),
//! subscribes, and checks every chunk it receives. Each test uses its own
//! service prefix and drops all ports and nodes before returning.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail, ensure};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use stride_actor::{
    ActorConfig, ActorError, ActorReport, ChunkPublisher, PublisherSettings, StopReason, SubscriberWait,
};
use stride_proto::chunk_channel::{
    AckService, ChannelNames, ChunkService, ReadyEvent, open_ack_service, open_chunk_service, open_ready_event,
};
use stride_proto::chunk_layout::encode_env_id;
use stride_proto::{CHUNK_SCHEMA_VERSION, ChunkAck, ChunkFlags, ChunkHeader, ChunkView};

/// Upper bound for any single test's wait.
const TEST_TIMEOUT: Duration = Duration::from_secs(60);

fn unique_prefix() -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    format!("stride-test/actor-{}-{n}-{nanos}", std::process::id())
}

/// The replay's side of the data plane, as a test needs it.
struct FakeReplay {
    // Field order is drop order: ports, then services, then the node.
    subscriber: Subscriber<ipc::Service, [f32], ChunkHeader>,
    listener: Listener<ipc::Service>,
    receipts: iceoryx2::port::publisher::Publisher<ipc::Service, ChunkAck, ()>,
    _chunks: ChunkService,
    _ready: ReadyEvent,
    _acks: AckService,
    _node: Node<ipc::Service>,
    received: Vec<(ChunkHeader, Vec<f32>)>,
    wakeups: usize,
}

impl FakeReplay {
    fn open(prefix: &str) -> Result<Self> {
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("{e:?}"))
            .context("create test node")?;
        let names = ChannelNames::new(prefix);
        let chunks = open_chunk_service(&node, &names)?;
        let ready = open_ready_event(&node, &names)?;
        let subscriber = chunks.subscriber_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let listener = ready.listener_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let acks = open_ack_service(&node, &names)?;
        let receipts = acks.publisher_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        Ok(Self {
            subscriber,
            listener,
            receipts,
            _chunks: chunks,
            _ready: ready,
            _acks: acks,
            _node: node,
            received: Vec::new(),
            wakeups: 0,
        })
    }

    /// Waits up to `wait` for a notification, takes every queued chunk, and
    /// confirms them to their actors as the replay does.
    fn poll(&mut self, wait: Duration) -> Result<usize> {
        let mut woke = 0;
        // A zero socket timeout would block forever: use the non-blocking call for it.
        let waited = if wait.is_zero() {
            self.listener.try_wait(|_| woke += 1)
        } else {
            self.listener.timed_wait(|_| woke += 1, wait)
        };
        waited.map_err(|e| anyhow::anyhow!("{e:?}"))?;
        self.wakeups += woke;
        let before = self.received.len();
        while let Some(sample) = self.subscriber.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            self.received.push((*sample.user_header(), sample.payload().to_vec()));
        }
        if let Some((last, _)) = self.received.last().filter(|_| self.received.len() > before) {
            let ack = ChunkAck {
                actor_id: last.actor_id,
                reserved: 0,
                highest_sequence: last.sequence,
                chunks: self.received.len() as u64,
                incarnation: last.incarnation,
            };
            self.receipts.send_copy(ack).map_err(|e| anyhow::anyhow!("{e:?}"))?;
        }
        Ok(self.received.len() - before)
    }
}

/// Runs the actor on its own thread; the receiver yields its result.
fn spawn_actor(config: ActorConfig, shutdown: Arc<AtomicBool>) -> mpsc::Receiver<stride_actor::Result<ActorReport>> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        // The receiver may have given up already; nothing to do then.
        let _ = tx.send(stride_actor::run(&config, &shutdown));
    });
    rx
}

/// Receives until the actor returns and the queue is empty.
fn receive_until_done(
    replay: &mut FakeReplay,
    actor: &mpsc::Receiver<stride_actor::Result<ActorReport>>,
    mut on_chunk: impl FnMut(usize),
) -> Result<ActorReport> {
    let deadline = Instant::now() + TEST_TIMEOUT;
    loop {
        replay.poll(Duration::from_millis(20))?;
        on_chunk(replay.received.len());
        if let Ok(result) = actor.try_recv() {
            replay.poll(Duration::ZERO)?;
            return Ok(result?);
        }
        if Instant::now() > deadline {
            bail!("actor did not finish within {TEST_TIMEOUT:?}");
        }
    }
}

/// Checks sequence numbers, flags and step continuity; returns the episode lengths
/// and whether each episode ended.
fn reassemble(chunks: &[(ChunkHeader, Vec<f32>)], actor_id: u32) -> Result<Vec<(u64, bool)>> {
    let mut episodes: Vec<(u64, bool)> = Vec::new();
    for (i, (header, payload)) in chunks.iter().enumerate() {
        let view = ChunkView::from_shm(header, payload).context("layout")?;
        let meta = &view.meta;
        ensure!(meta.sequence == i as u64, "chunk {i} has sequence {}", meta.sequence);
        ensure!(meta.actor_id == actor_id && meta.schema_version == CHUNK_SCHEMA_VERSION);
        ensure!(meta.env_id == "pendulum" && (meta.obs_dim, meta.act_dim) == (3, 1));
        ensure!(view.obs.iter().chain(view.act).chain(view.reward).all(|x| x.is_finite()));
        if meta.flags.episode_start() {
            ensure!(episodes.last().is_none_or(|&(_, ended)| ended), "episode {} never ended", episodes.len());
            ensure!(meta.first_step == 0 && meta.episode_id == episodes.len() as u64);
            episodes.push((0, false));
        }
        let Some(episode) = episodes.last_mut() else { bail!("first chunk does not start an episode") };
        ensure!(!episode.1, "chunk {i} continues an ended episode");
        ensure!(meta.first_step == episode.0, "chunk {i} starts at {} not {}", meta.first_step, episode.0);
        episode.0 += u64::from(meta.step_count);
        episode.1 = meta.flags.ends_episode();
        ensure!(view.final_obs.is_some() == meta.flags.ends_episode());
    }
    Ok(episodes)
}

fn actor_config(prefix: &str) -> ActorConfig {
    let mut config = ActorConfig::new(11, 2024);
    config.service_prefix = prefix.to_owned();
    config.env.dt = 0.01;
    config.env.episode_steps = Some(150);
    config.chunk_steps = 64;
    config.wait_for_replay_seconds = 10.0;
    config.policy.noise.epsilon = 0.1;
    config
}

#[test]
fn two_episodes_arrive_complete_and_in_order() -> Result<()> {
    let prefix = unique_prefix();
    let mut replay = FakeReplay::open(&prefix)?;
    let mut config = actor_config(&prefix);
    config.episodes = Some(2);
    let actor = spawn_actor(config, Arc::new(AtomicBool::new(false)));
    let report = receive_until_done(&mut replay, &actor, |_| {})?;

    assert_eq!(report.stop, StopReason::Budget);
    assert!(report.confirmed, "the actor saw the receipt of its last chunk");
    assert_eq!((report.episodes, report.steps, report.chunks), (2, 300, 6));
    let episodes = reassemble(&replay.received, 11)?;
    assert_eq!(episodes, [(150, true), (150, true)]);
    for (header, _) in &replay.received {
        let flags = ChunkFlags(header.flags);
        assert!(!flags.terminal(), "the pendulum never terminates");
        assert_eq!(flags.truncated(), header.step_count == 22, "only the last chunk of each episode is cut");
    }
    let stats = report.publisher.context("run reports publisher stats")?;
    assert_eq!((stats.chunks_sent, stats.chunks_unreceived), (6, 0));
    assert!(stats.notifications >= 2, "every episode end is notified: {stats:?}");
    assert!(replay.wakeups >= 1, "the replay was woken");
    Ok(())
}

#[test]
fn shutdown_publishes_the_unfinished_episode_and_returns() -> Result<()> {
    let prefix = unique_prefix();
    let mut replay = FakeReplay::open(&prefix)?;
    let mut config = actor_config(&prefix);
    config.chunk_steps = 50;
    config.realtime = true; // slow enough that shutdown lands mid-episode
    let shutdown = Arc::new(AtomicBool::new(false));
    let actor = spawn_actor(config, Arc::clone(&shutdown));
    let report = receive_until_done(&mut replay, &actor, |n| {
        if n >= 4 {
            shutdown.store(true, Ordering::Relaxed);
        }
    })?;

    assert_eq!(report.stop, StopReason::Shutdown);
    assert_eq!(report.chunks, replay.received.len() as u64);
    let episodes = reassemble(&replay.received, 11)?;
    let complete: Vec<_> = episodes.iter().filter(|(_, ended)| *ended).collect();
    assert_eq!(complete.len() as u64, report.episodes);
    assert!(complete.iter().all(|(len, _)| *len == 150));
    let unfinished = episodes.last().filter(|(_, ended)| !ended).map_or(0, |(len, _)| *len);
    assert_eq!(unfinished, report.unfinished_episode_steps);
    assert_eq!(report.steps, report.episodes * 150 + unfinished);
    Ok(())
}

/// Set once the actor logs that a send is waiting on the replay (blocked by
/// back-pressure, or resending to a subscriber that does not receive): the
/// observable sign that the replay's queue is full.
#[derive(Clone, Default)]
struct WaitingFlag(Arc<AtomicBool>);

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for WaitingFlag {
    fn on_event(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        struct Message(bool);
        impl tracing::field::Visit for Message {
            fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
                self.0 |= field.name() == "message" && format!("{value:?}").contains("actor waiting");
            }
        }
        let mut message = Message(false);
        event.record(&mut message);
        if *event.metadata().level() == tracing::Level::WARN && message.0 {
            self.0.store(true, Ordering::Relaxed);
        }
    }
}

/// Lets an unbudgeted actor run into a replay that stops reading after `read_first`
/// chunks (0: never reads), then shuts it down; returns the report and chunks read.
fn stall_then_shutdown(read_first: usize) -> Result<(ActorReport, usize)> {
    use tracing_subscriber::layer::SubscriberExt as _;
    let prefix = unique_prefix();
    let mut replay = FakeReplay::open(&prefix)?;
    let shutdown = Arc::new(AtomicBool::new(false));
    let waiting = WaitingFlag::default();
    let (tx, actor) = mpsc::channel();
    let (config, stop, flag) = (actor_config(&prefix), Arc::clone(&shutdown), waiting.clone());
    std::thread::spawn(move || {
        // The actor's own log, seen from its thread only.
        let _log = tracing::subscriber::set_default(tracing_subscriber::registry().with(flag));
        let _ = tx.send(stride_actor::run(&config, &stop));
    });
    let deadline = Instant::now() + TEST_TIMEOUT;
    while replay.received.len() < read_first {
        replay.poll(Duration::from_millis(5))?;
        ensure!(Instant::now() < deadline, "no chunks arrived");
    }
    // The queue fills and the actor says it is waiting.
    loop {
        match actor.recv_timeout(Duration::from_millis(5)) {
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            other => bail!("an unbudgeted actor only stops on shutdown: {other:?}"),
        }
        if waiting.0.load(Ordering::Relaxed) {
            break;
        }
        ensure!(Instant::now() < deadline, "the actor never waited on the full queue");
    }
    shutdown.store(true, Ordering::Relaxed);
    let report = actor.recv_timeout(Duration::from_secs(10)).context("actor stuck in back-pressure")??;
    let read = replay.received.len();
    drop(replay);
    Ok((report, read))
}

#[test]
fn shutdown_unblocks_an_actor_held_by_backpressure() -> Result<()> {
    let queue = stride_proto::chunk_channel::SUBSCRIBER_BUFFER as u64;
    // A replay that received once: iceoryx2 blocks the publisher (back-pressure handler).
    let (report, read) = stall_then_shutdown(1)?;
    assert_eq!(report.stop, StopReason::Shutdown);
    let stats = report.publisher.context("stats")?;
    assert_eq!(stats.chunks_unreceived, 0, "{stats:?}");
    assert_eq!(report.chunks, read as u64 + queue, "read + a full queue; the blocked chunk is abandoned");
    assert!(!report.confirmed, "the stalled replay never confirmed the queued chunks");
    // A replay that subscribed but never received: iceoryx2 drops, the publisher resends.
    let (report, read) = stall_then_shutdown(0)?;
    assert_eq!((report.stop, read), (StopReason::Shutdown, 0));
    let stats = report.publisher.context("stats")?;
    assert_eq!(stats.chunks_unreceived, 0, "{stats:?}");
    assert!(stats.resends > 0, "{stats:?}");
    assert_eq!(report.chunks, queue);
    Ok(())
}

#[test]
fn raw_chunks_arrive_unchecked() -> Result<()> {
    let prefix = unique_prefix();
    let mut replay = FakeReplay::open(&prefix)?;
    let mut publisher = ChunkPublisher::new(&PublisherSettings {
        actor_id: 12,
        service_prefix: prefix.clone(),
        max_payload_len: 16,
        notify_interval: Duration::from_secs(3600),
    })?;
    let never = AtomicBool::new(false);
    assert_eq!(publisher.wait_for_subscriber(Duration::from_secs(5), &never)?, SubscriberWait::Connected);
    let header = ChunkHeader {
        schema_version: CHUNK_SCHEMA_VERSION,
        incarnation: 1,
        actor_id: 12,
        sequence: 0,
        episode_id: 0,
        first_step: 0,
        dt: 0.02,
        env_id: encode_env_id("pendulum").context("fits")?,
        obs_dim: 3,
        act_dim: 1,
        step_count: 2,
        flags: ChunkFlags::EPISODE_START,
        record_bytes: 0,
        reserved: 0,
    };
    let good = [1.0, 0.0, 0.1, 0.9, 0.1, 0.2, 0.5, -0.5, 0.0, 1.0];
    publisher.publish_raw(&header, &good)?;
    publisher.publish_raw(&ChunkHeader { sequence: 1, ..header }, &good[..7])?; // truncated
    publisher.publish_raw(&ChunkHeader { sequence: 2, obs_dim: 4, ..header }, &good)?; // wrong dims
    let mut nan = good;
    nan[3] = f32::NAN;
    publisher.publish_raw(&ChunkHeader { sequence: 3, ..header }, &nan)?;
    publisher.publish_raw(&ChunkHeader { sequence: 4, step_count: 100, ..header }, &[0.0; 500])?; // grows the segment
    // One notification for the first chunk; the throttle holds the rest until flushed.
    assert_eq!(publisher.stats().notifications, 1);
    publisher.flush_notify()?;
    assert_eq!(publisher.stats().notifications, 2);

    let deadline = Instant::now() + TEST_TIMEOUT;
    while replay.received.len() < 5 && Instant::now() < deadline {
        replay.poll(Duration::from_millis(20))?;
    }
    let got = &replay.received;
    assert_eq!(got.len(), 5);
    assert!(ChunkView::from_shm(&got[0].0, &got[0].1).is_ok());
    assert_eq!(ChunkView::from_shm(&got[1].0, &got[1].1).map_err(|e| e.field()), Err("payload"));
    assert!(ChunkView::from_shm(&got[2].0, &got[2].1).is_err());
    assert!(got[3].1[3].is_nan(), "NaN arrives as sent; the replay must reject it");
    assert_eq!(got[4].1.len(), 500);
    assert_eq!(got.iter().map(|(h, _)| h.sequence).collect::<Vec<_>>(), [0, 1, 2, 3, 4]);
    drop(publisher);
    drop(replay);
    Ok(())
}

#[test]
fn waiting_for_a_missing_replay_times_out_or_stops_on_shutdown() -> Result<()> {
    let prefix = unique_prefix();
    let publisher = ChunkPublisher::new(&PublisherSettings {
        actor_id: 13,
        service_prefix: prefix,
        max_payload_len: 16,
        notify_interval: Duration::from_millis(1),
    })?;
    let started = Instant::now();
    let err = publisher.wait_for_subscriber(Duration::from_millis(100), &AtomicBool::new(false)).unwrap_err();
    assert!(matches!(err, ActorError::NoReplay { .. }), "{err}");
    assert!(started.elapsed() < Duration::from_secs(5));
    let shutdown = AtomicBool::new(true);
    assert_eq!(publisher.wait_for_subscriber(Duration::from_secs(30), &shutdown)?, SubscriberWait::Shutdown);
    Ok(())
}
