//! How episodes end: a terminal state, or a time limit.
//!
//! The two must stay distinct all the way to the learner: after a terminal
//! state there is nothing to bootstrap from, after a time-limit truncation
//! there is (the state is an ordinary state). Environments report terminal
//! states; the data collection owns the time limit, here.
//!
//! Episode length is best given in seconds when data at several control
//! frequencies is collected: 500 steps are 10 s at δt = 0.02 but only 2.5 s at
//! δt = 0.005, shorter than a torque-limited pendulum swing-up.
//!
//! # Layout
//! - [`EpisodeLength`] — steps or seconds, as configured.
//! - [`TimeLimit`] — the length converted to steps for one δt (ceil).
//! - [`EpisodeEnd`] — terminal or truncated, mapped onto the chunk flags.

use crate::error::{ActorError, Result};

/// Configured episode length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EpisodeLength {
    /// A fixed number of control steps, whatever δt is.
    Steps(u64),
    /// A fixed amount of simulated time; converted to `ceil(seconds / dt)` steps.
    Seconds(f64),
}

/// Relative slack when converting seconds to steps, so that 10 s / 0.01 s
/// (= 1000.0000000000001 in f64) is 1000 steps and not 1001.
const STEP_ROUNDING_SLACK: f64 = 1e-9;

/// Truncates episodes after a fixed number of steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimeLimit {
    max_steps: u64,
}

impl TimeLimit {
    /// The limit for control period `dt`.
    ///
    /// ```
    /// use stride_actor::{EpisodeLength, TimeLimit};
    /// // The same 10 s episode is 500 steps at δt = 0.02 and 2000 at δt = 0.005.
    /// assert_eq!(TimeLimit::new(EpisodeLength::Seconds(10.0), 0.02)?.max_steps(), 500);
    /// assert_eq!(TimeLimit::new(EpisodeLength::Seconds(10.0), 0.005)?.max_steps(), 2000);
    /// # Ok::<(), stride_actor::ActorError>(())
    /// ```
    pub fn new(length: EpisodeLength, dt: f64) -> Result<Self> {
        let invalid = |problem: String| ActorError::InvalidConfig { problems: vec![problem] };
        let max_steps = match length {
            EpisodeLength::Steps(0) => {
                return Err(invalid("episode length must be at least 1 step".into()));
            }
            EpisodeLength::Steps(n) => n,
            EpisodeLength::Seconds(s) => {
                if !(s.is_finite() && s > 0.0 && dt.is_finite() && dt > 0.0) {
                    return Err(invalid(format!("episode of {s} s at dt = {dt} s is not a positive length")));
                }
                let exact = s / dt;
                let nearest = exact.round();
                let steps = if (exact - nearest).abs() <= STEP_ROUNDING_SLACK * nearest.max(1.0) {
                    nearest
                } else {
                    exact.ceil()
                };
                if steps > u64::MAX as f64 {
                    return Err(invalid(format!("episode of {s} s at dt = {dt} s has too many steps")));
                }
                // Truncation is intended: `steps` is a positive whole number below u64::MAX.
                (steps as u64).max(1)
            }
        };
        Ok(Self { max_steps })
    }

    /// Steps per episode.
    pub fn max_steps(&self) -> u64 {
        self.max_steps
    }

    /// Whether an episode that has taken `steps_taken` steps must be cut now.
    pub fn reached(&self, steps_taken: u64) -> bool {
        steps_taken >= self.max_steps
    }
}

/// Why an episode ended after its last step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeEnd {
    /// The environment reached a terminal state.
    Terminal,
    /// The time limit cut the episode; the last state is not terminal.
    Truncated,
}

impl EpisodeEnd {
    /// `(terminal, truncated)` for [`stride_proto::ChunkFlags::new`].
    pub fn flag_bits(self) -> (bool, bool) {
        match self {
            EpisodeEnd::Terminal => (true, false),
            EpisodeEnd::Truncated => (false, true),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_convert_with_ceil_and_no_float_noise() {
        let steps = |s, dt| TimeLimit::new(EpisodeLength::Seconds(s), dt).expect("valid").max_steps();
        assert_eq!(steps(10.0, 0.02), 500);
        assert_eq!(steps(10.0, 0.01), 1000);
        assert_eq!(steps(10.0, 0.005), 2000);
        assert_eq!(steps(10.0, 0.03), 334);
        assert_eq!(steps(0.001, 0.02), 1);
    }

    #[test]
    fn steps_are_taken_as_given() {
        let limit = TimeLimit::new(EpisodeLength::Steps(7), 0.5).expect("valid");
        assert_eq!(limit.max_steps(), 7);
        assert!(!limit.reached(6));
        assert!(limit.reached(7));
    }

    #[test]
    fn nonsense_lengths_are_errors() {
        assert!(TimeLimit::new(EpisodeLength::Steps(0), 0.02).is_err());
        assert!(TimeLimit::new(EpisodeLength::Seconds(-1.0), 0.02).is_err());
        assert!(TimeLimit::new(EpisodeLength::Seconds(1.0), 0.0).is_err());
        assert!(TimeLimit::new(EpisodeLength::Seconds(f64::NAN), 0.02).is_err());
        assert!(TimeLimit::new(EpisodeLength::Seconds(1e300), 1e-300).is_err());
    }

    #[test]
    fn end_maps_to_flags() {
        assert_eq!(EpisodeEnd::Terminal.flag_bits(), (true, false));
        assert_eq!(EpisodeEnd::Truncated.flag_bits(), (false, true));
    }
}
