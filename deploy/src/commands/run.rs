//! `stride run`: one replay and one actor per δt as separate OS processes from
//! one config, a live per-δt progress table, and a clean stop.
//!
//! The replay starts first and reports its address through a ready file; actors
//! start once it serves. When every actor has spent its episode budget the
//! replay is stopped (SIGTERM: it closes its MCAP segments) and the final table
//! is printed. Ctrl-C or SIGTERM stops everything; children are killed on any
//! error path by the [`Supervisor`]'s drop.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use stride_proto::pb::{self, replay_service_client::ReplayServiceClient};
use tracing::info;

use crate::cli::RunArgs;
use crate::commands::emit;
use crate::run_config::RunConfig;
use crate::supervisor::{GRACE, Supervisor};
use crate::{shutdown, summary};

/// How long the replay may take to load datasets and start serving.
const REPLAY_START_TIMEOUT: Duration = Duration::from_secs(300);
/// How often the table refreshes.
const POLL: Duration = Duration::from_millis(500);
/// How often the table is logged when stderr is not a terminal.
const LOG_EVERY: Duration = Duration::from_secs(10);

fn write_toml<T: serde::Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    std::fs::write(path, toml::to_string_pretty(value)?).with_context(|| format!("writing {}", path.display()))
}

fn wait_for_ready(
    sup: &mut Supervisor,
    replay: usize,
    ready: &Path,
    flag: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<String> {
    let deadline = Instant::now() + REPLAY_START_TIMEOUT;
    loop {
        if let Ok(addr) = std::fs::read_to_string(ready) {
            return Ok(addr.trim().to_owned());
        }
        if let Some(status) = sup.poll(replay)? {
            let (_, log) = sup.describe(replay);
            bail!("replay exited before serving ({status}); see {}", log.display());
        }
        if flag.load(Ordering::Relaxed) {
            bail!("interrupted while the replay was starting");
        }
        if Instant::now() > deadline {
            bail!("replay did not serve within {REPLAY_START_TIMEOUT:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Live per-δt bars: complete episodes of the budget, transitions as message.
struct Progress {
    multi: MultiProgress,
    bars: BTreeMap<u64, ProgressBar>,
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
        let mut budgets: BTreeMap<u64, (f64, u64)> = BTreeMap::new();
        for actor in &config.actors {
            let entry = budgets.entry(actor.env.dt.to_bits()).or_insert((actor.env.dt, 0));
            entry.1 += actor.episodes.unwrap_or(0);
        }
        for (key, (dt, episodes)) in budgets {
            let bar = if terminal { multi.add(ProgressBar::new(episodes)) } else { ProgressBar::hidden() };
            bar.set_style(style.clone());
            bar.set_prefix(dt.to_string());
            bars.insert(key, bar);
        }
        Self { multi, bars, terminal, last_log: Instant::now() }
    }

    fn update(&mut self, info: &pb::ReplayInfo) {
        for table in &info.tables {
            if let Some(bar) = self.bars.get(&table.dt.to_bits()) {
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

/// Runs the whole multi-process job.
pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let mut config = RunConfig::load(args.config.as_deref())?;
    if let Some(dir) = &args.run_dir {
        config.run_dir = dir.clone();
    }
    if args.print_config {
        return emit(&toml::to_string_pretty(&config)?);
    }
    let tag = format!("run-{}", std::process::id());
    config.resolve(&tag);
    let run_dir = config.run_dir.clone();
    let logs = run_dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let ready = run_dir.join("replay.addr");
    let _ = std::fs::remove_file(&ready);
    let exe: PathBuf = std::env::current_exe().context("locating the stride binary")?;
    let flag = shutdown::signal_flag()?;

    let mut sup = Supervisor::default();
    let replay_toml = run_dir.join("replay.toml");
    write_toml(&replay_toml, &config.replay)?;
    let replay_args = vec![
        "replay".into(),
        "--config".into(),
        replay_toml.display().to_string(),
        "--ready-file".into(),
        ready.display().to_string(),
    ];
    let replay = sup.spawn("replay", &exe, &replay_args, &logs.join("replay.log"))?;
    let addr = wait_for_ready(&mut sup, replay, &ready, &flag)?;
    info!(%addr, run_dir = %run_dir.display(), prefix = %config.replay.service_prefix, "replay serving");

    let mut actors = Vec::new();
    for actor in &config.actors {
        let path = run_dir.join(format!("actor-{}.toml", actor.actor_id));
        write_toml(&path, actor)?;
        let name = format!("actor-{}", actor.actor_id);
        let args = vec!["actor".into(), "--config".into(), path.display().to_string()];
        actors.push(sup.spawn(&name, &exe, &args, &logs.join(format!("{name}.log")))?);
    }

    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let mut client = runtime
        .block_on(ReplayServiceClient::connect(format!("http://{addr}")))
        .with_context(|| format!("connecting to the replay at {addr}"))?;
    let mut progress = Progress::new(&config);
    let started = Instant::now();
    let outcome = loop {
        if let Ok(info) = runtime.block_on(client.info(pb::InfoRequest {})) {
            progress.update(info.get_ref());
        }
        if flag.load(Ordering::Relaxed) {
            break Err(anyhow::anyhow!("interrupted"));
        }
        if let Some(status) = sup.poll(replay)? {
            break Err(anyhow::anyhow!("replay exited early ({status}); see {}", logs.join("replay.log").display()));
        }
        let mut running = 0;
        let mut failed = None;
        for &idx in &actors {
            match sup.poll(idx)? {
                None => running += 1,
                Some(status) if !status.success() => failed = Some((idx, status)),
                Some(_) => {}
            }
        }
        if let Some((idx, status)) = failed {
            let (name, log) = sup.describe(idx);
            break Err(anyhow::anyhow!("{name} failed ({status}); see {}", log.display()));
        }
        if running == 0 {
            break Ok(());
        }
        std::thread::sleep(POLL);
    };
    // Actors have exited; let the replay drain what they sent before reading the
    // final table (accepted chunks stable over a few polls).
    let mut final_info: Option<pb::ReplayInfo> = None;
    let mut stable = 0;
    while outcome.is_ok() && stable < 3 {
        std::thread::sleep(Duration::from_millis(100));
        let info = runtime.block_on(client.info(pb::InfoRequest {})).map(|r| r.into_inner()).ok();
        let same = info.as_ref().map(|i| i.accepted_chunks) == final_info.as_ref().map(|i| i.accepted_chunks);
        stable = if same { stable + 1 } else { 0 };
        final_info = info;
    }
    if final_info.is_none() {
        final_info = runtime.block_on(client.info(pb::InfoRequest {})).map(|r| r.into_inner()).ok();
    }
    if let Some(info) = &final_info {
        progress.update(info);
    }
    progress.finish();
    // Close the connection so the replay's graceful stop does not wait on it.
    drop(client);
    // The connection task lives on this runtime: dropping it closes the socket.
    drop(runtime);
    // Stop the actors first, then the replay, so the replay records everything.
    for &idx in &actors {
        sup.terminate(idx);
    }
    for &idx in &actors {
        sup.wait(idx, GRACE);
    }
    sup.terminate(replay);
    let replay_status = sup.wait(replay, GRACE);
    if let Some(info) = &final_info {
        emit(&summary::replay_table(info))?;
    }
    if let Some(record) = &config.replay.record {
        emit(&format!(
            "dataset: {}/*.mcap   logs: {}   ({:.1} s)\n",
            record.dir.display(),
            logs.display(),
            started.elapsed().as_secs_f64()
        ))?;
    }
    outcome?;
    if !replay_status.is_some_and(|s| s.success()) {
        bail!("replay did not stop cleanly ({replay_status:?}); see {}", logs.join("replay.log").display());
    }
    Ok(())
}
