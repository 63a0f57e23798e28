//! The whole loop of `stride run` from one config, each service its own OS process.
//!
//! The replay starts first and reports its address through a ready file; actors
//! start once it serves (or, offline, the replay loads a dataset) and collect
//! with a live per-δt progress table. With a `[learner]` section, a learner
//! then trains on the data while one evaluator per δt follows its versions
//! (and, online, the collection actors keep adding data with its policy); the
//! final version is compared with the behaviour and random policies per δt,
//! printed as a table and written to `result.json` ([`crate::run_result`]).
//! Last, the actors and then the replay are stopped (SIGTERM: it closes its
//! MCAP segments). Ctrl-C or SIGTERM stops everything; children are killed on
//! any error path by the [`Supervisor`]'s drop.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use stride_proto::dt::Dt;
use stride_proto::pb::{self, replay_service_client::ReplayServiceClient};
use tracing::info;

use crate::companion_ids::Companion;
use crate::launch::{self, EvaluationPlan, Launch, episode_records};
use crate::output::emit;
use crate::run_config::RunConfig;
use crate::run_result::{DtResult, MeanReturn, RunResult};
use crate::supervisor::{GRACE, Supervisor};
use crate::{shutdown, summary};

/// How often the table refreshes.
const POLL: Duration = Duration::from_millis(500);
/// How often the table is logged when stderr is not a terminal.
const LOG_EVERY: Duration = Duration::from_secs(10);
/// Collection has stalled when no chunk arrives for this long while actors run.
const COLLECTION_STALL_TIMEOUT: Duration = Duration::from_secs(300);

/// Live per-δt bars: complete episodes of the budget, transitions as message.
struct Progress {
    multi: MultiProgress,
    bars: BTreeMap<Dt, ProgressBar>,
    terminal: bool,
    last_log: Instant,
}

impl Progress {
    fn new(config: &RunConfig) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let multi = MultiProgress::new();
        let mut bars = BTreeMap::new();
        let style = ProgressStyle::with_template("dt {prefix:>6} s [{bar:30}] {pos:>4}/{len} episodes  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
        let mut budgets: BTreeMap<Dt, u64> = BTreeMap::new();
        for actor in &config.actors {
            *budgets.entry(Dt::new(actor.env.dt)).or_insert(0) += actor.episodes.unwrap_or(0);
        }
        for (dt, episodes) in budgets {
            let bar = if terminal { multi.add(ProgressBar::new(episodes)) } else { ProgressBar::hidden() };
            bar.set_style(style.clone());
            bar.set_prefix(dt.to_string());
            bars.insert(dt, bar);
        }
        Self { multi, bars, terminal, last_log: Instant::now() }
    }

    fn update(&mut self, info: &pb::ReplayInfo) {
        for table in &info.tables {
            if let Some(bar) = self.bars.get(&Dt::new(table.dt)) {
                bar.set_position(table.complete_episodes);
                bar.set_message(format!("{} transitions", table.transitions));
            }
        }
        if !self.terminal && self.last_log.elapsed() >= LOG_EVERY {
            self.last_log = Instant::now();
            for t in &info.tables {
                info!(dt = t.dt, transitions = t.transitions, episodes = t.complete_episodes, "collecting");
            }
        }
    }

    fn finish(&self) {
        for bar in self.bars.values() {
            bar.finish();
        }
        let _ = self.multi.clear();
    }
}

/// Mean return of the episode records in `path`, restricted to `version` if
/// given, over the `last` episodes if given.
fn mean_return(path: &Path, version: Option<u64>, last: Option<usize>) -> anyhow::Result<MeanReturn> {
    let mut episodes: Vec<_> = episode_records(path)?
        .into_iter()
        .filter(|e| version.is_none_or(|want| e.policy_version == Some(want)))
        .collect();
    if let Some(n) = last {
        let skip = episodes.len().saturating_sub(n);
        episodes.drain(..skip);
    }
    let returns: Vec<f64> = episodes.iter().map(|e| e.episode_return).collect();
    let success: Vec<Option<f64>> = episodes.iter().map(|e| e.max_success).collect();
    Ok(MeanReturn::with_success(&returns, &success))
}

