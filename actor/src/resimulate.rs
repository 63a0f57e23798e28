//! Re-simulation: a recorded episode played again from its record alone.
//!
//! An episode's record (`stride_proto::episode_record`) says how its env was
//! built and how the episode started; the recording holds the actions. Played
//! again in a fresh env, the actions must give back the recorded observations
//! and rewards. stride's own envs ([`crate::Pendulum`]) restore the exact
//! reset state and step in f64, so they match bit for bit; Python actors'
//! envs are re-simulated by `python -m stride_actor.resimulate`, which writes
//! the same [`EpisodeCheck`]s.
//!
//! # Layout
//! - [`RecordedEpisode`] — one episode's steps as a recording holds them.
//! - [`EpisodeCheck`] — how far a re-simulation came from the recording
//!   (the JSON that the Python re-simulator writes too).
//! - [`resimulate`] — a stride-simulated episode played again.

use serde::{Deserialize, Serialize};
use stride_proto::episode_record::EpisodeRecord;

use crate::actor::build_env;
use crate::config::ActorConfig;
use crate::error::{ActorError, Result};

/// One recorded episode, its chunks joined in step order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordedEpisode {
    /// Floats per observation.
    pub obs_dim: usize,
    /// Floats per action.
    pub act_dim: usize,
    /// `[steps, obs_dim]`: the observation each action was taken from.
    pub obs: Vec<f32>,
    /// `[steps, act_dim]`.
    pub act: Vec<f32>,
    /// `[steps]`.
    pub reward: Vec<f32>,
    /// The observation after the last step, when the episode ended.
    pub final_obs: Option<Vec<f32>>,
    /// It ended in a terminal state.
    pub terminal: bool,
}

impl RecordedEpisode {
    /// Steps recorded.
    pub fn steps(&self) -> usize {
        self.reward.len()
    }
}

/// How far one re-simulated episode came from its recording. Python's
/// re-simulator writes this record too, field for field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeCheck {
    /// The chunks' actor id.
    pub actor_id: u32,
    /// The chunks' incarnation.
    pub incarnation: u64,
    /// The episode id.
    pub episode: u64,
    /// Steps compared.
    pub steps: u64,
    /// Largest |recorded − re-simulated| over every observation float.
    pub max_obs_diff: f64,
    /// Largest |recorded − re-simulated| over the rewards.
    pub max_reward_diff: f64,
    /// Observations or rewards that differed at all (bitwise).
    pub differing_values: u64,
    /// Whether the re-simulation ended where the recording did (terminal or not).
    pub end_matches: bool,
    /// Why the episode could not be re-simulated, if it could not.
    pub error: Option<String>,
}

impl EpisodeCheck {
    /// A check of episode `episode` that failed before any step (its
    /// differences are 0: nothing was compared; `error` says why).
    pub fn failed(actor_id: u32, incarnation: u64, episode: u64, error: String) -> Self {
        Self {
            actor_id,
            incarnation,
            episode,
            steps: 0,
            max_obs_diff: 0.0,
            max_reward_diff: 0.0,
            differing_values: 0,
            end_matches: false,
            error: Some(error),
        }
    }

    /// Whether the episode came back within `tolerance` (0: bit for bit).
    pub fn within(&self, tolerance: f64) -> bool {
        self.error.is_none()
            && self.end_matches
            && self.max_obs_diff <= tolerance
            && self.max_reward_diff <= tolerance
            && (tolerance > 0.0 || self.differing_values == 0)
    }
}

/// Compares values and keeps the largest difference and the count of any.
#[derive(Debug, Default)]
struct Tally {
    max_obs: f64,
    max_reward: f64,
    differing: u64,
}

impl Tally {
    fn obs(&mut self, recorded: &[f32], again: &[f32]) {
        for (a, b) in recorded.iter().zip(again) {
            if a.to_bits() != b.to_bits() {
                self.differing += 1;
                self.max_obs = self.max_obs.max(f64::from((a - b).abs()));
            }
        }
    }

    fn reward(&mut self, recorded: f32, again: f32) {
        if recorded.to_bits() != again.to_bits() {
            self.differing += 1;
            self.max_reward = self.max_reward.max(f64::from((recorded - again).abs()));
        }
    }
}

