//! `--set key=value` on the command line: any field of a TOML config (a
//! learner config, an experiment spec) set without editing the file, with
//! the same names and validation as the file.
//!
//! `key` is a dotted path (`policy_lr`, `learner.sampler.discount_scaling`);
//! `value` is a TOML value (`3e-5`, `true`, `[64, 64]`, `"constant"`), and a
//! bare word that is not one is taken as a string (`constant`).
//!
//! # Layout
//! - [`apply`] — the overrides onto a parsed TOML table.
//! - [`parse_with`] — TOML text plus overrides into a typed config.

use anyhow::{Context, bail};
use serde::de::DeserializeOwned;

/// Sets each `key=value` of `sets` in `table`, creating tables on the way.
pub fn apply(table: &mut toml::Table, sets: &[String]) -> anyhow::Result<()> {
    for set in sets {
        let Some((key, raw)) = set.split_once('=') else {
            bail!("--set {set}: expected key=value, e.g. policy_lr=3e-5");
        };
        let path: Vec<&str> = key.trim().split('.').collect();
        if path.iter().any(|p| p.is_empty()) {
            bail!("--set {set}: `{key}` is not a dotted field name");
        }
        let value = parse_value(raw.trim());
        let (last, parents) = path.split_last().context("a key has at least one part")?;
        let mut here = &mut *table;
        for (depth, part) in parents.iter().enumerate() {
            let entry = here.entry((*part).to_owned()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
            let toml::Value::Table(next) = entry else {
                bail!("--set {set}: `{}` is a value, not a table", path[..=depth].join("."));
            };
            here = next;
        }
        here.insert((*last).to_owned(), value);
    }
    Ok(())
}

/// A TOML value, or the text as a string when it is not one.
fn parse_value(raw: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_owned()))
}

/// `text` (TOML) with `sets` applied, as a `T`; `what` names it in errors.
pub fn parse_with<T: DeserializeOwned>(text: &str, sets: &[String], what: &str) -> anyhow::Result<T> {
    let mut table: toml::Table = toml::from_str(text).with_context(|| format!("parsing {what}"))?;
    apply(&mut table, sets).with_context(|| format!("overriding {what}"))?;
    table.try_into().with_context(|| format!("parsing {what} with --set {}", sets.join(" --set ")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dotted_keys_set_typed_values_and_bad_ones_name_the_key() {
        let mut table: toml::Table = toml::from_str("a = 1\n[learner]\nq_lr = 3e-4\n").unwrap();
        let sets =
            ["learner.policy_lr=3e-5", "learner.sampler.discount_scaling=constant", "hidden=[64, 64]", "b = true"]
                .map(String::from);
        apply(&mut table, &sets).unwrap();
        assert_eq!(table["learner"]["policy_lr"].as_float(), Some(3e-5));
        assert_eq!(table["learner"]["q_lr"].as_float(), Some(3e-4), "untouched fields stay");
        assert_eq!(table["learner"]["sampler"]["discount_scaling"].as_str(), Some("constant"));
        assert_eq!(table["hidden"].as_array().map(Vec::len), Some(2));
        assert_eq!(table["b"].as_bool(), Some(true));
        let err = apply(&mut table, &["a.b=1".to_owned()]).unwrap_err().to_string();
        assert!(err.contains("`a` is a value"), "{err}");
        assert!(apply(&mut table, &["nothing".to_owned()]).unwrap_err().to_string().contains("key=value"));
        assert!(apply(&mut table, &["a..b=1".to_owned()]).is_err());
    }

    #[test]
    fn a_misspelt_field_is_refused_by_the_config_type() {
        let err = parse_with::<stride_learner::LearnerConfig>("", &["policy_rate=1".to_owned()], "learner config")
            .unwrap_err();
        assert!(format!("{err:#}").contains("policy_rate"), "{err:#}");
        let ok: stride_learner::LearnerConfig =
            parse_with("policy_lr = 1e-3", &["reward_scale=2".to_owned()], "learner config").unwrap();
        assert_eq!((ok.policy_lr, ok.reward_scale), (1e-3, 2.0));
    }
}
