//! Recordings carry their own provenance: every episode's first chunk holds
//! its record (what made it and how to make it again), `stride inspect`
//! prints it, and `stride resimulate` plays every episode again from the files
//! alone and gets the recorded observations and rewards back bit for bit.
//! A recording without records is refused by name. (The Python actors' side,
//! door-open, is in `python_actor.rs`.)

use std::collections::BTreeSet;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use anyhow::ensure;
use stride_proto::pb::Chunk;
use stride_replay::config::RecordConfig;
use stride_replay::recorder::Recorder;
use stride_tests::{ChildGuard, stride_bin};

/// A run that records two noisy pendulum actors (δt 0.02 and 0.005).
fn pendulum_run_config(run_dir: &Path) -> String {
    let actor = |id: u32, dt: f64| {
        format!(
            "[[actors]]\nactor_id = {id}\nseed = {}\nepisodes = 3\nchunk_steps = 40\n[actors.env]\nname = \"pendulum\"\n\
             dt = {dt}\nepisode_seconds = 2.0\n[actors.policy]\nkind = \"scripted\"\n\
             [actors.policy.noise]\nou_sigma = 1.0\nepsilon = 0.1\n\n",
            70 + id
        )
    };
    format!(
        "run_dir = \"{}\"\n\n[replay]\nlisten = \"127.0.0.1:0\"\nmin_size = 64\n\n[replay.record]\ndir = \"data\"\n\
         segment_bytes = 20000\n\n{}{}[learner]\nhidden = [16, 16]\nbatch_size = 64\nupdates = 100\npublish_every = 50\n\
         metrics_every = 50\n\n[evaluation]\nepisodes = 1\n",
        run_dir.display(),
        actor(0, 0.02),
        actor(1, 0.005)
    )
}

/// (actor, incarnation, episode).
type EpisodeKey = (u32, u64, u64);

/// Episodes (actor, incarnation, episode) with a chunk in the MCAP file
/// `path`, and those whose record the file holds (in their first chunk or in a
/// `stride.episode` metadata record).
fn episodes_and_records(path: &Path) -> anyhow::Result<(BTreeSet<EpisodeKey>, BTreeSet<EpisodeKey>)> {
    use prost::Message as _;
    let bytes = std::fs::read(path)?;
    let (mut episodes, mut records) = (BTreeSet::new(), BTreeSet::new());
    for record in mcap::read::LinearReader::new(&bytes)? {
        match record? {
            mcap::records::Record::Metadata(m) if m.name == stride_replay::recorder::EPISODE_METADATA => {
                let key = |k: &str| m.metadata.get(k).and_then(|v| v.parse::<u64>().ok()).unwrap_or(u64::MAX);
                let parsed =
                    stride_proto::episode_record::EpisodeRecord::parse(m.metadata["episode_record"].as_bytes())?;
                ensure!(parsed.episode.index == key("episode_id"), "the metadata names its episode");
                records.insert((key("actor_id") as u32, key("incarnation"), key("episode_id")));
            }
            mcap::records::Record::Chunk { header, data } => {
                for inner in mcap::read::ChunkReader::new(header, &data)? {
                    if let mcap::records::Record::Message { data, .. } = inner? {
                        let c = Chunk::decode(data.as_ref())?;
                        episodes.insert((c.actor_id, c.incarnation, c.episode_id));
                        if c.episode_start && !c.episode_record.is_empty() {
                            records.insert((c.actor_id, c.incarnation, c.episode_id));
                        }
                    }
                }
            }
            _ => {}
        }
    }
    Ok((episodes, records))
}

fn stride(args: &[&str]) -> anyhow::Result<(bool, String)> {
    let out = Command::new(stride_bin()).args(args).output()?;
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    Ok((out.status.success(), text))
}

