//! docs/CONFIG.md, generated from the config types themselves: every key of
//! every config file stride reads, with its type, default and meaning (the
//! field's `///` doc). The types derive `schemars::JsonSchema` beside serde,
//! so the reference cannot drift from what is parsed; a test compares the
//! committed file with [`config_reference`] (`stride config-reference >
//! docs/CONFIG.md` regenerates it).
//!
//! # Layout
//! - [`config_reference`] — the whole page.
//! - `Page` — one section per config file kind: its keys as rows, nested
//!   tables as dotted keys, the other config kinds by link.

use std::fmt::Write as _;

use schemars::JsonSchema;
use serde_json::Value;

/// One config kind: its type, its title, its anchor, and where users meet it.
struct Kind {
    /// The type's schema name (what `$ref`s to it end in).
    name: &'static str,
    title: &'static str,
    anchor: &'static str,
    used_by: &'static str,
    schema: Value,
}

fn kind<T: JsonSchema>(title: &'static str, anchor: &'static str, used_by: &'static str) -> Kind {
    let schema = serde_json::to_value(schemars::schema_for!(T)).unwrap_or(Value::Null);
    Kind { name: leak(T::schema_name().into_owned()), title, anchor, used_by, schema }
}

/// Schema names live for the program (a handful, generated once).
fn leak(s: String) -> &'static str {
    Box::leak(s.into_boxed_str())
}

/// The reference page, Markdown.
pub fn config_reference() -> String {
    let kinds = [
        kind::<crate::run_config::RunConfig>(
            "`stride run`: the whole loop",
            "run",
            "`stride run FILE` (`deploy/configs/default.toml` is the embedded default; \
             `deploy/configs/examples/`); `--set KEY=VALUE` sets any key",
        ),
        kind::<crate::experiment::spec::ExperimentSpec>(
            "`stride experiment`: a comparison of methods",
            "experiment",
            "`stride experiment NAME|FILE` (`deploy/configs/experiments/*.toml`); `--set KEY=VALUE`",
        ),
        kind::<stride_actor::ActorConfig>(
            "Actors",
            "actor",
            "`stride actor --config FILE` (`deploy/actor.toml`), `python -m stride_actor --config FILE`, \
             and each `[[actors]]` entry of a run",
        ),
        kind::<stride_replay::ReplayConfig>(
            "The replay",
            "replay",
            "`stride replay --config FILE` (`deploy/replay.toml`, `deploy/k8s/base/replay.toml`) and a run's `[replay]`",
        ),
        kind::<stride_learner::LearnerConfig>(
            "The learner",
            "learner",
            "`stride learner --config FILE` (`deploy/learner.toml`, `deploy/k8s/base/learner.toml`) and a run's `[learner]`",
        ),
    ];
    let mut out = String::from(
        "# Configuration reference\n\n\
         Generated from the config types (`deploy/src/config_reference.rs`; regenerate with \
         `cargo run -p stride-deploy -- config-reference > docs/CONFIG.md`, checked by \
         `tests/tests/config_reference.rs`). Every file is TOML; an unknown key is refused, naming it. \
         A dotted key is a key of a nested table (`record.dir` is `dir` under `[record]`); `[]` is \
         an array of tables (`[[actors]]`). A default of `—` means absent (or, for a table, \
         its keys' defaults); `required` keys have none.\n",
    );
    for k in &kinds {
        let _ = write!(out, "\n## {}\n\n<a id=\"{}\"></a>Used by {}.\n\n", k.title, k.anchor, k.used_by);
        if let Some(d) = k.schema.get("description").and_then(Value::as_str) {
            let _ = writeln!(out, "{}\n", one_line(d));
        }
        out.push_str("| key | type | default | meaning |\n|---|---|---|---|\n");
        let page = Page { defs: k.schema.get("$defs").cloned().unwrap_or(Value::Null), kinds: &kinds, own: k.name };
        page.rows(&mut out, "", &k.schema, None);
    }
    out
}

struct Page<'a> {
    defs: Value,
    kinds: &'a [Kind],
    own: &'static str,
}

