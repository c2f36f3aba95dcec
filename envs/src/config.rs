use std::fmt::Display;
use std::ops::{Bound, RangeBounds};

use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::EnvError;

/// Parses an env config from JSON, filling absent keys with their defaults.
///
/// `null` is the empty config; anything else but a JSON object is refused at the root. (serde
/// reads a struct from a sequence too, by position, which would skip the unknown-key check:
/// `[7]` would set cartpole's first field.) Config structs use `#[serde(deny_unknown_fields)]`,
/// so an unknown key is refused with serde's "expected one of …" list, and the error names the
/// path of the offending key or value.
pub fn parse_config<T: DeserializeOwned>(value: &Value) -> Result<T, EnvError> {
    let empty = Value::Object(Default::default());
    let value = match value {
        Value::Null => &empty,
        Value::Object(_) => value,
        other => {
            let kind = match other {
                Value::Array(_) => "an array",
                Value::String(_) => "a string",
                Value::Number(_) => "a number",
                _ => "a boolean",
            };
            return Err(invalid(
                "(root)",
                format!("a config must be a JSON object (or null), not {kind}"),
            ));
        }
    };
    serde_path_to_error::deserialize(value).map_err(|err| {
        let path = err.path().to_string();
        EnvError::InvalidConfig {
            key: if path == "." { "(root)".into() } else { path },
            message: err.into_inner().to_string(),
        }
    })
}

/// A semantic config check that failed: `key` must hold something else.
pub(crate) fn invalid(key: impl Into<String>, message: impl Into<String>) -> EnvError {
    EnvError::InvalidConfig {
        key: key.into(),
        message: message.into(),
    }
}

/// A number a range check understands: floats must also be finite, whatever the range says.
pub trait Checked: PartialOrd + Copy + Display {
    /// What the message calls a valid value: "a finite number" or "an integer".
    const WHAT: &'static str;
    fn is_finite_number(self) -> bool;
    /// How messages print it: short scientific notation for very large or small floats.
    fn show(self) -> String {
        self.to_string()
    }
}

