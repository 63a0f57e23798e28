//! The control period δt as a table key: one resolution for every table.
//!
//! Actors compute δt in floating point (a simulator's timestep times a frame
//! skip, `1.0 / hz`, …), so one frequency can arrive as several nearby f64s
//! (0.025 and 0.025000000000000001). The replay snaps every chunk's δt to
//! [`DT_RESOLUTION_SECONDS`] before it keys a table or records the chunk, so
//! float noise maps to one table and one MCAP topic, and the recorded δt is
//! the table's.
//!
//! # Layout
//! - [`DT_RESOLUTION_SECONDS`] — 1 µs.
//! - [`quantise_dt`] — the nearest multiple, as the nearest f64 to it.

/// Table keys are δt rounded to this (1 µs: far below any control period the
/// replay accepts, `limits.min_dt` = 10 µs, far above f64 noise at 60 s).
pub const DT_RESOLUTION_SECONDS: f64 = 1e-6;

/// δt rounded to the nearest µs. Division by an exact power of ten keeps the
/// result the f64 nearest to the decimal (0.0025 stays `0.0025`). Non-finite
/// input is returned unchanged, for validation to refuse.
pub fn quantise_dt(dt: f64) -> f64 {
    if !dt.is_finite() {
        return dt;
    }
    let micros = (dt * 1e6).round();
    micros / 1e6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn float_noise_maps_to_the_decimal() {
        for (noisy, want) in [
            (0.0025 * 10.0, 0.025),
            (0.002 * 40.0, 0.08),
            (1.0 / 50.0, 0.02),
            (0.02 + 1e-12, 0.02),
            (0.019999999999, 0.02),
            (0.0125, 0.0125),
        ] {
            assert_eq!(quantise_dt(noisy).to_bits(), f64::to_bits(want), "{noisy}");
        }
        // Real differences of a µs or more stay apart.
        assert_ne!(quantise_dt(0.019025490714000094), quantise_dt(0.02));
        assert_eq!(quantise_dt(0.019025490714000094), 0.019025);
        assert!(quantise_dt(f64::NAN).is_nan());
        assert_eq!(quantise_dt(4e-7), 0.0, "below the resolution: refused by validation as not positive");
    }

    #[test]
    fn quantising_is_idempotent() {
        let mut x = 1e-5;
        while x < 60.0 {
            let q = quantise_dt(x);
            assert_eq!(quantise_dt(q).to_bits(), q.to_bits(), "{x}");
            x *= 1.37;
        }
    }
}
