//! The control period δt as a value: one resolution, one equality, one display.
//!
//! Actors compute δt in floating point (a simulator's timestep times a frame
//! skip, `1.0 / hz`, an f32 widened to f64), so one frequency arrives as
//! several nearby numbers (0.025, 0.025000000000000001, 0.019999999552965164
//! for 0.02). A [`Dt`] is δt rounded to [`DT_RESOLUTION_SECONDS`], held as a
//! whole number of microseconds: every spelling of one frequency is one value,
//! equal, hashable and ordered exactly, and it prints as the decimal
//! (`0.0125`), which is how table topics, file names and metric lines spell it.
//!
//! # Layout
//! - [`DT_RESOLUTION_SECONDS`] — 1 µs.
//! - [`Dt`] — [`Dt::new`] (round), [`Dt::parse`] (text), [`Dt::seconds`];
//!   `Display`, serde as seconds.

use std::fmt;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// δt is compared at this resolution (1 µs: far below any control period the
/// replay accepts, `limits.min_dt` = 10 µs, far above f64 noise at 60 s).
pub const DT_RESOLUTION_SECONDS: f64 = 1e-6;

/// A control period, in whole microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Dt(i64);

impl Dt {
    /// `seconds` rounded to the nearest microsecond (non-finite input gives 0,
    /// which no table accepts).
    pub fn new(seconds: f64) -> Self {
        if !seconds.is_finite() {
            return Self(0);
        }
        Self((seconds / DT_RESOLUTION_SECONDS).round() as i64)
    }

    /// A δt written as a decimal number of seconds (`"0.005"`); `None` if it is
    /// not a positive number.
    pub fn parse(text: &str) -> Option<Self> {
        text.trim().parse::<f64>().ok().filter(|s| s.is_finite() && *s > 0.0).map(Self::new)
    }

    /// The period in seconds: the f64 nearest to the decimal, so `0.0125`
    /// stays `0.0125` (division by an exact power of ten).
    pub fn seconds(self) -> f64 {
        self.0 as f64 / 1e6
    }

    /// Whole microseconds.
    pub fn micros(self) -> i64 {
        self.0
    }
}

impl fmt::Display for Dt {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.seconds())
    }
}

impl Serialize for Dt {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_f64(self.seconds())
    }
}

impl<'de> Deserialize<'de> for Dt {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        Ok(Self::new(f64::deserialize(deserializer)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_spelling_of_one_period_is_one_value() {
        for (noisy, decimal) in [
            (0.0025 * 10.0, "0.025"),
            (0.002 * 40.0, "0.08"),
            (1.0 / 50.0, "0.02"),
            (0.02 + 1e-12, "0.02"),
            (f64::from(0.02f32), "0.02"),
            (f64::from(0.005f32), "0.005"),
            (0.0125, "0.0125"),
        ] {
            let dt = Dt::new(noisy);
            assert_eq!(dt, Dt::parse(decimal).expect("a number"), "{noisy}");
            assert_eq!(dt.to_string(), decimal);
            assert_eq!(dt.seconds().to_bits(), decimal.parse::<f64>().expect("f64").to_bits());
        }
        // A microsecond apart is another period.
        assert_ne!(Dt::new(0.019025490714000094), Dt::new(0.02));
        assert_eq!(Dt::new(0.019025490714000094).to_string(), "0.019025");
        assert_eq!(Dt::new(f64::NAN), Dt::new(0.0));
        assert!(Dt::parse("fast").is_none() && Dt::parse("-0.01").is_none());
    }

    #[test]
    fn rounding_is_idempotent_and_serde_is_seconds() {
        let mut x = 1e-5;
        while x < 60.0 {
            let dt = Dt::new(x);
            assert_eq!(Dt::new(dt.seconds()), dt, "{x}");
            x *= 1.37;
        }
        let dt: Dt = serde_json::from_str("0.019999999552965164").expect("json");
        assert_eq!(serde_json::to_string(&dt).expect("json"), "0.02");
    }
}
