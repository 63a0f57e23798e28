//! Recordings carry their own provenance: every episode's first chunk holds
//! its record (what made it and how to make it again), `stride inspect`
//! prints it, and `stride resimulate` plays every episode again from the files
//! alone and gets the recorded observations and rewards back bit for bit.
//! A recording without records is refused by name. Recordings go to Minari
//! datasets (`stride export --minari`, loadable by `minari.load_dataset`) and
//! back (`stride import --minari`) with the same transitions and records, and a
//! Minari dataset stride cannot serve is refused with nothing written. (The
//! Python actors' side, door-open, is in `python_actor.rs`; the Minari
//! refusals field by field in `actor/python/tests/test_minari_io.py`.)

use std::collections::{BTreeMap, BTreeSet};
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

/// Runs the pendulum run of [`pendulum_run_config`] in `dir`; the pattern of its recording.
fn record_pendulum(dir: &Path) -> anyhow::Result<String> {
    let run_dir = dir.join("run");
    let config = dir.join("pendulum.toml");
    std::fs::write(&config, pendulum_run_config(&run_dir))?;
    let mut run = ChildGuard::spawn("run", &["run", config.to_str().unwrap()], &dir.join("run.log"))?;
    ensure!(run.wait(Duration::from_secs(300))?.success(), "{}", run.log());
    Ok(format!("{}/data/**/*.mcap", run_dir.display()))
}

/// Per table topic, its episodes as (actor, episode, obs, act, reward), sorted.
type Tables = BTreeMap<String, Vec<(u32, u64, Vec<f32>, Vec<f32>, Vec<f32>)>>;

fn tables(pattern: &str) -> anyhow::Result<Tables> {
    let (store, _, rejected, _) = stride_deploy::dataset_report::load(&[pattern.to_owned()], false)?;
    ensure!(rejected == 0, "{rejected} chunk(s) of {pattern} refused");
    let mut out = Tables::new();
    for table in store.tables() {
        let mut episodes: Vec<_> = table
            .episodes()
            .iter()
            .map(|e| (e.actor_id, e.episode_id, e.obs.clone(), e.act.clone(), e.reward.clone()))
            .collect();
        episodes.sort_by_key(|e| (e.0, e.1));
        out.insert(table.key().topic(), episodes);
    }
    Ok(out)
}

#[test]
fn a_recording_goes_to_minari_and_back_with_the_same_transitions() -> anyhow::Result<()> {
    // The venv (minari, h5py) first: minutes on a fresh clone.
    let python = stride_actor::python::interpreter()?;
    let tmp = tempfile::tempdir()?;
    let recorded = record_pendulum(tmp.path())?;
    let minari_dir = tmp.path().join("minari");
    let minari = minari_dir.to_str().unwrap();
    let (ok, exported) = stride(&["export", "--minari", "shared", "--minari-dir", minari, &recorded])?;
    ensure!(ok, "{exported}");
    let ids = ["shared/pendulum-dt20000us-v0", "shared/pendulum-dt5000us-v0"];
    for id in ids {
        ensure!(exported.contains(id), "one dataset per δt: {exported}");
    }
    // Loadable as Minari users load datasets, with the steps and the period.
    let check = "import minari, sys\n\
                 for i in sys.argv[1:]:\n    d = minari.load_dataset(i)\n    \
                 print(i, d.total_episodes, d.total_steps, d.storage.metadata['stride']['dt'], d.spec.action_space.high[0])";
    let out = Command::new(&python).args(["-c", check]).args(ids).env("MINARI_DATASETS_PATH", minari).output()?;
    let listed = String::from_utf8_lossy(&out.stdout);
    ensure!(out.status.success(), "{listed}{}", String::from_utf8_lossy(&out.stderr));
    ensure!(listed.contains("shared/pendulum-dt20000us-v0 3 300 0.02 2.0"), "{listed}");
    ensure!(listed.contains("shared/pendulum-dt5000us-v0 3 1200 0.005 2.0"), "{listed}");
    // And back: the same episodes, step for step, with their records.
    let mut merged = Tables::new();
    for (i, id) in ids.iter().enumerate() {
        let out = tmp.path().join(format!("imported-{i}"));
        let (ok, imported) =
            stride(&["import", "--minari", id, "--minari-dir", minari, "--out", out.to_str().unwrap()])?;
        ensure!(ok, "{imported}");
        merged.extend(tables(&format!("{}/*.mcap", out.display()))?);
    }
    ensure!(merged == tables(&recorded)?, "the round trip changed the transitions");
    let imported = format!("{}/imported-*/*.mcap", tmp.path().display());
    let (ok, checked) = stride(&["resimulate", &imported])?;
    ensure!(ok && checked.contains("0.000e0"), "imported episodes keep their records: {checked}");
    // A learner trains on the imported recording (offline: `dataset`, no collection).
    let run_dir = tmp.path().join("offline");
    let config = pendulum_run_config(&run_dir).replace("[replay]", &format!("dataset = [\"{imported}\"]\n\n[replay]"));
    let config = config.replace("[replay.record]\ndir = \"data\"\nsegment_bytes = 20000\n", "");
    let path = tmp.path().join("offline.toml");
    std::fs::write(&path, config)?;
    let mut run = ChildGuard::spawn("offline", &["run", path.to_str().unwrap()], &tmp.path().join("offline.log"))?;
    ensure!(run.wait(Duration::from_secs(300))?.success(), "{}", run.log());
    let result = stride_deploy::run_result::RunResult::read(&run_dir)?;
    ensure!(result.per_dt.len() == 2, "trained and evaluated at both δt: {:?}", result.per_dt);
    Ok(())
}

#[test]
fn a_minari_dataset_stride_cannot_serve_writes_nothing() -> anyhow::Result<()> {
    let python = stride_actor::python::interpreter()?;
    let tmp = tempfile::tempdir()?;
    let minari = tmp.path().join("minari");
    // A dataset with a NaN reward in its last step (Minari accepts it).
    let make = "import numpy as np, gymnasium as gym, minari\n\
                from minari.data_collector import EpisodeBuffer\n\
                T = 100\n\
                r = np.zeros(T, np.float32); r[-1] = np.nan\n\
                b = EpisodeBuffer(observations=np.zeros((T + 1, 3), np.float32), actions=np.zeros((T, 1), np.float32), \
                rewards=r, terminations=np.zeros(T, bool), truncations=np.r_[np.zeros(T - 1, bool), True])\n\
                minari.create_dataset_from_buffers('bad/nan-v0', [b], observation_space=gym.spaces.Box(-np.inf, np.inf, (3,)), \
                action_space=gym.spaces.Box(-1.0, 1.0, (1,)))";
    let out = Command::new(&python).args(["-c", make]).env("MINARI_DATASETS_PATH", &minari).output()?;
    ensure!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let target = tmp.path().join("imported");
    let args = ["import", "--minari", "bad/nan-v0", "--dt", "0.05", "--env-id", "toy", "--out"];
    let (ok, refused) =
        stride(&[&args[..], &[target.to_str().unwrap(), "--minari-dir", minari.to_str().unwrap()]].concat())?;
    ensure!(!ok, "{refused}");
    ensure!(refused.contains("minari dataset bad/nan-v0: episode 0: rewards: non-finite values"), "{refused}");
    ensure!(!target.exists() && !target.with_extension("partial").exists(), "nothing half-imported");
    Ok(())
}
