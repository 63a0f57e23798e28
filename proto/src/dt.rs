//! δt as a table key: the replay snaps every chunk's δt to one resolution
//! before it keys a table or records the chunk, so float noise maps to one
//! table and one MCAP topic, and the recorded δt is the table's. The value
//! type is [`Dt`] (`stride-records`); this is its use on raw chunk fields.
//!
//! # Layout
//! - [`Dt`], [`DT_RESOLUTION_SECONDS`] — re-exported from `stride_records::dt`.
//! - [`quantise_dt`] — a chunk's f64 δt as its table's.

pub use stride_records::dt::{DT_RESOLUTION_SECONDS, Dt};

/// δt rounded to the nearest µs (`Dt::new(dt).seconds()`). Non-finite input is
/// returned unchanged, for validation to refuse.
pub fn quantise_dt(dt: f64) -> f64 {
    if !dt.is_finite() {
        return dt;
    }
    Dt::new(dt).seconds()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn float_noise_maps_to_the_decimal_and_nan_stays_for_validation() {
        assert_eq!(quantise_dt(0.0025 * 10.0).to_bits(), 0.025f64.to_bits());
        assert!(quantise_dt(f64::NAN).is_nan());
        assert_eq!(quantise_dt(4e-7), 0.0, "below the resolution: refused by validation as not positive");
    }
}
