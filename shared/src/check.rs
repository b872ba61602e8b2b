//! The one shape of a config check: `Result<(), String>`, the error naming the key and saying why
//! (`` `repr.lr` must be a finite number > 0 ``). Every table's `validate` and every check across
//! tables in `config::load` returns it; `config::load` turns it into a `ConfigError`.

use std::fmt::Display;

/// Refuses `key`: the error `` `key` why ``.
pub fn refuse<T>(key: &str, why: impl Display) -> Result<T, String> {
    Err(format!("`{key}` {why}"))
}

/// Refuses the first of `counts` that is 0, as "must be at least 1".
pub fn at_least_one(counts: &[(&str, usize)]) -> Result<(), String> {
    match counts.iter().find(|(_, v)| *v == 0) {
        Some((key, _)) => refuse(key, "must be at least 1"),
        None => Ok(()),
    }
}

/// Refuses the first of `values` for which `holds` is false, saying `why`.
pub fn each(values: &[(&str, f32)], holds: impl Fn(f32) -> bool, why: &str) -> Result<(), String> {
    match values.iter().find(|(_, v)| !holds(*v)) {
        Some((key, _)) => refuse(key, why),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refusal_names_the_first_key_that_fails() {
        assert_eq!(refuse::<()>("a.b", "must be 1"), Err("`a.b` must be 1".to_string()));
        assert_eq!(at_least_one(&[("x", 1), ("y", 0), ("z", 0)]), Err("`y` must be at least 1".into()));
        assert_eq!(at_least_one(&[("x", 1)]), Ok(()));
        let finite = |v: f32| v.is_finite();
        assert_eq!(
            each(&[("p", 1.0), ("q", f32::NAN)], finite, "must be finite"),
            Err("`q` must be finite".into())
        );
        assert_eq!(each(&[("p", 1.0)], finite, "must be finite"), Ok(()));
    }
}
