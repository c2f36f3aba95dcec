//! Config parsing and Make for every env id: an input picks an env id and either edits its
//! default config (structure-aware: key paths of the defaults set to values drawn from the
//! input) or replaces it with the rest of the input read as JSON text. What Make accepts must
//! live through `common::exercise`; a panic, a hang (`-timeout`) or unbounded memory
//! (`-rss_limit_mb`) is a finding.
#![no_main]

use libfuzzer_sys::fuzz_target;
use serde_json::{Map, Value};

#[path = "common.rs"]
mod common;

/// Every key path of `v` (objects only; arrays are values).
fn paths(v: &Value, prefix: &str, out: &mut Vec<String>) {
    if let Value::Object(m) = v {
        for (k, child) in m {
            let p = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            out.push(p.clone());
            paths(child, &p, out);
        }
    }
}

fn set(v: &mut Value, path: &str, new: Value) {
    let mut at = v;
    let keys: Vec<&str> = path.split('.').collect();
    for k in &keys[..keys.len() - 1] {
        match at.get_mut(*k) {
            Some(next) => at = next,
            None => return,
        }
    }
    if let Value::Object(m) = at {
        m.insert(keys[keys.len() - 1].to_string(), new);
    }
}

/// A value drawn from the next bytes of `data`: integers and floats at their extremes, short
/// strings, arrays and objects, booleans, null.
fn value(data: &mut &[u8]) -> Value {
    let take = |data: &mut &[u8], n: usize| -> [u8; 8] {
        let mut b = [0u8; 8];
        let n = n.min(data.len());
        b[..n].copy_from_slice(&data[..n]);
        *data = &data[n..];
        b
    };
    let kind = take(data, 1)[0];
    match kind % 9 {
        0 => Value::Null,
        1 => Value::Bool(kind & 0x10 != 0),
        2 => Value::from(i64::from_le_bytes(take(data, 8))),
        3 => Value::from(u64::from_le_bytes(take(data, 8))),
        4 => serde_json::Number::from_f64(f64::from_le_bytes(take(data, 8)))
            .map_or(Value::Null, Value::Number),
        5 => Value::from(take(data, 1)[0] as i64 - 128),
        6 => {
            let n = take(data, 1)[0] as usize % 8;
            Value::String(String::from_utf8_lossy(&take(data, n)[..n]).into_owned())
        }
        7 => {
            let n = take(data, 1)[0] as usize % 4;
            Value::Array((0..n).map(|_| value(data)).collect())
        }
        _ => Value::Object(Map::new()),
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, mut rest)) = data.split_first() else {
        return;
    };
    let entry = common::entry(pick);
    let config = if pick & 0x80 != 0 {
        // The rest as JSON text, whatever it holds.
        let Ok(text) = std::str::from_utf8(rest) else {
            return;
        };
        let Ok(v) = serde_json::from_str::<Value>(text) else {
            return;
        };
        v
    } else {
        let mut cfg = entry.default_config();
        let mut keys = vec![];
        paths(&cfg, "", &mut keys);
        while rest.len() >= 2 && !keys.is_empty() {
            let key = keys[rest[0] as usize % keys.len()].clone();
            rest = &rest[1..];
            let v = value(&mut rest);
            set(&mut cfg, &key, v);
        }
        cfg
    };
    if std::env::var_os("HARDLINE_FUZZ_EXPLAIN").is_some() {
        eprintln!("{} {config}", entry.id);
    }
    if let Ok(mut env) = entry.make(&config) {
        common::exercise(env.as_mut(), pick as u64);
    }
});
