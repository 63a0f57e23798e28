//! The data every run of an experiment shares: the behaviour dataset, recorded
//! once to MCAP through the real replay and actors (`stride run` without a
//! learner, or with `dataset.online` one `stride run --online` per δt whose
//! agent learns from scratch), and reference returns of the noise-free
//! scripted controller and of uniform random actions at each δt.
//!
//! Both are skipped when a previous invocation finished them (`dataset/` has
//! `summary.txt`, `reference.json` exists).
//!
//! # Layout
//! - [`ensure_dataset`] — collect and record once; print `stride inspect`'s table.
//! - [`ensure_reference`] — `reference.json` (behaviour, scripted, random returns per δt).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use stride_actor::{PolicyConfig, PolicyKind};
use stride_proto::metric_lines::EpisodeRecord;
use tracing::info;

use crate::dataset_report as inspect;
use crate::experiment::spec::ExperimentSpec;
use crate::output::emit;
use crate::run_config::{EvaluationConfig, RunConfig};
use crate::run_loop as run;

/// The MCAP glob of the experiment's dataset (online agents record one
/// folder each under `data/`).
pub fn dataset_glob(dir: &Path) -> String {
    dir.join("dataset").join("data").join("**").join("*.mcap").display().to_string()
}

/// Records the dataset unless a finished one is there; returns the glob.
pub fn ensure_dataset(spec: &ExperimentSpec, dir: &Path) -> anyhow::Result<String> {
    let run_dir = dir.join("dataset");
    let summary = run_dir.join("summary.txt");
    let glob = dataset_glob(dir);
    // The dataset section it was recorded from: a rerun with another one (a
    // changed spec, or an old experiment directory) must not reuse it.
    let recorded_from = run_dir.join("dataset-spec.toml");
    let wanted = toml::to_string(&spec.dataset).context("serialising the dataset spec")?;
    if summary.exists() {
        let mut found = std::fs::read_to_string(&recorded_from).unwrap_or_default();
        // Read under this stride's defaults: a key added since the recording
        // (e.g. a new learner option of the online agents) takes its default
        // there as here, and must not make the recording look different.
        if let Ok(parsed) = toml::from_str::<crate::experiment::spec::DatasetSpec>(&found)
            && let Ok(normalised) = toml::to_string(&parsed)
        {
            found = normalised;
        }
        if found != wanted {
            anyhow::bail!(
                "{} holds a dataset recorded from another dataset spec ({}); record the new one in another \
                 experiment directory (--dir) or remove this one",
                run_dir.display(),
                if found.is_empty() {
                    "an older stride that did not note it".to_owned()
                } else {
                    format!("{}, {}", recorded_from.display(), first_difference(&found, &wanted))
                }
            );
        }
        info!(dataset = %glob, "dataset already recorded; reusing it");
        return Ok(glob);
    }
    // An interrupted recording starts again, except online agents that
    // finished (each takes minutes): `record_online_agent` keeps those.
    if run_dir.exists() && spec.dataset.online.is_none() {
        std::fs::remove_dir_all(&run_dir).with_context(|| format!("clearing {}", run_dir.display()))?;
    }
    let mut replay = spec.replay.clone();
    replay.record = Some(stride_replay::config::RecordConfig { dir: PathBuf::from("data"), ..Default::default() });
    let base = RunConfig {
        run_dir: run_dir.clone(),
        replay,
        actors: spec.dataset.actors.clone(),
        learner: None,
        evaluation: EvaluationConfig::default(),
        dataset: Vec::new(),
        online: false,
        online_actor: Default::default(),
        sharding: crate::run_config::ShardingConfig::default(),
    };
    match &spec.dataset.online {
        None => {
            base.validate()?;
            info!(dir = %run_dir.display(), "recording the behaviour dataset");
            run::execute(base)?;
        }
        Some(agent) => {
            for actor in &spec.dataset.actors {
                record_online_agent(&base, agent, actor)?;
            }
        }
    }
    let (store, stats, rejected, provenance) = inspect::load(std::slice::from_ref(&glob), false)?;
    let report = inspect::report(&store, &stats, rejected) + &inspect::provenance_report(&provenance, false);
    emit(&format!("\ndataset (stride inspect '{glob}'):\n{report}"))?;
    std::fs::write(&recorded_from, &wanted).with_context(|| format!("writing {}", recorded_from.display()))?;
    std::fs::write(&summary, &report).with_context(|| format!("writing {}", summary.display()))?;
    Ok(glob)
}