/// Trains the learner on the collected data while evaluators follow it, then
/// compares the final policy with the behaviour and random policies per δt.
fn train_and_evaluate(
    launch: &Launch<'_>,
    sup: &mut Supervisor,
    config: &RunConfig,
    learner: &stride_learner::LearnerConfig,
    (replays, replay_addrs): (&[usize], &[String]),
) -> anyhow::Result<String> {
    use stride_actor::PolicyKind;
    let run_dir = &config.run_dir;
    let mut learner = learner.clone();
    learner.replay = replay_addrs.iter().map(|a| format!("http://{a}")).collect();

    // One evaluator (deterministic, learned, not recording) and one random
    // baseline per collection actor, i.e. per δt.
    let mut plan = EvaluationPlan {
        learner: learner.clone(),
        evaluators: Vec::new(),
        companions: Vec::new(),
        final_episodes: config.evaluation.episodes,
    };
    let mut rows = Vec::new();
    for (i, actor) in config.actors.iter().enumerate() {
        // RunConfig::validate keeps the collection actors within one block.
        let companion = |kind: Companion| kind.actor_id(i).context("more collection actors than companion ids");
        let eval_metrics = run_dir.join(format!("eval-{}.jsonl", actor.actor_id));
        let eval =
            launch::evaluator(actor, companion(Companion::Evaluator)?, config.evaluation.episodes, &eval_metrics);
        plan.evaluators.push((format!("eval-{}", actor.actor_id), eval));
        let mut random = actor.clone();
        random.actor_id = companion(Companion::RandomBaseline)?;
        random.seed = Companion::RandomBaseline.seed(actor.seed, random.actor_id);
        random.episodes = Some(config.evaluation.episodes);
        random.total_steps = None;
        random.publish = false;
        random.policy =
            stride_actor::PolicyConfig { kind: PolicyKind::Random, ..stride_actor::PolicyConfig::default() };
        let random_metrics = run_dir.join(format!("random-{}.jsonl", actor.actor_id));
        let _ = std::fs::remove_file(&random_metrics);
        random.metrics_path = Some(random_metrics.clone());
        plan.companions.push((format!("random-{}", actor.actor_id), random));
        if config.online {
            // Online: the same actor, now following the learner, adds data while it trains.
            let mut online = actor.clone();
            online.actor_id = companion(Companion::Online)?;
            online.seed = Companion::Online.seed(actor.seed, online.actor_id);
            online.episodes = None;
            online.total_steps = None;
            online.policy = stride_actor::PolicyConfig {
                kind: PolicyKind::Learned,
                noise: actor.policy.noise.clone(),
                ..stride_actor::PolicyConfig::default()
            };
            online.metrics_path = Some(run_dir.join(format!("online-{}.jsonl", actor.actor_id)));
            // Like a robot: one step per δt of wall-clock time, so online data
            // arrives at the rate the control frequency implies (unless the run
            // makes a dataset as fast as the replay's rate limit lets it).
            online.realtime = config.online_actor.realtime;
            // It publishes where the actor it repeats does (the service
            // prefix came with the clone; an Insert route needs the address).
            online.replay = config.placed(actor, replay_addrs).replay;
            plan.companions.push((format!("online-{}", actor.actor_id), online));
        }
        rows.push((actor.env.dt, actor.metrics_path.clone(), eval_metrics, random_metrics));
    }
    // Offline mode: the behaviour policy's returns are the dataset's episodes,
    // those the replay keeps (its capacity evicts the oldest).
    let dataset_returns: Vec<(f64, MeanReturn)> = if config.dataset.is_empty() {
        Vec::new()
    } else {
        let capacity = config.replay.capacity_per_table;
        let (store, _, _, _) = crate::dataset_report::load_into(&config.dataset, false, capacity)?;
        store.tables().iter().map(|t| (t.key().dt_seconds(), MeanReturn::of(&t.finished_returns()))).collect()
    };

    let bar = if std::io::stderr().is_terminal() { ProgressBar::new(learner.updates) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("training [{bar:40}] {pos}/{len} updates  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let trained = launch.train_with_evaluators(sup, &plan, replays, &mut |latest| {
        bar.set_position(latest.step);
        bar.set_message(format!("policy version {}", latest.version));
    });
    bar.finish_and_clear();
    let final_version = trained?.version;
    write_pendulum_q_grid(config, &learner);

    let want = config.evaluation.episodes as usize;
    let mut per_dt = Vec::new();
    for (dt, behaviour, eval, random) in &rows {
        let behaviour = match dataset_returns.iter().find(|(d, _)| Dt::new(*d) == Dt::new(*dt)) {
            Some((_, mean)) => mean.clone(),
            None => behaviour.as_deref().map_or(Ok(MeanReturn::of(&[])), |p| mean_return(p, None, None))?,
        };
        per_dt.push(DtResult {
            dt: *dt,
            behaviour,
            random: mean_return(random, None, None)?,
            learned: mean_return(eval, Some(final_version), Some(want))?,
        });
    }
    let result = RunResult {
        episode_seconds: config.actors.first().and_then(|a| a.env.episode_seconds),
        final_version,
        method: config.learner.as_ref().map_or_else(|| "CQL adaptive".to_owned(), RunResult::method_of),
        per_dt,
    };
    result.write(run_dir)?;
    Ok(result.to_table(run_dir))
}