/// Plays a stride-simulated episode again from `record` and the recorded
/// actions, in a fresh env built from the record's actor config, started from
/// its exact reset state.
pub fn resimulate(
    actor_id: u32,
    incarnation: u64,
    record: &EpisodeRecord,
    episode: &RecordedEpisode,
) -> Result<EpisodeCheck> {
    let bad = |problem: String| ActorError::InvalidConfig { problems: vec![problem] };
    if record.source.env.simulator != "stride" {
        return Err(bad(format!(
            "source.env.simulator: `{}` episodes are re-simulated by `python -m stride_actor.resimulate`",
            record.source.env.simulator
        )));
    }
    let config: ActorConfig = toml::from_str(&record.source.actor_config)
        .map_err(|e| bad(format!("source.actor_config: not an actor config: {e}")))?;
    let mut env = build_env(&config.env)?;
    let spec = env.spec().clone();
    if (spec.obs_dim, spec.act_dim) != (episode.obs_dim, episode.act_dim) {
        return Err(bad(format!(
            "source.actor_config: builds an env of obs {} / act {}, the recording has {} / {}",
            spec.obs_dim, spec.act_dim, episode.obs_dim, episode.act_dim
        )));
    }
    if spec.dt.to_bits() != record.source.env.dt.to_bits() {
        return Err(bad(format!("source.env.dt: {} recorded, the config builds {}", record.source.env.dt, spec.dt)));
    }
    let state = record
        .episode
        .reset_state
        .as_deref()
        .ok_or_else(|| bad("episode.reset_state: a stride env's record needs its reset state".into()))?;
    let (obs_dim, act_dim) = (spec.obs_dim, spec.act_dim);
    let mut obs = vec![0.0_f32; obs_dim];
    env.restore(state, &mut obs)?;
    let mut tally = Tally::default();
    if episode.steps() > 0 {
        tally.obs(&episode.obs[..obs_dim], &obs);
    }
    let mut terminal = false;
    for t in 0..episode.steps() {
        let result = env.step(&episode.act[t * act_dim..(t + 1) * act_dim], &mut obs)?;
        tally.reward(episode.reward[t], result.reward);
        let recorded_next = if t + 1 < episode.steps() {
            Some(&episode.obs[(t + 1) * obs_dim..(t + 2) * obs_dim])
        } else {
            episode.final_obs.as_deref()
        };
        if let Some(next) = recorded_next {
            tally.obs(next, &obs);
        }
        terminal = result.terminal;
        if terminal && t + 1 < episode.steps() {
            break;
        }
    }
    Ok(EpisodeCheck {
        actor_id,
        incarnation,
        episode: record.episode.index,
        steps: episode.steps() as u64,
        max_obs_diff: tally.max_obs,
        max_reward_diff: tally.max_reward,
        differing_values: tally.differing,
        end_matches: terminal == episode.terminal,
        error: None,
    })
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicBool;

    use super::*;
    use crate::actor::{ChunkSink, collect};
    use stride_proto::ChunkView;

    /// Keeps whole episodes as a recording would hold them.
    #[derive(Default)]
    struct Recording {
        episodes: Vec<(EpisodeRecord, RecordedEpisode)>,
    }

    impl ChunkSink for Recording {
        fn send_chunk(&mut self, chunk: &ChunkView<'_>) -> Result<()> {
            if let Some(record) = chunk.episode_record {
                let record = EpisodeRecord::parse(record).expect("a valid record");
                let episode = RecordedEpisode {
                    obs_dim: chunk.meta.obs_dim as usize,
                    act_dim: chunk.meta.act_dim as usize,
                    ..RecordedEpisode::default()
                };
                self.episodes.push((record, episode));
            }
            let (_, episode) = self.episodes.last_mut().expect("the first chunk starts an episode");
            episode.obs.extend_from_slice(chunk.obs);
            episode.act.extend_from_slice(chunk.act);
            episode.reward.extend_from_slice(chunk.reward);
            episode.final_obs = chunk.final_obs.map(<[f32]>::to_vec);
            episode.terminal = chunk.meta.flags.terminal();
            Ok(())
        }
    }

    fn recorded(seed: u64) -> Recording {
        let mut config = ActorConfig::new(5, seed);
        config.env.dt = 0.005;
        config.env.episode_steps = Some(120);
        config.episodes = Some(3);
        config.chunk_steps = 32;
        config.policy.noise.ou_sigma = 1.0;
        config.policy.noise.epsilon = 0.2;
        let mut sink = Recording::default();
        collect(&config, &mut sink, &AtomicBool::new(false)).expect("collects");
        sink
    }

    #[test]
    fn a_recorded_pendulum_episode_comes_back_bit_for_bit() {
        let sink = recorded(11);
        assert_eq!(sink.episodes.len(), 3);
        for (record, episode) in &sink.episodes {
            assert_eq!(episode.steps(), 120);
            let check = resimulate(5, 1, record, episode).expect("re-simulates");
            assert!(check.within(0.0), "{check:?}");
            assert_eq!(check.steps, 120);
        }
    }

    #[test]
    fn a_changed_recording_is_found_out() {
        let sink = recorded(12);
        let (record, episode) = &sink.episodes[1];
        // One action changed: every later observation moves.
        let mut tampered = episode.clone();
        tampered.act[40] += 0.25;
        let check = resimulate(5, 1, record, &tampered).expect("re-simulates");
        assert!(!check.within(0.0) && check.differing_values > 0 && check.max_obs_diff > 0.0, "{check:?}");
        // Another start state: the first observation already differs.
        let mut moved = record.clone();
        if let Some(state) = moved.episode.reset_state.as_mut() {
            state[0] += 1e-9;
        }
        let check = resimulate(5, 1, &moved, episode).expect("re-simulates");
        assert!(check.differing_values > 0, "{check:?}");
        // A record that cannot say how to build the env is an error naming the field.
        let mut broken = record.clone();
        broken.source.actor_config = "not toml [".into();
        let err = resimulate(5, 1, &broken, episode).unwrap_err();
        assert!(err.to_string().contains("source.actor_config"), "{err}");
        let mut stateless = record.clone();
        stateless.episode.reset_state = None;
        assert!(resimulate(5, 1, &stateless, episode).unwrap_err().to_string().contains("episode.reset_state"));
    }
}
