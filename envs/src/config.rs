use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::EnvError;

/// Parses an env config from JSON, filling absent keys with their defaults.
///
/// `null` is the empty config. Config structs use `#[serde(deny_unknown_fields)]`, so an unknown
/// key is refused with serde's "expected one of …" list, and the error names the path of the
/// offending key or value.
pub fn parse_config<T: DeserializeOwned>(value: &Value) -> Result<T, EnvError> {
    let empty = Value::Object(Default::default());
    let value = if value.is_null() { &empty } else { value };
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