/// Where two dataset specs first differ, for the refusal to reuse a dataset:
/// the line number and both lines, so a user sees which setting changed.
fn first_difference(recorded: &str, wanted: &str) -> String {
    let mut recorded_lines = recorded.lines();
    let mut wanted_lines = wanted.lines();
    for line in 1.. {
        match (recorded_lines.next(), wanted_lines.next()) {
            (None, None) => break,
            (a, b) if a == b => continue,
            (a, b) => {
                return format!(
                    "line {line}: recorded `{}`, this spec `{}`",
                    a.unwrap_or("(end)"),
                    b.unwrap_or("(end)")
                );
            }
        }
    }
    "the same lines, other line endings".to_owned()
}

/// One online agent at `actor`'s δt: `actor`'s episodes as warm-up, then
/// the agent's own actor as fast as `samples_per_insert` lets it; its whole
/// replay is recorded to `dataset/data/actor-<id>/`, and every episode it
/// played (warm-up and online) to `dataset/behaviour-<id>.jsonl`.
fn record_online_agent(
    base: &RunConfig,
    agent: &crate::experiment::spec::OnlineAgentSpec,
    actor: &stride_actor::ActorConfig,
) -> anyhow::Result<()> {
    let id = actor.actor_id;
    let mut config = base.clone();
    config.run_dir = base.run_dir.join(format!("agent-{id}"));
    let out = base.run_dir.join(format!("behaviour-{id}.jsonl"));
    // Absolute: the run roots a relative record dir in its own run dir.
    let record = std::path::absolute(base.run_dir.join("data").join(format!("actor-{id}")))
        .context("the dataset's directory")?;
    if out.exists() && record.is_dir() {
        info!(actor = id, dir = %record.display(), "online agent already recorded; reusing it");
        return Ok(());
    }
    for dir in [&config.run_dir, &record] {
        if dir.exists() {
            std::fs::remove_dir_all(dir).with_context(|| format!("clearing the unfinished agent {}", dir.display()))?;
        }
    }
    config.replay.record = Some(stride_replay::config::RecordConfig { dir: record, ..Default::default() });
    // The agent keeps its whole replay (the experiment's `capacity_per_table`
    // may keep only the tail of it for the offline learners).
    config.replay.capacity_per_table = stride_replay::ReplayConfig::default().capacity_per_table;
    let warmup = actor.episodes.unwrap_or(0) * actor_steps_per_episode(actor);
    // The agent trains once its warm-up is in, then one batch per
    // `samples_per_insert` rows inserted (a thousand transitions of slack).
    config.replay.min_size = warmup.max(agent.learner.batch_size.into());
    // Only the agent samples this replay: its batch is the largest request, and
    // the limiter's slack must hold one (the replay checks it).
    config.replay.max_batch_size = agent.learner.batch_size;
    config.replay.rate_limit = Some(stride_replay::config::RateLimitConfig {
        samples_per_insert: agent.samples_per_insert,
        error_buffer: (1000.0 * agent.samples_per_insert).max(f64::from(agent.learner.batch_size)),
    });
    config.actors = vec![actor.clone()];
    let mut learner = agent.learner.clone();
    learner.seed = actor.seed;
    learner.checkpoint_every = learner.updates;
    config.learner = Some(learner);
    config.online = true;
    config.online_actor = crate::run_config::OnlineActorConfig { realtime: false };
    config.evaluation = EvaluationConfig { episodes: agent.eval_episodes };
    config.validate()?;
    info!(dir = %config.run_dir.display(), actor = id, "training an online agent; its replay is the dataset");
    run::execute(config.clone())?;
    let mut lines = String::new();
    for name in [format!("behaviour-{id}.jsonl"), format!("online-{id}.jsonl")] {
        let path = config.run_dir.join(&name);
        lines.push_str(&std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?);
    }
    // Written last, whole or not at all: its presence marks the agent finished.
    let tmp = out.with_extension("jsonl.tmp");
    std::fs::write(&tmp, lines).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &out).with_context(|| format!("writing {}", out.display()))
}

