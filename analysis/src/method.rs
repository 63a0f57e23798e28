//! Names and order of the training methods compared in an experiment.
//!
//! Methods are open strings (a new baseline needs no change here); the four of the paper
//! and behaviour cloning (the floor) get their display names and a fixed column order,
//! any other follows them by name.

/// The methods the paper compares, then the behaviour-cloning floor, in table column order.
pub const KNOWN: [(&str, &str); 5] = [
    ("naive", "Naive mixing"),
    ("adaptive", "Adaptive N-step"),
    ("max_n", "Max N-step"),
    ("individual", "Individual training"),
    ("bc", "Behaviour cloning"),
];

/// The name a reader sees: "Adaptive N-step" for `adaptive`, the string itself otherwise.
pub fn display_name(method: &str) -> String {
    KNOWN.iter().find(|(key, _)| *key == method).map_or_else(|| method.to_string(), |(_, name)| name.to_string())
}

/// Sort key putting the known methods first, in paper order.
pub fn sort_key(method: &str) -> (usize, String) {
    let rank = KNOWN.iter().position(|(key, _)| *key == method).unwrap_or(KNOWN.len());
    (rank, method.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_first_then_by_name() {
        let mut methods = vec!["zeta", "bc", "individual", "adaptive", "alpha", "naive"];
        methods.sort_by_key(|m| sort_key(m));
        assert_eq!(methods, ["naive", "adaptive", "individual", "bc", "alpha", "zeta"]);
        assert_eq!(display_name("max_n"), "Max N-step");
        assert_eq!(display_name("zeta"), "zeta");
    }
}
