//! Layering of config sources: TOML files over the embedded default (the schema), then
//! `--set section.key=value` overrides, each key checked and its origin kept for messages.
//! [`layer_checked`] is the same layering for the sweep files.

use super::{err, Config, ConfigError, DEFAULT_NAME, DEFAULT_TOML};
use std::collections::BTreeMap;
use std::path::Path;

/// A merged TOML tree plus, for each leaf key, the source that set it last.
struct Layered {
    tree: toml::Table,
    origin: BTreeMap<String, String>,
}

impl Config {
    /// The embedded default configuration.
    pub fn default_paper() -> Config {
        Config::load(None, &[]).expect("embedded default config is valid")
    }

    /// Loads `file` (or the embedded default when `None`) and applies `sets` ("a.b=v") in order.
    pub fn load(file: Option<&Path>, sets: &[String]) -> Result<Config, ConfigError> {
        match file {
            Some(path) => {
                let name = path.display().to_string();
                let text = std::fs::read_to_string(path)
                    .map_err(|e| err(&name, "", "", format!("cannot read file: {e}")))?;
                Config::load_text(Some((&name, &text)), sets)
            }
            None => Config::load_text(None, sets),
        }
    }

    /// [`Config::load`] of a TOML text named `name` in messages (e.g. a checkpoint's saved
    /// config) instead of a file.
    pub fn load_text(user: Option<(&str, &str)>, sets: &[String]) -> Result<Config, ConfigError> {
        let schema: toml::Table = DEFAULT_TOML.parse().expect("embedded default parses");
        let mut layered = Layered {
            tree: schema.clone(),
            origin: BTreeMap::new(),
        };
        if let Some((name, text)) = user {
            let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
                err(name, "", "", format!("not valid TOML: {}", e.message()))
            })?;
            merge_table(&schema, &mut layered, &table, "", name)?;
        }
        for set in sets {
            let source = format!("--set {set}");
            let (key, raw) = set
                .split_once('=')
                .ok_or_else(|| err(&source, "", "", "expected key=value"))?;
            let key = key.trim();
            let value = parse_set_value(raw.trim());
            // Build a one-leaf table at the dotted path and merge it like a file.
            let mut leaf = toml::Table::new();
            let parts: Vec<&str> = key.split('.').collect();
            if parts.iter().any(|p| p.is_empty()) {
                return Err(err(&source, key, raw, "malformed key"));
            }
            let mut cursor = &mut leaf;
            for p in &parts[..parts.len() - 1] {
                cursor = cursor
                    .entry(p.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                    .as_table_mut()
                    .expect("just inserted a table");
            }
            cursor.insert(parts[parts.len() - 1].to_string(), value);
            merge_table(&schema, &mut layered, &leaf, "", &source)?;
        }
        let origin_of = |key: &str| -> String {
            layered
                .origin
                .get(key)
                .cloned()
                .or_else(|| user.map(|(name, _)| name.to_string()))
                .unwrap_or_else(|| DEFAULT_NAME.to_string())
        };
        let cfg: Config = toml::Value::Table(layered.tree.clone())
            .try_into()
            .map_err(|e: toml::de::Error| culprit(&schema, &layered, e, &origin_of))?;
        cfg.validate_with(&origin_of)?;
        Ok(cfg)
    }
}

/// The given key whose value the config's types refuse (an integer too large for its field:
/// the schema knows only "a non-negative integer"), named with its source; found by trying each
/// given key alone over the defaults. Without it the message named no key and blamed the
/// embedded default for a `--set train.buffer=1000000000000`.
fn culprit(
    schema: &toml::Table,
    layered: &Layered,
    e: toml::de::Error,
    origin_of: &dyn Fn(&str) -> String,
) -> ConfigError {
    for (key, source) in &layered.origin {
        let Some(value) = lookup(&layered.tree, key) else {
            continue;
        };
        let mut alone = schema.clone();
        set_path(&mut alone, key, value.clone());
        if let Err(e1) = toml::Value::Table(alone).try_into::<Config>() {
            return err(source, key, value, e1.message().to_string());
        }
    }
    err(&origin_of(""), "", "", e.message().to_string())
}

/// `--set` values are TOML literals; anything that does not parse is taken as a bare string.
fn parse_set_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match doc.parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").expect("key v present"),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

fn type_name(v: &toml::Value) -> &'static str {
    match v {
        toml::Value::String(_) => "a string",
        toml::Value::Integer(_) => "an integer",
        toml::Value::Float(_) => "a number",
        toml::Value::Boolean(_) => "a boolean",
        toml::Value::Datetime(_) => "a datetime",
        toml::Value::Array(_) => "an array",
        toml::Value::Table(_) => "a table",
    }
}

/// Lists whose default is empty, so that the schema cannot show their element type: the key and
/// an example element (any other empty default is a list of strings).
const EMPTY_LIST_ELEMENTS: &[(&str, [f64; 2])] = &[("env_dist.batteries", [0.0, 0.0])];

