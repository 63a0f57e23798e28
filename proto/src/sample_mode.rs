//! The sample mode: how the n of each sampled row is chosen. One enum for
//! learner configs, experiment methods, the command line and the wire.
//!
//! # Layout
//! - [`SampleMode`] — serde (`one_step`, `adaptive`, `max_n`, `fixed`), text
//!   (the same names), and the protobuf enum ([`SampleMode::wire`],
//!   [`SampleMode::from_wire`]).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::pb;

/// How n is chosen for a row of δt (N: the request's horizon in seconds).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SampleMode {
    /// n = 1 for every row: naive mixing.
    OneStep,
    /// n = N / δt, fractional n rounded by a Bernoulli draw: the paper's method.
    #[default]
    Adaptive,
    /// n = N / (the finest δt) for every row.
    MaxN,
    /// n = the request's `fixed_n` for every row.
    Fixed,
}

impl SampleMode {
    /// Every mode, in the order the wire numbers them.
    pub const ALL: [SampleMode; 4] = [SampleMode::OneStep, SampleMode::Adaptive, SampleMode::MaxN, SampleMode::Fixed];

    /// The mode's name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SampleMode::OneStep => "one_step",
            SampleMode::Adaptive => "adaptive",
            SampleMode::MaxN => "max_n",
            SampleMode::Fixed => "fixed",
        }
    }

    /// The protobuf value of `SampleRequest.mode`.
    pub fn wire(self) -> pb::SampleMode {
        match self {
            SampleMode::OneStep => pb::SampleMode::OneStep,
            SampleMode::Adaptive => pb::SampleMode::Adaptive,
            SampleMode::MaxN => pb::SampleMode::MaxN,
            SampleMode::Fixed => pb::SampleMode::Fixed,
        }
    }

    /// A request's mode; `SAMPLE_MODE_UNSPECIFIED` is the default, adaptive;
    /// `None` for a value this version does not know.
    pub fn from_wire(value: i32) -> Option<Self> {
        match pb::SampleMode::try_from(value).ok()? {
            pb::SampleMode::Unspecified | pb::SampleMode::Adaptive => Some(SampleMode::Adaptive),
            pb::SampleMode::OneStep => Some(SampleMode::OneStep),
            pb::SampleMode::MaxN => Some(SampleMode::MaxN),
            pb::SampleMode::Fixed => Some(SampleMode::Fixed),
        }
    }
}

impl fmt::Display for SampleMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not a sample mode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is not a sample mode: one_step, adaptive, max_n or fixed")]
pub struct UnknownSampleMode(pub String);

impl FromStr for SampleMode {
    type Err = UnknownSampleMode;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        SampleMode::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| UnknownSampleMode(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_name_per_mode_in_text_serde_and_on_the_wire() {
        for mode in SampleMode::ALL {
            assert_eq!(mode.name().parse::<SampleMode>(), Ok(mode));
            assert_eq!(serde_json::to_string(&mode).expect("json"), format!("\"{}\"", mode.name()));
            assert_eq!(SampleMode::from_wire(mode.wire() as i32), Some(mode));
        }
        assert_eq!(SampleMode::from_wire(pb::SampleMode::Unspecified as i32), Some(SampleMode::Adaptive));
        assert_eq!(SampleMode::from_wire(99), None);
        assert!("max-n".parse::<SampleMode>().unwrap_err().to_string().contains("max_n"));
    }
}
