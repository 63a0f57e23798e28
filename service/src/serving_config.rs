//! How a stride gRPC service is exposed: the settings the replay and the
//! learner share, flattened into each one's config (the same keys at the top
//! level of `replay.toml` and `learner.toml`).
//!
//! # Layout
//! - [`ServingConfig`] — token, TLS, the insecure opt-out, the metrics and
//!   health ports; [`ServingConfig::problems`] and [`ServingConfig::exposure`].

use std::path::PathBuf;

use serde::{Deserialize, Deserializer, Serialize};

use crate::auth::Exposure;

/// Token, TLS and the operations ports of one gRPC service.
///
/// Flattened, a field's type error would lose its key (serde's flatten reads
/// these from the outer table's leftovers), so each field names itself.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default)]
pub struct ServingConfig {
    /// A file holding the bearer token the service's guarded RPCs require
    /// (absent: no token). The replay: `Insert`, and without a
    /// `read_token_file` also `Sample`, `SampleStream` and `Info`; the
    /// learner: `WatchPolicy`, `GetPolicy` and `Act`.
    #[serde(deserialize_with = "named::token_file")]
    pub token_file: Option<PathBuf>,
    /// TLS certificate chain (PEM); with `tls_key`, the service speaks TLS only.
    #[serde(deserialize_with = "named::tls_cert")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM).
    #[serde(deserialize_with = "named::tls_key")]
    pub tls_key: Option<PathBuf>,
    /// Allow a non-loopback listen address without TLS and a token.
    #[serde(deserialize_with = "named::insecure")]
    pub insecure: bool,
    /// Serve Prometheus metrics at `http://<this>/metrics` (absent: no endpoint),
    /// e.g. `127.0.0.1:9464`. Names and meanings: `docs/DATA_PLANE.md`, "Metrics".
    #[serde(deserialize_with = "named::metrics_listen")]
    pub metrics_listen: Option<String>,
    /// Serve only the gRPC health service, plaintext, on this address (absent:
    /// none), for probes that speak neither TLS nor tokens (the kubelet's).
    #[serde(deserialize_with = "named::health_listen")]
    pub health_listen: Option<String>,
}

/// Each field's deserializer, its errors prefixed with its name.
mod named {
    use super::*;

    fn named<'de, D: Deserializer<'de>, T: Deserialize<'de>>(field: &str, d: D) -> Result<T, D::Error> {
        T::deserialize(d).map_err(|e| serde::de::Error::custom(format!("{field}: {e}")))
    }

    macro_rules! fields {
        ($($name:ident: $ty:ty),*) => {$(
            pub(super) fn $name<'de, D: Deserializer<'de>>(d: D) -> Result<$ty, D::Error> {
                named(stringify!($name), d)
            }
        )*};
    }

    fields!(
        token_file: Option<PathBuf>,
        tls_cert: Option<PathBuf>,
        tls_key: Option<PathBuf>,
        insecure: bool,
        metrics_listen: Option<String>,
        health_listen: Option<String>
    );
}

impl ServingConfig {
    /// Every problem, each naming its field.
    pub fn problems(&self) -> Vec<String> {
        let mut problems =
            crate::ops_ports::address_problems(self.metrics_listen.as_deref(), self.health_listen.as_deref());
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            problems.push("tls_cert, tls_key: give both or neither".into());
        }
        problems
    }

    /// What the listen rule needs to know (`auth::server_builder`).
    pub fn exposure(&self) -> Exposure<'_> {
        Exposure {
            tls: self.tls_cert.as_deref().zip(self.tls_key.as_deref()),
            token: self.token_file.is_some(),
            insecure: self.insecure,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Flattened into a config as the replay's and the learner's are.
    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Service {
        #[allow(dead_code)]
        listen: String,
        #[serde(flatten)]
        serving: ServingConfig,
    }

    #[test]
    fn flattened_keys_parse_and_a_bad_one_is_named() {
        let ok: Service = toml::from_str("listen = \"x\"\ninsecure = true\ntoken_file = \"t\"\n").expect("parses");
        assert!(ok.serving.insecure && ok.serving.token_file.as_deref() == Some(std::path::Path::new("t")));
        for (text, named) in [
            ("listen = \"x\"\ninsecure = \"yes\"\n", "insecure"),
            ("listen = \"x\"\ntoken_file = 5\n", "token_file"),
            ("listen = \"x\"\nmetrics_listen = false\n", "metrics_listen"),
            ("listen = \"x\"\ntokn_file = \"t\"\n", "tokn_file"),
        ] {
            let err = toml::from_str::<Service>(text).expect_err(text).to_string();
            assert!(err.contains(named), "{text}: {err}");
        }
    }

    #[test]
    fn half_a_tls_pair_and_bad_ports_are_named() {
        let config = ServingConfig {
            tls_cert: Some("cert.pem".into()),
            metrics_listen: Some("not an address".into()),
            ..ServingConfig::default()
        };
        let problems = config.problems().join("; ");
        assert!(problems.contains("tls_cert, tls_key") && problems.contains("metrics_listen"), "{problems}");
        assert!(ServingConfig::default().problems().is_empty());
    }
}