/// The newest episodes of `records` (in play order) that fit `capacity`
/// transitions: what a replay table keeps when it evicts the oldest whole
/// episodes (always the newest one, however long), so the behaviour
/// reference describes the data the learners see.
fn kept_tail(records: Vec<EpisodeRecord>, capacity: u64) -> Vec<EpisodeRecord> {
    let mut total = 0u64;
    let within = records
        .iter()
        .rev()
        .take_while(|e| {
            total += e.steps;
            total <= capacity
        })
        .count();
    let keep = within.max(records.len().min(1));
    let skip = records.len() - keep;
    records.into_iter().skip(skip).collect()
}

/// Steps of one of `actor`'s episodes (its δt must be resolved).
fn actor_steps_per_episode(actor: &stride_actor::ActorConfig) -> u64 {
    stride_actor::TimeLimit::new(actor.env.episode_length(), actor.env.dt).map_or(0, |t| t.max_steps())
}

/// The values a reference keeps of each episode: its return, or for tasks
/// with a success signal (the Python tasks) its max success.
fn scores(records: &[EpisodeRecord], success: bool) -> Vec<f64> {
    records.iter().map(|e| if success { e.max_success.unwrap_or(0.0) } else { e.episode_return }).collect()
}

/// The episode records of `episodes` episodes of `policy` at `actor`'s δt, played in-process.
fn play(
    actor: &stride_actor::ActorConfig,
    policy: PolicyConfig,
    episodes: u64,
    metrics: &Path,
    stop: &AtomicBool,
) -> anyhow::Result<Vec<EpisodeRecord>> {
    let mut config = actor.clone();
    config.policy = policy;
    config.episodes = Some(episodes);
    config.publish = false;
    let _ = std::fs::remove_file(metrics);
    config.metrics_path = Some(metrics.to_owned());
    stride_actor::run(&config, stop)?;
    crate::launch::episode_records(metrics)
}

