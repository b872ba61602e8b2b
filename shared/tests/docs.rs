//! `docs/configuration.md` against the config types: every key a run config has is documented
//! in the section of its table, and the page names no key that does not exist.

use std::collections::BTreeSet;

/// Every `(table, key)` of a resolved config; top-level keys have table "".
fn config_keys() -> BTreeSet<(String, String)> {
    // Every optional env_config key set, so that the serialised table lists them all.
    let cfg = arcrl_shared::config::load("nav2d-wall", &[]).unwrap();
    let value = toml::Value::try_from(&cfg).unwrap();
    let mut keys = BTreeSet::new();
    for (k, v) in value.as_table().unwrap() {
        match v.as_table() {
            Some(t) => keys.extend(t.keys().map(|sub| (k.clone(), sub.clone()))),
            None => {
                keys.insert((String::new(), k.clone()));
            }
        }
    }
    let env_fields = serde_json::to_value(arcrl_shared::env::EnvConfig::default()).unwrap();
    keys.extend(env_fields.as_object().unwrap().keys().map(|k| ("env_config".to_string(), k.clone())));
    keys
}

/// The page's `(table, key)` pairs: the first backticked word of each table row, under the
/// section heading that names one of `tables` (`## Top level`, `## \`env_config\``,
/// `## \`[repr]\``…); a top-level row naming a table is that table's pointer, not a key.
fn documented_keys(page: &str, tables: &BTreeSet<String>) -> BTreeSet<(String, String)> {
    let mut keys = BTreeSet::new();
    let mut table: Option<String> = None;
    for line in page.lines() {
        if let Some(heading) = line.strip_prefix("## ") {
            table = if heading.starts_with("Top level") {
                Some(String::new())
            } else {
                heading
                    .split('`')
                    .nth(1)
                    .map(|t| t.trim_matches(|c| c == '[' || c == ']').to_string())
                    .filter(|t| tables.contains(t))
            };
            continue;
        }
        let (Some(t), Some(row)) = (&table, line.strip_prefix("| `")) else { continue };
        if let Some(key) = row.split('`').next().filter(|k| !(t.is_empty() && tables.contains(*k))) {
            keys.insert((t.clone(), key.to_string()));
        }
    }
    keys
}

#[test]
fn every_config_key_is_documented_and_every_documented_key_exists() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/configuration.md");
    let page = std::fs::read_to_string(path).unwrap();
    let code = config_keys();
    let tables: BTreeSet<String> = code.iter().map(|(t, _)| t.clone()).filter(|t| !t.is_empty()).collect();
    let docs = documented_keys(&page, &tables);
    assert!(code.len() > 100 && tables.len() > 8, "the config's keys were not all found: {code:?}");
    let missing: Vec<_> = code.difference(&docs).collect();
    let stale: Vec<_> = docs.difference(&code).collect();
    assert!(missing.is_empty(), "keys without a row in docs/configuration.md: {missing:?}");
    assert!(stale.is_empty(), "rows in docs/configuration.md for keys that do not exist: {stale:?}");
}
