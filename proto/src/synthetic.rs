//! Synthetic trajectory chunks of a given shape, for the benchmarks that need
//! stored data but no environment (`stride bench sample`, the replay's store
//! benchmark). The values are arbitrary but fixed, and every chunk is valid.
//!
//! # Layout
//! - [`whole_episode`] — one episode in one chunk, cut by its time limit.
//! - [`episode_record`] — a valid episode record of a synthetic actor.

use crate::CHUNK_SCHEMA_VERSION;
use crate::episode_record::{Behaviour, EnvProvenance, EpisodeRecord, EpisodeStart, Source};
use crate::pb::Chunk;

/// A valid record of episode `index` of `actor` on `env_id` at `dt`, as a
/// synthetic actor (simulator `synthetic`) would write it.
pub fn episode_record(env_id: &str, actor: u32, index: u64, dt: f64) -> EpisodeRecord {
    EpisodeRecord::new(
        Source {
            stride_version: env!("CARGO_PKG_VERSION").into(),
            stride_commit: "unknown".into(),
            actor_id: actor,
            env: EnvProvenance {
                env_id: env_id.into(),
                simulator: "synthetic".into(),
                name: env_id.into(),
                packages: Default::default(),
                kwargs: None,
                dt,
                frame_skip: None,
                sim_timestep: None,
                max_episode_steps: 1000,
                action_low: vec![-1.0],
                action_high: vec![1.0],
            },
            behaviour: Behaviour { kind: "fixed".into(), settings: serde_json::json!({"action": 0.5}) },
            actor_config: format!("actor_id = {actor}\n"),
        },
        EpisodeStart { index, seed: Some(index), reset_state: None, task: None, policy_version: None },
    )
}

/// Episode `episode` of `actor` as one chunk of `steps` steps at `dt`: obs in
/// 0..7, actions 0.5, reward 1 every third step, truncated (a time limit).
pub fn whole_episode(
    env_id: &str,
    actor: u32,
    episode: u64,
    dt: f64,
    (obs_dim, act_dim): (u32, u32),
    steps: usize,
) -> Chunk {
    Chunk {
        schema_version: CHUNK_SCHEMA_VERSION,
        incarnation: 1,
        actor_id: actor,
        sequence: episode,
        episode_id: episode,
        env_id: env_id.into(),
        dt,
        obs_dim,
        act_dim,
        step_count: steps as u32,
        episode_start: true,
        truncated: true,
        obs: (0..steps * obs_dim as usize).map(|i| (i % 7) as f32).collect(),
        act: vec![0.5; steps * act_dim as usize],
        reward: (0..steps).map(|i| if i % 3 == 0 { 1.0 } else { 0.0 }).collect(),
        final_obs: (0..obs_dim).map(|i| if i == 0 { 1.0 } else { 0.0 }).collect(),
        ..Chunk::default()
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_synthetic_episode_is_a_valid_chunk() {
        let chunk = super::whole_episode("pendulum", 1, 0, 0.01, (3, 1), 500);
        let view = crate::ChunkView::from_proto(&chunk).expect("valid");
        assert_eq!(view.header().expect("header").step_count, 500);
    }
}
