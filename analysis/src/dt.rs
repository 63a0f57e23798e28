//! A control interval δt usable as a map key.
//!
//! δt arrives as JSON numbers (`"dt": 0.02`), as map keys written with f64 or f32 `Display`
//! (`"0.02"`), and as f32 values widened to f64 (0.019999999552965164). All of these must
//! name the same interval, so the key is δt rounded to nanoseconds, far below any interval
//! the simulator uses and far above float noise.

use std::fmt;

/// A control interval in seconds, compared at nanosecond resolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Dt(i64);

impl Dt {
    /// The key for `seconds`.
    pub fn new(seconds: f64) -> Self {
        Self((seconds * 1e9).round() as i64)
    }

    /// Parses a key written as a decimal number (`"0.005"`); `None` if it is not one.
    pub fn parse(text: &str) -> Option<Self> {
        text.trim().parse::<f64>().ok().filter(|s| s.is_finite() && *s > 0.0).map(Self::new)
    }

    /// The interval in seconds; the nearest f64 to the decimal value, so it prints as
    /// the keys in the input files do.
    pub fn seconds(self) -> f64 {
        self.0 as f64 / 1e9
    }
}

impl fmt::Display for Dt {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.seconds())
    }
}

impl serde::Serialize for Dt {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_f64(self.seconds())
    }
}

/// Sorts coarse intervals first, the paper's row order.
pub(crate) fn sort_coarse_first(dts: &mut Vec<Dt>) {
    dts.sort_by(|a, b| b.cmp(a));
    dts.dedup();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_and_f64_spellings_are_one_key() {
        assert_eq!(Dt::new(0.02), Dt::parse("0.02").unwrap());
        assert_eq!(Dt::new(f64::from(0.02f32)), Dt::new(0.02));
        assert_eq!(Dt::new(f64::from(0.005f32)), Dt::parse("0.005").unwrap());
    }

    #[test]
    fn displays_like_the_input_keys() {
        for key in ["0.02", "0.01", "0.005", "0.05"] {
            assert_eq!(Dt::parse(key).unwrap().to_string(), key);
        }
    }

    #[test]
    fn rejects_non_numbers() {
        assert!(Dt::parse("fast").is_none());
        assert!(Dt::parse("-0.01").is_none());
    }
}