/// Q over the pendulum's state grid from the final checkpoint, for `stride
/// plot` (the paper's figure 9); a run of another environment has none.
fn write_pendulum_q_grid(config: &RunConfig, learner: &stride_learner::LearnerConfig) {
    use crate::q_grid;
    let (Some(dir), true) = (
        &learner.checkpoint_dir,
        config.actors.iter().all(|a| a.env.name == stride_actor::EnvName::Pendulum && a.python.is_none()),
    ) else {
        return;
    };
    let dts = crate::run_config::distinct_dts(&config.actors);
    let written = q_grid::pendulum_q_grid(learner, dir, &dts, &dts)
        .and_then(|grids| q_grid::write_q_grid(&config.run_dir.join("q-grid.jsonl"), &grids));
    if let Err(e) = written {
        tracing::warn!(error = format!("{e:#}"), "no Q grid for this run");
    }
}

/// The `Info` of every shard as one replay's (tables of one `(env, δt)` on
/// several shards added up), or `None` if a shard does not answer within a
/// few seconds.
fn replay_info(
    blocking: &stride_service::client::Blocking,
    clients: &mut [ReplayServiceClient<stride_service::client::Authed>],
) -> Option<pb::ReplayInfo> {
    let mut infos = Vec::with_capacity(clients.len());
    for client in clients {
        let call = blocking.within("Info", Duration::from_secs(5), client.info(pb::InfoRequest {}));
        infos.push(call.ok()?.ok()?.into_inner());
    }
    Some(stride_proto::replay_info::merge_shards(&infos))
}