fn show_float(v: f64) -> String {
    let a = v.abs();
    if a.is_finite() && a != 0.0 && !(1e-4..1e16).contains(&a) {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

impl Checked for f64 {
    const WHAT: &'static str = "a finite number";
    fn is_finite_number(self) -> bool {
        self.is_finite()
    }
    fn show(self) -> String {
        show_float(self)
    }
}

impl Checked for f32 {
    const WHAT: &'static str = "a finite number";
    fn is_finite_number(self) -> bool {
        self.is_finite()
    }
    fn show(self) -> String {
        show_float(self.into())
    }
}

macro_rules! checked_int {
    ($($t:ty),*) => {$(
        impl Checked for $t {
            const WHAT: &'static str = "an integer";
            fn is_finite_number(self) -> bool {
                true
            }
        }
    )*};
}
checked_int!(u8, u16, u32, u64, usize, i32, i64);

/// `v` if it is finite and inside `range`, else the message that says what is valid:
/// "must be a finite number in (0, 10], got 1e300". Ranges print as intervals.
pub(crate) fn out_of_range<T: Checked>(v: T, range: &impl RangeBounds<T>) -> Option<String> {
    if v.is_finite_number() && range.contains(&v) {
        return None;
    }
    let lo = match range.start_bound() {
        Bound::Included(b) => format!("[{}", b.show()),
        Bound::Excluded(b) => format!("({}", b.show()),
        Bound::Unbounded => "(-∞".to_string(),
    };
    let hi = match range.end_bound() {
        Bound::Included(b) => format!("{}]", b.show()),
        Bound::Excluded(b) => format!("{})", b.show()),
        Bound::Unbounded => "∞)".to_string(),
    };
    Some(format!(
        "must be {} in {lo}, {hi}, got {}",
        T::WHAT,
        v.show()
    ))
}

/// The range check of every config key: `Ok(v)` when `v` is finite and inside `range`, else
/// [`EnvError::InvalidConfig`] naming `key` (the same path style `parse_config` gives:
/// `"idm.v0"`, `"scenario.cars[1].x"`).
///
/// ```ignore
/// check_range("dt", cfg.dt, 1e-4..=10.0)?;
/// check_range("n_objects", cfg.n_objects, 1..=MAX_OBJECTS)?;
/// ```
pub fn check_range<T: Checked>(
    key: impl AsRef<str>,
    v: T,
    range: impl RangeBounds<T>,
) -> Result<T, EnvError> {
    match out_of_range(v, &range) {
        None => Ok(v),
        Some(message) => Err(invalid(key.as_ref(), message)),
    }
}

/// The range `(0, max]`, for [`check_range`]: sizes, radii, durations that must be positive.
pub fn positive_up_to(max: f64) -> (Bound<f64>, Bound<f64>) {
    (Bound::Excluded(0.0), Bound::Included(max))
}

/// A `[low, high]` pair: both ends inside `range` and `low ≤ high`.
pub fn check_interval(
    key: impl AsRef<str>,
    [lo, hi]: [f64; 2],
    range: impl RangeBounds<f64> + Clone,
) -> Result<[f64; 2], EnvError> {
    let key = key.as_ref();
    check_range(format!("{key}[0]"), lo, range.clone())?;
    check_range(format!("{key}[1]"), hi, range)?;
    if lo > hi {
        return Err(invalid(
            key,
            format!("[low, high] with low ≤ high, got [{lo}, {hi}]"),
        ));
    }
    Ok([lo, hi])
}

/// The range check of a restored snapshot's field: [`EnvError::InvalidSnapshot`] naming the
/// field when `v` is not finite or outside `range`, so that edited bytes cannot bring in a
/// state the env could never reach.
pub(crate) fn check_restored<T: Checked>(
    field: impl AsRef<str>,
    v: T,
    range: impl RangeBounds<T>,
) -> Result<T, EnvError> {
    match out_of_range(v, &range) {
        None => Ok(v),
        Some(message) => Err(EnvError::InvalidSnapshot(format!(
            "`{}` {message}",
            field.as_ref()
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(r: Result<impl std::fmt::Debug, EnvError>) -> (String, String) {
        match r.unwrap_err() {
            EnvError::InvalidConfig { key, message } => (key, message),
            other => panic!("{other:?}"),
        }
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Two {
        #[serde(default)]
        a: u32,
        #[serde(default)]
        b: u32,
    }

    #[test]
    fn only_objects_and_null_are_configs() {
        assert!(parse_config::<Two>(&serde_json::json!(null)).is_ok());
        assert!(parse_config::<Two>(&serde_json::json!({"a": 7})).is_ok());
        // serde would read `[7]` by position as `a = 7`, past the unknown-key check.
        for bad in [
            serde_json::json!([7]),
            serde_json::json!([7, 8]),
            serde_json::json!("a"),
            serde_json::json!(3),
            serde_json::json!(true),
        ] {
            let (key, msg) = err(parse_config::<Two>(&bad));
            assert_eq!(key, "(root)", "{bad}");
            assert!(msg.contains("JSON object"), "{bad}: {msg}");
        }
    }

    #[test]
    fn range_checks_name_the_key_and_the_interval() {
        assert_eq!(check_range("dt", 0.2, 1e-4..=10.0), Ok(0.2));
        let (key, msg) = err(check_range("dt", 1e300, 1e-4..=10.0));
        assert_eq!(key, "dt");
        assert_eq!(msg, "must be a finite number in [0.0001, 10], got 1e300");
        let (_, msg) = err(check_range("a.b", f64::NAN, ..));
        assert!(msg.contains("NaN") && msg.contains("(-∞, ∞)"), "{msg}");
        assert!(check_range("x", f64::INFINITY, ..).is_err());
        assert!(check_range("x", -0.0, 0.0..).is_ok());
        let (key, msg) = err(check_range("lidar_bins", 1usize << 31, 3..=1024));
        assert_eq!(key, "lidar_bins");
        assert_eq!(msg, "must be an integer in [3, 1024], got 2147483648");
        assert!(check_range("f", 1.5f32, 0.0..2.0).is_ok());
        assert!(check_range("f", 2.0f32, 0.0..2.0).is_err());
        assert_eq!(err(check_interval("v0", [3.0, 1.0], 0.0..=9.0)).0, "v0");
        assert_eq!(err(check_interval("v0", [0.0, 1e9], 0.0..=9.0)).0, "v0[1]");
        assert!(matches!(
            check_restored("ego.vy", 1e300, -1e15..=1e15),
            Err(EnvError::InvalidSnapshot(m)) if m.contains("ego.vy")
        ));
    }
}
