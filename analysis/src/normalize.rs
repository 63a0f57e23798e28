//! Returns on the paper's 0–100 scales.
//!
//! - Pendulum, the normalized return: the percentage of the episode spent upright. The
//!   sparse reward is `100 · δt` per step inside the upright window, so an episode of
//!   `T` seconds returns at most `100 · T` whatever δt is. Dividing by that ceiling gives
//!   a score in [0, 100] that is the same for every δt and every policy, which is what
//!   lets the table average over δt and compare to the paper's numbers.
//! - FrankaKitchen: reward 1 per completed sub-task, so the return over the number of
//!   sub-tasks is the percentage completed (D4RL's normalized kitchen score).

/// The largest undiscounted return an episode of `episode_seconds` can earn.
pub fn max_return(episode_seconds: f64) -> f64 {
    100.0 * episode_seconds
}

/// `100 × return / (100 · T)`: percent of the episode upright. NaN if `T` is not positive.
pub fn normalized_return(episode_return: f64, episode_seconds: f64) -> f64 {
    if episode_seconds <= 0.0 || !episode_seconds.is_finite() {
        return f64::NAN;
    }
    100.0 * episode_return / max_return(episode_seconds)
}

/// `100 × return / n`: the percentage of `n` sub-tasks completed (reward 1 each).
/// NaN if `n` is 0.
pub fn sub_tasks_score(episode_return: f64, n: u32) -> f64 {
    if n == 0 {
        return f64::NAN;
    }
    100.0 * episode_return / f64::from(n)
}

/// One sentence for reports saying what the numbers mean.
pub fn describe(episode_seconds: f64) -> String {
    format!(
        "Normalized return = 100 × return / (100 · T) with T = {episode_seconds} s: the sparse reward pays \
         100·δt per step inside the upright window, so an episode returns at most 100·T whatever δt is, \
         and the score is the percentage of the episode spent upright (independent of δt and policy)."
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_values() {
        assert_eq!(normalized_return(500.0, 10.0), 50.0);
        assert_eq!(normalized_return(1000.0, 10.0), 100.0);
        assert_eq!(normalized_return(0.0, 10.0), 0.0);
        // 2.5 s episodes (500 steps at δt = 0.005): 125 is half the ceiling of 250.
        assert_eq!(normalized_return(125.0, 2.5), 50.0);
    }

    #[test]
    fn unknown_length_is_nan() {
        assert!(normalized_return(500.0, 0.0).is_nan());
        assert!(sub_tasks_score(1.0, 0).is_nan());
    }

    #[test]
    fn sub_tasks_hand_values() {
        assert_eq!(sub_tasks_score(4.0, 4), 100.0);
        assert_eq!(sub_tasks_score(1.0, 4), 25.0);
        assert_eq!(sub_tasks_score(0.0, 4), 0.0);
    }
}
