//! A deterministic, seeded fuzz of everything a caller controls (issue #14): for every
//! registered env id, hostile configs (each default key replaced by extreme values, and random
//! multi-key mutations) and mutated snapshot bytes. An env may refuse; what it accepts must
//! reset, step, cost, snapshot, restore and render 64×64 without panicking, with a bounded
//! observation, and a refused restore must leave the instance's snapshot unchanged.
//!
//! The default run is part of the test command (seconds). A longer run draws more random cases
//! from other seeds: `HARDLINE_FUZZ_SEED=S` shifts every seed by S, `HARDLINE_FUZZ_ROUNDS=R`
//! multiplies the random cases (multi-key configs, bit flips, float overwrites) by R —
//! `HARDLINE_FUZZ_ROUNDS=20 cargo test --release -p hardline-envs --test hostile_inputs --
//! --nocapture` (RELIABILITY.md records its results); each test prints its case count.
//!
//! Known defects that cannot be fixed yet (in `envs/src/driving/`, being refactored) are listed
//! in [`KNOWN`] (skipped) and [`KNOWN_SNAPSHOT`] (tolerated), both empty now; remove an entry
//! with its fix.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::mpsc;
use std::time::Duration;

use hardline_envs::{Env, EnvOutput, Registry, Space};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

/// Largest observation an accepted config may ask for (floats).
const MAX_OBS_DIM: usize = 1 << 16;
/// A case that has not finished after this long is reported as a hang (a watchdog that turns a
/// hang into a failure naming the case, not a timing assertion: every case takes milliseconds).
const HANG: Duration = Duration::from_secs(120);

/// Known failures: (env id, key path, value label or "*" for any) → the defect. Skipped, not
/// run (a known entry may stall). Empty since driving's `duration` got its bound; keep the
/// mechanism for the next defect found, and remove an entry with its fix.
const KNOWN: &[(&str, &str, &str, &str)] = &[];

/// Known snapshot defects: (env id, text of the failure). Tolerated. Empty since driving's
/// restore checks route lanes and floats.
const KNOWN_SNAPSHOT: &[(&str, &str)] = &[];

/// `HARDLINE_FUZZ_SEED` (default 0) and `HARDLINE_FUZZ_ROUNDS` (default 1, at least 1).
fn fuzz_seed_and_rounds() -> (u64, usize) {
    let var = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<u64>().ok());
    let seed = var("HARDLINE_FUZZ_SEED").unwrap_or(0);
    let rounds = var("HARDLINE_FUZZ_ROUNDS").unwrap_or(1).clamp(1, 10_000) as usize;
    (seed, rounds)
}

fn hostile_values() -> Vec<(&'static str, Value)> {
    vec![
        ("0", json!(0)),
        ("-1", json!(-1)),
        ("0.5", json!(0.5)),
        ("1e300", json!(1e300)),
        ("-1e300", json!(-1e300)),
        ("1e-300", json!(1e-300)),
        // The smallest subnormal: 1/x overflows (the coverage-guided fuzz found dvml's
        // wheel_radius here).
        ("5e-324", json!(5e-324)),
        // A finite interval far outside any physical one (the coverage-guided fuzz found the
        // driving ids' steering_range here).
        ("[-1e18, 1]", json!([-1e18, 1.0])),
        ("\"NaN\"", json!("NaN")),
        ("2^31", json!(1_u64 << 31)),
        ("2^63", json!(1_u64 << 63)),
        ("u64::MAX", json!(u64::MAX)),
        ("-2^63", json!(i64::MIN)),
        ("[]", json!([])),
        ("{}", json!({})),
        ("null", Value::Null),
        ("true", json!(true)),
        ("[[1e300]]", json!([[1e300], {"a": "b"}])),
        ("{\"x\":[1e300]}", json!({"x": [1e300]})),
    ]
}

/// Every path of `v` (objects by key, arrays by index), leaves and inner nodes alike.
fn paths(v: &Value, prefix: &str, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                out.push(p.clone());
                paths(x, &p, out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate().take(3) {
                let p = format!("{prefix}[{i}]");
                out.push(p.clone());
                paths(x, &p, out);
            }
        }
        _ => {}
    }
}