/// The schema value of `key`: `want`, or for an empty list of [`EMPTY_LIST_ELEMENTS`] a list of
/// its element type.
fn typed_schema(key: &str, want: &toml::Value) -> toml::Value {
    match (want, EMPTY_LIST_ELEMENTS.iter().find(|(k, _)| *k == key)) {
        (toml::Value::Array(w), Some((_, e))) if w.is_empty() => {
            toml::Value::Array(vec![toml::Value::Array(
                e.iter().map(|x| toml::Value::Float(*x)).collect(),
            )])
        }
        _ => want.clone(),
    }
}

/// Checks `value` against the schema value `want`; returns the value to store (integers are
/// widened to floats where the schema has a float).
fn conform(want: &toml::Value, value: &toml::Value) -> Option<toml::Value> {
    use toml::Value as V;
    match (want, value) {
        (V::Float(_), V::Integer(i)) => Some(V::Float(*i as f64)),
        (V::Float(_), V::Float(_)) => Some(value.clone()),
        (V::Integer(_), V::Integer(i)) if *i >= 0 => Some(value.clone()),
        (V::Boolean(_), V::Boolean(_)) | (V::String(_), V::String(_)) => Some(value.clone()),
        (V::Array(w), V::Array(items)) => {
            // The schema's first element is the element type (an empty list in the schema is a
            // list of strings); fixed pairs keep their length.
            let string = V::String(String::new());
            let elem = w.first().unwrap_or(&string);
            let fixed_pair = matches!(elem, V::Float(_)) && w.len() == 2;
            if fixed_pair && items.len() != 2 {
                return None;
            }
            let mut out = Vec::with_capacity(items.len());
            for it in items {
                out.push(conform(elem, it)?);
            }
            Some(V::Array(out))
        }
        _ => None,
    }
}

/// Checks `user` against `schema` — every key known, every value of the schema value's type
/// (integers accepted as floats, pairs of numbers of length 2, finite numbers) — and returns the
/// schema's tree with the user's values layered over it, and the origin of each given key
/// (dotted). Shared by the main config and the sweep configs.
pub fn layer_checked(
    schema: &toml::Table,
    user: &toml::Table,
    source: &str,
) -> Result<(toml::Table, BTreeMap<String, String>), ConfigError> {
    let mut layered = Layered {
        tree: schema.clone(),
        origin: BTreeMap::new(),
    };
    merge_table(schema, &mut layered, user, "", source)?;
    Ok((layered.tree, layered.origin))
}

/// What a value of the schema value `want`'s type is, for messages.
fn expected(want: &toml::Value) -> &'static str {
    use toml::Value as V;
    match want {
        V::Float(_) => "a finite number",
        V::Integer(_) => "a non-negative integer",
        V::Array(w) => match w.first() {
            Some(V::Float(_)) if w.len() == 2 => "a pair of numbers [a, b]",
            Some(V::String(_)) | None => "an array of strings",
            Some(V::Integer(_)) => "an array of non-negative integers",
            Some(V::Array(_)) => "an array of pairs of numbers [a, b]",
            _ => "an array",
        },
        other => type_name(other),
    }
}

/// Whether every number in `v` (recursively, through arrays) is finite.
fn finite(v: &toml::Value) -> bool {
    match v {
        toml::Value::Float(f) => f.is_finite(),
        toml::Value::Array(items) => items.iter().all(finite),
        _ => true,
    }
}

fn merge_table(
    schema: &toml::Table,
    layered: &mut Layered,
    user: &toml::Table,
    prefix: &str,
    source: &str,
) -> Result<(), ConfigError> {
    for (k, v) in user {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        let Some(want) = lookup(schema, &key) else {
            return Err(err(source, &key, v, "unknown key"));
        };
        if let (toml::Value::Table(_), toml::Value::Table(sub)) = (want, v) {
            merge_table(schema, layered, sub, &key, source)?;
            continue;
        }
        let typed = typed_schema(&key, want);
        let want = &typed;
        let Some(conformed) = conform(want, v) else {
            return Err(err(
                source,
                &key,
                v,
                format!("wrong type: expected {}", expected(want)),
            ));
        };
        if !finite(&conformed) {
            return Err(err(source, &key, v, "must be a finite number"));
        }
        set_path(&mut layered.tree, &key, conformed);
        layered.origin.insert(key, source.to_string());
    }
    Ok(())
}

fn lookup<'a>(t: &'a toml::Table, dotted: &str) -> Option<&'a toml::Value> {
    let mut parts = dotted.split('.');
    let mut cur = t.get(parts.next()?)?;
    for p in parts {
        cur = cur.as_table()?.get(p)?;
    }
    Some(cur)
}

fn set_path(t: &mut toml::Table, dotted: &str, v: toml::Value) {
    let parts: Vec<&str> = dotted.split('.').collect();
    let mut cur = t;
    for p in &parts[..parts.len() - 1] {
        cur = cur
            .get_mut(*p)
            .and_then(|x| x.as_table_mut())
            .expect("schema path exists");
    }
    cur.insert(parts[parts.len() - 1].to_string(), v);
}