#[test]
fn pendulum_recordings_carry_their_provenance_and_re_simulate_bit_for_bit() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let run_dir = tmp.path().join("run");
    let config = tmp.path().join("pendulum.toml");
    std::fs::write(&config, pendulum_run_config(&run_dir))?;
    let mut run = ChildGuard::spawn("run", &["run", config.to_str().unwrap()], &tmp.path().join("run.log"))?;
    ensure!(run.wait(Duration::from_secs(300))?.success(), "{}", run.log());
    // The files alone, copied away from the run directory and its configs.
    let shared = tmp.path().join("shared");
    std::fs::create_dir(&shared)?;
    let mut files = 0;
    let mut continued = 0;
    for path in stride_replay::dataset::expand_patterns(&[format!("{}/data/**/*.mcap", run_dir.display())])? {
        // Every file says what made each episode it holds, also one that began in an earlier file.
        let (episodes, records) = episodes_and_records(&path)?;
        ensure!(episodes.is_subset(&records), "{}: {episodes:?} but records of {records:?}", path.display());
        continued += episodes.len();
        std::fs::copy(&path, shared.join(format!("{files}.mcap")))?;
        files += 1;
    }
    ensure!(files >= 2 && continued > 6, "small segments: episodes span files ({files} file(s), {continued})");
    std::fs::remove_dir_all(&run_dir)?;
    let pattern = format!("{}/*.mcap", shared.display());

    let (ok, inspect) = stride(&["inspect", &pattern, "--records"])?;
    ensure!(ok, "{inspect}");
    ensure!(inspect.contains("provenance: 2 actor process(es), 0 episode(s) without a record"), "{inspect}");
    ensure!(inspect.contains("stride `pendulum`, dt 0.005 s"), "{inspect}");
    ensure!(inspect.contains(stride_actor::provenance::STRIDE_COMMIT), "the commit is named: {inspect}");
    ensure!(inspect.contains("\"ou_sigma\":1.0"), "the behaviour's noise: {inspect}");
    ensure!(inspect.contains("\"reset_state\":["), "each episode's start: {inspect}");
    let records = inspect.lines().filter(|l| l.starts_with("{\"schema\":\"stride.episode/1\"")).count();
    ensure!(records == 6, "one record per episode (2 actors × 3): {records}\n{inspect}");

    let (ok, checked) = stride(&["resimulate", &pattern])?;
    ensure!(ok, "{checked}");
    for actor in ["     0 ", "     1 "] {
        let line = checked.lines().find(|l| l.starts_with(actor)).unwrap_or_default();
        let fields: Vec<&str> = line.split_whitespace().collect();
        // actor, incarnation, episodes, steps, came back, max |Δobs|, max |Δreward|
        ensure!(fields.len() == 7 && fields[2] == "3" && fields[4] == "3", "{checked}");
        ensure!(fields[5] == "0.000e0" && fields[6] == "0.000e0", "bit for bit: {checked}");
    }
    Ok(())
}

#[test]
fn a_recording_without_episode_records_cannot_be_re_simulated() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let config = RecordConfig { dir: tmp.path().join("rec"), compression: "none".into(), ..RecordConfig::default() };
    let recorder = Recorder::start(&config, "old")?;
    // A schema 2 actor's episode: no record.
    recorder.record(Chunk {
        schema_version: 2,
        incarnation: 1,
        actor_id: 4,
        env_id: "pendulum".into(),
        dt: 0.01,
        obs_dim: 3,
        act_dim: 1,
        step_count: 2,
        episode_start: true,
        truncated: true,
        obs: vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0],
        act: vec![0.0, 0.0],
        reward: vec![0.0, 0.0],
        final_obs: vec![1.0, 0.0, 0.0],
        ..Chunk::default()
    })?;
    recorder.finish()?;
    let pattern = format!("{}/**/*.mcap", tmp.path().display());
    let (ok, inspect) = stride(&["inspect", &pattern])?;
    ensure!(ok && inspect.contains("1 episode(s) without a record"), "{inspect}");
    let (ok, checked) = stride(&["resimulate", &pattern])?;
    ensure!(!ok, "an episode without a record did not come back: {checked}");
    ensure!(checked.contains("episode 0: episode_record: its first chunk has no record"), "{checked}");
    Ok(())
}
