//! `stride resimulate`: plays every recorded episode of the given files again
//! from the files alone — each episode's record says how to build its env and
//! how the episode started — and compares the observations and rewards with
//! the recorded ones.
//!
//! stride's own envs are re-simulated here ([`stride_actor::resimulate`]);
//! episodes of Python actors (`gymnasium`) by `python -m
//! stride_actor.resimulate` in the Python actors' venv, which writes the same
//! [`EpisodeCheck`]s. The command fails unless every episode came back within
//! `--tolerance` (0: bit for bit).

use std::collections::BTreeMap;
use std::process::Command;

use anyhow::{Context, bail};
use stride_actor::resimulate::{EpisodeCheck, RecordedEpisode, resimulate};
use stride_proto::episode_record::EpisodeRecord;
use stride_replay::dataset::{self, LoadStats};
use tracing::info;

use crate::cli::ResimulateArgs;
use crate::output::emit;

/// One episode as read: its record (from its first chunk) and its steps.
#[derive(Default)]
struct Read {
    record: Option<Result<EpisodeRecord, String>>,
    steps: RecordedEpisode,
    next_step: u64,
    gap: bool,
}

/// Re-simulates and prints one line per actor process.
pub fn run(args: ResimulateArgs) -> anyhow::Result<()> {
    let mut stats = LoadStats::default();
    let mut episodes: BTreeMap<(u32, u64, u64), Read> = BTreeMap::new();
    dataset::load_files(&args.patterns, false, &mut stats, |_, chunk| {
        let e = episodes.entry((chunk.actor_id, chunk.incarnation, chunk.episode_id)).or_default();
        if chunk.episode_start && !chunk.episode_record.is_empty() {
            e.record = Some(EpisodeRecord::parse(&chunk.episode_record).map_err(|err| err.to_string()));
        }
        e.gap |= chunk.first_step != e.next_step;
        e.next_step = chunk.first_step + u64::from(chunk.step_count);
        e.steps.obs_dim = chunk.obs_dim as usize;
        e.steps.act_dim = chunk.act_dim as usize;
        e.steps.obs.extend_from_slice(&chunk.obs);
        e.steps.act.extend_from_slice(&chunk.act);
        e.steps.reward.extend_from_slice(&chunk.reward);
        if chunk.terminal || chunk.truncated {
            e.steps.final_obs = Some(chunk.final_obs.clone());
            e.steps.terminal = chunk.terminal;
        }
    })?;
    let mut checks = Vec::new();
    let mut python = 0usize;
    for (&(actor, incarnation, episode), read) in &episodes {
        let failed = |why: String| EpisodeCheck::failed(actor, incarnation, episode, why);
        let check = match &read.record {
            None => failed("episode_record: its first chunk has no record (or is not in these files)".into()),
            Some(Err(e)) => failed(e.clone()),
            Some(Ok(_)) if read.gap => failed("its chunks are not contiguous in these files".into()),
            Some(Ok(record)) if record.source.env.simulator == "gymnasium" => {
                python += 1;
                continue;
            }
            Some(Ok(record)) => {
                resimulate(actor, incarnation, record, &read.steps).unwrap_or_else(|e| failed(e.to_string()))
            }
        };
        checks.push(check);
    }
    if python > 0 {
        info!(episodes = python, "re-simulating the Python actors' episodes (python -m stride_actor.resimulate)");
        checks.extend(python_checks(&args.patterns)?);
    }
    let report = report(&checks, args.tolerance);
    emit(&report)?;
    let failed = checks.iter().filter(|c| !c.within(args.tolerance)).count();
    if checks.is_empty() {
        bail!("no episode in {}", args.patterns.join(" "));
    }
    if failed > 0 {
        bail!("{failed} of {} episode(s) did not come back within {}", checks.len(), args.tolerance);
    }
    Ok(())
}

/// The Python re-simulator's checks of the `gymnasium` episodes in `patterns`.
fn python_checks(patterns: &[String]) -> anyhow::Result<Vec<EpisodeCheck>> {
    let python = stride_actor::python::interpreter()?;
    let out = tempfile::NamedTempFile::new().context("a file for the Python checks")?;
    let status = Command::new(&python)
        .args(["-m", "stride_actor.resimulate", "--json"])
        .arg(out.path())
        .args(patterns)
        .status()
        .with_context(|| format!("running {} -m stride_actor.resimulate", python.display()))?;
    let text = std::fs::read_to_string(out.path()).context("reading the Python checks")?;
    let checks = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str::<EpisodeCheck>(l).with_context(|| format!("a Python check: {l}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    if checks.is_empty() && !status.success() {
        bail!("python -m stride_actor.resimulate failed ({status}) before checking any episode");
    }
    Ok(checks)
}

/// One line per actor process: episodes, how many came back, the largest differences.
fn report(checks: &[EpisodeCheck], tolerance: f64) -> String {
    let mut by_actor: BTreeMap<(u32, u64), Vec<&EpisodeCheck>> = BTreeMap::new();
    for c in checks {
        by_actor.entry((c.actor_id, c.incarnation)).or_default().push(c);
    }
    let mut out = format!(
        "{:>6} {:>18} {:>9} {:>10} {:>10} {:>13} {:>13}\n",
        "actor", "incarnation", "episodes", "steps", "came back", "max |Δobs|", "max |Δreward|"
    );
    for ((actor, incarnation), list) in &by_actor {
        let back = list.iter().filter(|c| c.within(tolerance)).count();
        let steps: u64 = list.iter().map(|c| c.steps).sum();
        let max_obs = list.iter().map(|c| c.max_obs_diff).fold(0.0, f64::max);
        let max_reward = list.iter().map(|c| c.max_reward_diff).fold(0.0, f64::max);
        out += &format!(
            "{actor:>6} {incarnation:>#18x} {:>9} {steps:>10} {back:>10} {max_obs:>13.3e} {max_reward:>13.3e}\n",
            list.len()
        );
        for c in list.iter().filter(|c| !c.within(tolerance)) {
            out += &format!(
                "       episode {}: {}\n",
                c.episode,
                c.error.clone().unwrap_or_else(|| format!(
                    "{} value(s) differ, end {}",
                    c.differing_values,
                    if c.end_matches { "matches" } else { "differs" }
                ))
            );
        }
    }
    out
}