impl Page<'_> {
    /// `schema` with `$ref`s followed (and `Option`'s `anyOf [T, null]`
    /// unwrapped); the definition's name when it was a reference.
    fn resolve<'v>(&'v self, schema: &'v Value) -> (&'v Value, Option<&'v str>) {
        if let Some(r) = schema.get("$ref").and_then(Value::as_str) {
            let name = r.trim_start_matches("#/$defs/");
            return (self.defs.get(name).unwrap_or(schema), Some(name));
        }
        if let Some(any) = schema.get("anyOf").and_then(Value::as_array) {
            let not_null: Vec<&Value> = any.iter().filter(|v| v.get("type") != Some(&Value::from("null"))).collect();
            if let [only] = not_null[..] {
                return self.resolve(only);
            }
        }
        (schema, None)
    }

    fn other_kind(&self, name: Option<&str>) -> Option<&Kind> {
        name.and_then(|n| self.kinds.iter().find(|k| k.name == n && k.name != self.own))
    }

    /// The rows of `object`'s properties, keys prefixed with `prefix`.
    fn rows(&self, out: &mut String, prefix: &str, object: &Value, parent_default: Option<&Value>) {
        let Some(props) = object.get("properties").and_then(Value::as_object) else { return };
        let required: Vec<&str> = object
            .get("required")
            .and_then(Value::as_array)
            .map_or(Vec::new(), |r| r.iter().filter_map(Value::as_str).collect());
        for (key, prop) in props {
            let path = format!("{prefix}{key}");
            let required_mark = Value::from("(required)");
            let default = prop.get("default").or_else(|| parent_default.and_then(|d| d.get(key)));
            let default = if required.contains(&key.as_str()) { Some(&required_mark) } else { default };
            let (target, name) = self.resolve(prop);
            let meaning = prop.get("description").or_else(|| target.get("description")).and_then(Value::as_str);
            let meaning = meaning.map(one_line).unwrap_or_default();
            if let Some(kind) = self.other_kind(name) {
                row(out, &path, &format!("table: [{}](#{})", kind.anchor, kind.anchor), None, &meaning);
                continue;
            }
            if let Some(items) = target.get("items") {
                let (item, item_name) = self.resolve(items);
                if let Some(kind) = self.other_kind(item_name) {
                    let ty = format!("array of tables: [{}](#{})", kind.anchor, kind.anchor);
                    row(out, &path, &ty, None, &meaning);
                    continue;
                }
                if item.get("properties").is_some() {
                    row(out, &path, "array of tables", None, &meaning);
                    self.rows(out, &format!("{path}[]."), item, None);
                    continue;
                }
            }
            if target.get("properties").is_some() {
                row(out, &path, "table", None, &meaning);
                self.rows(out, &format!("{path}."), target, default);
                continue;
            }
            if let Some(variants) = target.get("oneOf").and_then(Value::as_array)
                && variants.iter().any(|v| v.get("properties").is_some())
            {
                // A tagged enum: each variant's keys, under the tag that picks it.
                row(out, &path, "table, one of the variants below", default, &meaning);
                for v in variants {
                    let tag = v
                        .get("properties")
                        .and_then(Value::as_object)
                        .and_then(|p| p.iter().find_map(|(k, s)| s.get("const").map(|c| format!("{k} = {c}"))));
                    let note = v.get("description").and_then(Value::as_str).map(one_line).unwrap_or_default();
                    let label = tag.unwrap_or_else(|| "variant".into());
                    row(out, &format!("{path} ({label})"), "variant", None, &note);
                    self.rows(out, &format!("{path}."), v, None);
                }
                continue;
            }
            row(out, &path, &self.type_of(target), default, &meaning);
        }
    }

    fn type_of(&self, schema: &Value) -> String {
        let (schema, _) = self.resolve(schema);
        if let Some(values) = schema.get("enum").and_then(Value::as_array) {
            return values.iter().map(|v| format!("`{v}`")).collect::<Vec<_>>().join(" \\| ");
        }
        if let Some(variants) = schema.get("oneOf").and_then(Value::as_array) {
            let values: Vec<String> = variants
                .iter()
                .filter_map(|v| v.get("const").or_else(|| v.get("enum").and_then(|e| e.get(0))))
                .map(|v| format!("`{v}`"))
                .collect();
            if !values.is_empty() {
                return values.join(" \\| ");
            }
        }
        if let Some(const_value) = schema.get("const") {
            return format!("`{const_value}`");
        }
        let types: Vec<&str> = match schema.get("type") {
            Some(Value::String(t)) => vec![t.as_str()],
            Some(Value::Array(ts)) => ts.iter().filter_map(Value::as_str).filter(|t| *t != "null").collect(),
            _ => Vec::new(),
        };
        match types.first().copied() {
            Some("array") => {
                format!("array of {}", schema.get("items").map_or("values".into(), |i| self.type_of(i)))
            }
            Some("object") => match schema.get("additionalProperties") {
                Some(v) if v.is_object() => format!("table of {}", self.type_of(v)),
                _ => "table".into(),
            },
            Some("integer") => "integer".into(),
            Some(other) => other.into(),
            None => "any".into(),
        }
    }
}

fn row(out: &mut String, key: &str, ty: &str, default: Option<&Value>, meaning: &str) {
    let default = match default {
        None | Some(Value::Null) => "—".to_owned(),
        Some(Value::String(s)) if s == "(required)" => "required".to_owned(),
        Some(Value::Object(o)) if !o.is_empty() => "(table)".to_owned(),
        Some(v) => format!("`{v}`"),
    };
    let _ = writeln!(out, "| `{key}` | {ty} | {} | {} |", default.replace('|', "\\|"), meaning.replace('|', "\\|"));
}

/// A doc comment as one line.
fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_kind_and_its_nested_keys_are_listed() {
        let page = super::config_reference();
        for key in [
            "| `actors` | array of tables: [actor](#actor)",
            "| `record.dir` |",
            "| `token_file` |",
            "| `sampler.mode` |",
            "| `limits.max_tables` |",
            "| `python.frame_skip` |",
            "| `env.reward (kind = \"sparse\")` |",
        ] {
            assert!(page.contains(key), "{key} missing");
        }
    }
}