/// Writes `reference.json` unless it exists: the dataset's episode returns and
/// `reference_episodes` episodes of the noise-free scripted and the random policy per δt.
pub fn ensure_reference(spec: &ExperimentSpec, dir: &Path, glob: &str, stop: &AtomicBool) -> anyhow::Result<()> {
    let path = dir.join(stride_proto::experiment_records::REFERENCE_FILE);
    if path.exists() {
        return Ok(());
    }
    let score = spec.score();
    let success = score.is_max_success();
    let mut behaviour: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    if success {
        // The collectors' own episode lines carry max success (the dataset does not).
        for actor in &spec.dataset.actors {
            let lines = dir.join("dataset").join(format!("behaviour-{}.jsonl", actor.actor_id));
            let mut records = crate::launch::episode_records(&lines)?;
            if spec.dataset.online.is_some() {
                records = kept_tail(records, spec.replay.capacity_per_table);
            }
            behaviour.entry(actor.env.dt.to_string()).or_default().extend(scores(&records, true));
        }
    } else {
        let (store, _, _, _) = inspect::load(&[glob.to_owned()], false)?;
        for table in store.tables() {
            behaviour.entry(table.key().dt.to_string()).or_default().extend(table.finished_returns());
        }
    }
    let scratch = dir.join("reference");
    std::fs::create_dir_all(&scratch)?;
    let (mut scripted, mut random) = (BTreeMap::new(), BTreeMap::new());
    for dt in spec.dts() {
        let Some(actor) = spec.actor_at(dt) else { continue };
        // The task's own scripted controller, whatever the dataset actors played.
        let clean = PolicyConfig { kind: PolicyKind::Scripted, noise: Default::default(), ..actor.policy.clone() };
        let uniform = PolicyConfig { kind: PolicyKind::Random, ..PolicyConfig::default() };
        let n = spec.reference_episodes;
        // A Python task's noise lives in its `python` table: the expert as is.
        let mut noise_free = actor.clone();
        if let Some(python) = &mut noise_free.python {
            (python.noise_std, python.epsilon) = (0.0, 0.0);
        }
        let clean_records = play(&noise_free, clean, n, &scratch.join(format!("scripted-{dt}.jsonl")), stop)?;
        scripted.insert(dt.to_string(), scores(&clean_records, success));
        let random_records = play(actor, uniform, n, &scratch.join(format!("random-{dt}.jsonl")), stop)?;
        random.insert(dt.to_string(), scores(&random_records, success));
    }
    let reference = stride_proto::experiment_records::ReferenceRecord {
        episode_seconds: spec.episode_seconds(),
        dts: spec.dts(),
        policies: [("behaviour", behaviour), ("scripted", scripted), ("random", random)]
            .into_iter()
            .map(|(name, scores)| (name.to_owned(), scores))
            .collect(),
        score: Some(score),
    };
    std::fs::write(&path, serde_json::to_string_pretty(&reference)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dataset_recorded_from_another_spec_is_not_reused() {
        let dir = tempfile::tempdir().expect("tmp");
        let data = dir.path().join("dataset");
        std::fs::create_dir_all(&data).expect("mkdir");
        std::fs::write(data.join("summary.txt"), "an older recording").expect("write");
        let spec = ExperimentSpec::load("pendulum").expect("spec");
        // An old directory (no note of its spec), then one from another spec.
        let err = ensure_dataset(&spec, dir.path()).unwrap_err().to_string();
        assert!(err.contains("another dataset spec") && err.contains("--dir"), "{err}");
        let scripted = ExperimentSpec::load("pendulum-scripted").expect("spec");
        std::fs::write(data.join("dataset-spec.toml"), toml::to_string(&scripted.dataset).expect("toml"))
            .expect("write");
        let err = ensure_dataset(&spec, dir.path()).unwrap_err().to_string();
        assert!(err.contains("line ") && err.contains("recorded `"), "names the first changed line: {err}");
        // Recorded from this spec: reused.
        std::fs::write(data.join("dataset-spec.toml"), toml::to_string(&spec.dataset).expect("toml")).expect("write");
        assert_eq!(ensure_dataset(&spec, dir.path()).expect("reused"), dataset_glob(dir.path()));
        // Recorded by an older stride whose online agents' learner lacked a key
        // added since (it takes its default): still this spec, still reused.
        let online = ExperimentSpec::load("door-open").expect("spec");
        let mut older: toml::Table = toml::from_str(&toml::to_string(&online.dataset).expect("toml")).expect("table");
        let learner = older["online"]["learner"].as_table().expect("the agents' learner").clone();
        let mut trimmed = learner.clone();
        assert!(trimmed.remove("hold_timeout_seconds").is_some(), "{learner:?}");
        older["online"].as_table_mut().expect("online").insert("learner".into(), toml::Value::Table(trimmed));
        std::fs::write(data.join("dataset-spec.toml"), toml::to_string(&older).expect("toml")).expect("write");
        assert_eq!(ensure_dataset(&online, dir.path()).expect("reused"), dataset_glob(dir.path()));
    }

    fn episode(episode: u64, steps: u64) -> EpisodeRecord {
        EpisodeRecord {
            actor_id: 0,
            dt: 0.025,
            episode,
            episode_return: episode as f64,
            steps,
            policy_version: None,
            policy_step: None,
            time: 0.0,
            success: None,
            max_success: None,
        }
    }

    #[test]
    fn the_reference_keeps_the_episodes_a_table_of_that_capacity_keeps() {
        let records: Vec<_> = (0..6).map(|e| episode(e, 500)).collect();
        let kept: Vec<u64> = kept_tail(records.clone(), 1000).iter().map(|e| e.episode).collect();
        assert_eq!(kept, [4, 5], "the newest whole episodes within 1000 transitions");
        assert_eq!(kept_tail(records.clone(), 1499).len(), 2);
        assert_eq!(kept_tail(records.clone(), 1_000_000).len(), 6);
        assert_eq!(kept_tail(records, 100).len(), 1, "the newest episode stays, however long");
        assert!(kept_tail(Vec::new(), 100).is_empty());
    }
}
