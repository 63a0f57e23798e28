//! A control interval δt usable as a map key: `stride_records::dt::Dt`, the
//! one δt type of every process (µs resolution). δt arrives as JSON numbers
//! (`"dt": 0.02`), as map keys written with f64 or f32 `Display` (`"0.02"`),
//! and as f32 values widened to f64 (0.019999999552965164); all name one `Dt`.

pub use stride_records::dt::Dt;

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