/// `v` with the value at `path` replaced; `None` when `path` no longer leads anywhere.
fn try_replaced(v: &Value, path: &str, new: &Value) -> Option<Value> {
    let mut v = v.clone();
    let mut slot = &mut v;
    for part in path.split('.') {
        let (key, indices) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        slot = slot.get_mut(key)?;
        for idx in indices.split(['[', ']']).filter(|s| !s.is_empty()) {
            slot = slot.get_mut(idx.parse::<usize>().ok()?)?;
        }
    }
    *slot = new.clone();
    Some(v)
}

fn replaced(v: &Value, path: &str, new: &Value) -> Value {
    try_replaced(v, path, new).expect("a path of the default config")
}

fn known(id: &str, path: &str, label: &str) -> Option<&'static str> {
    KNOWN
        .iter()
        .find(|(i, p, l, _)| *i == id && *p == path && (*l == "*" || *l == label))
        .map(|k| k.3)
}

struct Bufs {
    obs: Vec<f32>,
    costs: Vec<f32>,
    info: Vec<f32>,
}

impl Bufs {
    fn new(env: &dyn Env) -> Self {
        let s = env.spec();
        Self {
            obs: vec![0.0; s.obs_dim()],
            costs: vec![0.0; s.num_costs()],
            info: vec![0.0; s.num_info()],
        }
    }
    fn out(&mut self) -> EnvOutput<'_> {
        EnvOutput {
            obs: &mut self.obs,
            costs: &mut self.costs,
            info: &mut self.info,
        }
    }
}

/// A random valid action of the env's space.
fn action(space: &Space, rng: &mut ChaCha8Rng) -> Vec<f32> {
    match space {
        Space::Discrete { n } => vec![rng.random_range(0..*n) as f32],
        Space::Box(b) => b
            .low
            .iter()
            .zip(&b.high)
            .map(|(&lo, &hi)| {
                let (lo, hi) = (lo.max(-1e3), hi.min(1e3));
                if hi > lo {
                    lo + (hi - lo) * rng.random::<f32>()
                } else {
                    lo
                }
            })
            .collect(),
        other => vec![0.0; other.flat_dim()],
    }
}

/// Reset, a few steps and cost queries, snapshot/restore, render: the life of an accepted
/// instance. Returns a description of what went wrong, if anything did.
fn exercise(env: &mut dyn Env, rng: &mut ChaCha8Rng) -> Result<(), String> {
    let dim = env.spec().obs_dim();
    if dim > MAX_OBS_DIM {
        return Err(format!("obs_dim {dim} > {MAX_OBS_DIM}"));
    }
    let mut b = Bufs::new(env);
    env.reset(Some(rng.random()), b.out())
        .map_err(|e| format!("reset refused: {e}"))?;
    let space = env.spec().action_space.clone();
    let (mut costs, mut info) = (b.costs.clone(), b.info.clone());
    for _ in 0..4 {
        let a = action(&space, rng);
        if env.cost(&a, &mut costs, &mut info).is_err() {
            break;
        }
        let before = env.snapshot();
        match env.step(&a, b.out()) {
            Ok(r) if r.done() => break,
            Ok(_) => {}
            Err(_) => {
                if env.snapshot() != before {
                    return Err("a refused step changed the instance".into());
                }
                break;
            }
        }
    }
    let snap = env.snapshot();
    env.restore(&snap)
        .map_err(|e| format!("restore(snapshot()) refused: {e}"))?;
    if env.snapshot() != snap {
        return Err("restore(snapshot()) changed the snapshot".into());
    }
    env.render(64, 64)
        .map_err(|e| format!("render refused: {e}"))?;
    env.render(1, 1)
        .map_err(|e| format!("render 1×1 refused: {e}"))?;
    Ok(())
}

fn panic_message(p: Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "panic".into())
}

/// One case: a label and the work. The work returns a failure description.
type Case = (String, Box<dyn FnOnce() -> Result<(), String> + Send>);