/// Runs the whole multi-process job of a validated `config`.
pub fn execute(mut config: RunConfig) -> anyhow::Result<()> {
    let tag = format!("run-{}", std::process::id());
    config.resolve(&tag)?;
    let run_dir = config.run_dir.clone();
    let logs = run_dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let exe: PathBuf = std::env::current_exe().context("locating the stride binary")?;
    let flag = shutdown::signal_flag()?;

    let launch = Launch { exe: &exe, dir: &run_dir, logs: &logs, stop: &flag };
    let mut sup = Supervisor::default();
    let shard_configs = config.shard_replays();
    let (mut replays, mut addrs) = (Vec::new(), Vec::new());
    for (i, shard) in shard_configs.iter().enumerate() {
        let name = if shard_configs.len() == 1 { "replay".to_owned() } else { format!("replay-{i}") };
        let (replay, addr) = launch.start_named_server(&mut sup, "replay", &name, shard)?;
        info!(%addr, run_dir = %run_dir.display(), prefix = %shard.service_prefix, name, "replay serving");
        replays.push(replay);
        addrs.push(addr);
    }

    let mut actors = Vec::new();
    // Offline mode collects nothing: the replay serves the dataset.
    let collectors = if config.dataset.is_empty() { config.actors.as_slice() } else { &[] };
    for actor in collectors {
        let placed = config.placed(actor, &addrs);
        actors.push(launch.spawn_actor(&mut sup, &format!("actor-{}", actor.actor_id), &placed)?);
    }

    let blocking = stride_service::client::Blocking::new()?;
    // Reads take the read token, else the write token (the replay accepts either).
    let read_token = config.replay.read_token_file.as_deref().or(config.replay.serving.token_file.as_deref());
    let token = stride_service::auth::BearerToken::from_optional_file(read_token)?;
    let mut clients = Vec::with_capacity(addrs.len());
    for addr in &addrs {
        let url = format!("http://{addr}");
        let channel = blocking
            .within("connecting to the replay", Duration::from_secs(30), async {
                stride_proto::tonic::transport::Endpoint::from_shared(url)?.connect().await
            })?
            .with_context(|| format!("connecting to the replay at {addr}"))?;
        clients.push(ReplayServiceClient::new(stride_service::client::authed(channel, token.clone())));
    }
    let mut progress = Progress::new(&config);
    let started = Instant::now();
    let (mut seen_chunks, mut moved_at) = (0, Instant::now());
    let outcome = loop {
        if let Some(info) = replay_info(&blocking, &mut clients) {
            progress.update(&info);
            if info.accepted_chunks != seen_chunks {
                (seen_chunks, moved_at) = (info.accepted_chunks, Instant::now());
            }
        }
        if flag.load(Ordering::Relaxed) {
            break Err(anyhow::anyhow!("interrupted"));
        }
        if let Err(e) = sup.check(&replays, &actors) {
            break Err(e);
        }
        if actors.iter().all(|&idx| sup.exited(idx)) {
            break Ok(());
        }
        if moved_at.elapsed() > COLLECTION_STALL_TIMEOUT {
            break Err(anyhow::anyhow!(
                "no chunk reached the replay for {COLLECTION_STALL_TIMEOUT:?} while actors ran; see {}",
                logs.display()
            ));
        }
        std::thread::sleep(POLL);
    };
    // Actors have exited; let the replay drain what they sent before reading the
    // final table (accepted chunks stable over a few polls).
    let mut final_info: Option<pb::ReplayInfo> = None;
    let mut stable = 0;
    while outcome.is_ok() && stable < 3 {
        std::thread::sleep(Duration::from_millis(100));
        let info = replay_info(&blocking, &mut clients);
        let same = info.as_ref().map(|i| i.accepted_chunks) == final_info.as_ref().map(|i| i.accepted_chunks);
        stable = if same { stable + 1 } else { 0 };
        final_info = info;
    }
    if final_info.is_none() {
        final_info = replay_info(&blocking, &mut clients);
    }
    if let Some(info) = &final_info {
        progress.update(info);
    }
    progress.finish();
    // Close the connections so the replays' graceful stop does not wait on them.
    drop(clients);
    let comparison = match (&outcome, &config.learner) {
        (Ok(()), Some(learner)) => Some(train_and_evaluate(&launch, &mut sup, &config, learner, (&replays, &addrs))),
        _ => None,
    };
    // The connection tasks live on this runtime: dropping it closes the sockets.
    drop(blocking);
    // Stop the actors first, then the replay, so the replay records everything.
    sup.stop_all(&actors, GRACE);
    for &replay in &replays {
        sup.terminate(replay);
    }
    let replay_status: Vec<_> = replays.iter().map(|&replay| sup.wait(replay, GRACE)).collect();
    if let Some(info) = &final_info {
        emit(&summary::replay_table(info))?;
    }
    if let Some(record) = &config.replay.record {
        let shards = if replays.len() > 1 { "shard-*/" } else { "" };
        emit(&format!(
            "dataset: {}/{shards}*.mcap   logs: {}   ({:.1} s)\n",
            record.dir.display(),
            logs.display(),
            started.elapsed().as_secs_f64()
        ))?;
    }
    outcome?;
    if let Some(comparison) = comparison {
        emit(&comparison?)?;
    }
    if !replay_status.iter().all(|status| status.is_some_and(|s| s.success())) {
        bail!("a replay did not stop cleanly ({replay_status:?}); see the replay logs in {}", logs.display());
    }
    Ok(())
}