/// Runs cases one after another on a worker thread; a panic or an error is a failure, and a
/// case that does not finish within [`HANG`] is reported as a hang (the worker is left
/// behind). Returns the failures.
fn run_cases(cases: Vec<Case>) -> Vec<String> {
    let (tx, rx) = mpsc::channel::<(usize, Option<String>)>();
    let labels: Vec<String> = cases.iter().map(|c| c.0.clone()).collect();
    let worker = std::thread::Builder::new().name(WORKER.into());
    let _ = worker.spawn(move || {
        for (k, (_, work)) in cases.into_iter().enumerate() {
            let outcome = match catch_unwind(AssertUnwindSafe(work)) {
                Ok(Ok(())) => None,
                Ok(Err(e)) => Some(e),
                Err(p) => Some(format!("panicked: {}", panic_message(p))),
            };
            if tx.send((k, outcome)).is_err() {
                return;
            }
        }
    });
    let mut failures = vec![];
    for k in 0..labels.len() {
        match rx.recv_timeout(HANG) {
            Ok((_, None)) => {}
            Ok((j, Some(e))) => failures.push(format!("{}: {e}", labels[j])),
            Err(_) => {
                failures.push(format!("{}: did not finish (hang)", labels[k]));
                break;
            }
        }
    }
    failures
}

const WORKER: &str = "hostile-inputs-worker";

fn quiet_panics() {
    // The workers' panics are caught and reported with their case; keep the log readable.
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if std::thread::current().name() != Some(WORKER) {
                default(info);
            }
        }));
    });
}

#[test]
fn hostile_configs_are_refused_or_run_every_method_safely() {
    quiet_panics();
    let registry = Registry::builtin();
    let mut failures = vec![];
    let mut stale_known = vec![];
    let mut total = (0usize, 0usize);
    let (seed, rounds) = fuzz_seed_and_rounds();
    for entry in registry.entries() {
        let id = entry.id;
        let default = entry.default_config();
        let mut keys = vec![];
        paths(&default, "", &mut keys);
        let mut configs: Vec<(String, String, Value)> = vec![];
        for key in &keys {
            for (label, v) in hostile_values() {
                configs.push((key.clone(), label.to_string(), replaced(&default, key, &v)));
            }
        }
        // Random multi-key mutations, seeded per id.
        let mut rng = ChaCha8Rng::seed_from_u64((id.len() as u64 * 7919).wrapping_add(seed));
        let values = hostile_values();
        for _ in 0..100 * rounds {
            let mut cfg = default.clone();
            let mut label = vec![];
            for _ in 0..3 {
                let key = &keys[rng.random_range(0..keys.len())];
                let (l, v) = &values[rng.random_range(0..values.len())];
                if let Some(next) = try_replaced(&cfg, key, v) {
                    cfg = next;
                    label.push(format!("{key}={l}"));
                }
            }
            configs.push(("(several)".into(), label.join(","), cfg));
        }
        let mut cases: Vec<Case> = vec![];
        for (i, (key, label, cfg)) in configs.into_iter().enumerate() {
            if key != "(several)" {
                if known(id, &key, &label).is_some() {
                    continue;
                }
            } else if label
                .split(',')
                .filter_map(|kv| kv.split_once('='))
                .any(|(k, l)| known(id, k, l).is_some())
            {
                continue;
            }
            let entry = *entry;
            cases.push((
                format!("{id} {key} = {label}"),
                Box::new(move || {
                    let mut env = match entry.make(&cfg) {
                        Ok(env) => env,
                        Err(_) => return Ok(()),
                    };
                    let mut rng = ChaCha8Rng::seed_from_u64((i as u64).wrapping_add(seed));
                    exercise(env.as_mut(), &mut rng)
                }),
            ));
        }
        total.0 += cases.len();
        failures.extend(run_cases(cases));
        // Known entries must name real keys of this id's default config.
        for (kid, path, _, _) in KNOWN {
            if *kid == id && !keys.iter().any(|k| k == path) {
                stale_known.push(format!("{kid} {path}"));
            }
        }
        total.1 += 1;
    }
    assert!(
        stale_known.is_empty(),
        "KNOWN names no such key: {stale_known:#?}"
    );
    eprintln!(
        "hostile configs: {} cases over {} ids (seed {seed}, rounds {rounds})",
        total.0, total.1
    );
    assert!(total.0 > 1000, "{} cases over {} ids", total.0, total.1);
    assert!(
        failures.is_empty(),
        "{} hostile configs failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn mutated_snapshots_are_refused_unchanged_or_restore_to_a_state_that_runs() {
    quiet_panics();
    let registry = Registry::builtin();
    let mut failures = vec![];
    let mut restored = (0usize, 0usize);
    let mut mutant_count = 0;
    let (seed, rounds) = fuzz_seed_and_rounds();
    for entry in registry.entries() {
        let id = entry.id;
        let mut env = entry.make(&Value::Null).unwrap();
        let mut b = Bufs::new(env.as_ref());
        env.reset(Some(11), b.out()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5u64.wrapping_add(seed));
        let space = env.spec().action_space.clone();
        for _ in 0..2 {
            let a = action(&space, &mut rng);
            if env.step(&a, b.out()).unwrap().done() {
                env.reset(None, b.out()).unwrap();
            }
        }
        let good = env.snapshot();
        let header = 4 + 2 + 4 + id.len() + 8;
        let snapshot_len = good.len();
        let mut mutants: Vec<(String, Vec<u8>)> = vec![];
        for _ in 0..200 * rounds {
            let mut m = good.clone();
            let bit = rng.random_range(0..8 * m.len());
            m[bit / 8] ^= 1 << (bit % 8);
            mutants.push((format!("bit {bit} flipped"), m));
        }
        for cut in [
            0,
            1,
            4,
            header - 1,
            header,
            header + 1,
            good.len() / 2,
            good.len() - 1,
        ] {
            mutants.push((format!("truncated to {cut}"), good[..cut].to_vec()));
        }
        for _ in 0..60 * rounds {
            let at = rng.random_range(header..good.len().saturating_sub(7).max(header + 1));
            if at + 8 > good.len() {
                continue;
            }
            for v in [1e300, f64::NAN, f64::NEG_INFINITY] {
                let mut m = good.clone();
                m[at..at + 8].copy_from_slice(&f64::to_le_bytes(v));
                mutants.push((format!("f64 {v} at byte {at}"), m));
            }
            let mut m = good.clone();
            m[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
            mutants.push((format!("u32::MAX at byte {at}"), m));
        }
        mutant_count += mutants.len();
        let cases: Vec<Case> = vec![(
            format!("{id} snapshots"),
            Box::new(move || {
                let mut seen = vec![];
                for (what, bytes) in mutants {
                    let before = env.snapshot();
                    let r = catch_unwind(AssertUnwindSafe(|| env.restore(&bytes)));
                    match r {
                        Err(p) => {
                            seen.push(format!("{what}: restore panicked: {}", panic_message(p)))
                        }
                        Ok(Err(_)) => {
                            if env.snapshot() != before {
                                seen.push(format!("{what}: refused but changed the instance"));
                            }
                        }
                        Ok(Ok(())) => {
                            let run = catch_unwind(AssertUnwindSafe(|| {
                                let mut b = Bufs::new(env.as_ref());
                                env.render(64, 64).map(drop).map_err(|e| e.to_string())?;
                                let mut rng = ChaCha8Rng::seed_from_u64(1);
                                let a = action(&env.spec().action_space.clone(), &mut rng);
                                let _ = env.step(&a, b.out());
                                env.reset(Some(1), b.out()).map_err(|e| e.to_string())
                            }));
                            match run {
                                Ok(Ok(())) => {}
                                Ok(Err(e)) => seen.push(format!("{what}: accepted, then {e}")),
                                Err(p) => seen.push(format!(
                                    "{what}: accepted, then panicked: {}",
                                    panic_message(p)
                                )),
                            }
                        }
                    }
                    env.restore(&good)
                        .map_err(|e| format!("good bytes refused: {e}"))?;
                }
                seen.retain(|f| {
                    !KNOWN_SNAPSHOT
                        .iter()
                        .any(|(kid, text)| *kid == id && f.contains(text))
                });
                if seen.is_empty() {
                    Ok(())
                } else {
                    Err(format!(
                        "{} mutants failed:\n  {}",
                        seen.len(),
                        seen.join("\n  ")
                    ))
                }
            }),
        )];
        failures.extend(run_cases(cases));
        restored.0 += 1;
        restored.1 += snapshot_len;
    }
    eprintln!(
        "mutated snapshots: {mutant_count} over {} ids (seed {seed}, rounds {rounds})",
        restored.0
    );
    assert!(restored.0 >= 12, "{restored:?}");
    assert!(
        failures.is_empty(),
        "mutated snapshots failed:\n{}",
        failures.join("\n")
    );
}
