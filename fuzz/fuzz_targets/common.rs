#![allow(dead_code)] // each target uses part of it
//! What the fuzz targets share: the registry, picking an env id from a byte, and the life of
//! an accepted instance with its properties (a refused step changes nothing; restoring a
//! snapshot gives the same snapshot; rendering answers). A violated property panics, which
//! libFuzzer reports as a crash with the input that caused it.

use std::sync::OnceLock;

use hardline_envs::{Env, EnvEntry, EnvOutput, Registry, Space};

pub fn registry() -> &'static Registry {
    static REGISTRY: OnceLock<Registry> = OnceLock::new();
    REGISTRY.get_or_init(Registry::builtin)
}

/// The env id that byte `pick` selects.
pub fn entry(pick: u8) -> &'static EnvEntry {
    let entries = registry().entries();
    &entries[pick as usize % entries.len()]
}

/// A deterministic valid action of `space` from `seed` (a small LCG: the fuzzer steers the
/// seed, not each float).
pub fn action(space: &Space, seed: &mut u64) -> Vec<f32> {
    let mut next = || {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 40) as f32 / (1u64 << 24) as f32
    };
    match space {
        Space::Discrete { n } => vec![((next() * *n as f32) as u32).min(n - 1) as f32],
        Space::Box(b) => b
            .low
            .iter()
            .zip(&b.high)
            .map(|(&lo, &hi)| {
                let (lo, hi) = (lo.max(-1e3), hi.min(1e3));
                if hi > lo {
                    lo + (hi - lo) * next()
                } else {
                    lo
                }
            })
            .collect(),
        other => vec![0.0; other.flat_dim()],
    }
}

/// Observation, cost and info rows for `env`.
pub struct Bufs {
    obs: Vec<f32>,
    costs: Vec<f32>,
    info: Vec<f32>,
}

impl Bufs {
    pub fn new(env: &dyn Env) -> Self {
        let s = env.spec();
        Self {
            obs: vec![0.0; s.obs_dim()],
            costs: vec![0.0; s.num_costs()],
            info: vec![0.0; s.num_info()],
        }
    }
    pub fn out(&mut self) -> EnvOutput<'_> {
        EnvOutput {
            obs: &mut self.obs,
            costs: &mut self.costs,
            info: &mut self.info,
        }
    }
}

/// Reset, a few cost queries and steps, snapshot/restore, render: every method of an accepted
/// instance must answer (a refusal is an answer) and keep its promises.
pub fn exercise(env: &mut dyn Env, mut seed: u64) {
    let mut b = Bufs::new(env);
    if env.reset(Some(seed), b.out()).is_err() {
        return;
    }
    let space = env.spec().action_space.clone();
    let (mut costs, mut info) = (b.costs.clone(), b.info.clone());
    for _ in 0..4 {
        let a = action(&space, &mut seed);
        let _ = env.cost(&a, &mut costs, &mut info);
        let before = env.snapshot();
        match env.step(&a, b.out()) {
            Ok(r) if r.done() => break,
            Ok(_) => {}
            Err(_) => {
                assert!(
                    env.snapshot() == before,
                    "a refused step changed the instance"
                );
                break;
            }
        }
    }
    let snap = env.snapshot();
    env.restore(&snap).expect("restore(snapshot()) refused");
    assert!(
        env.snapshot() == snap,
        "restore(snapshot()) changed the snapshot"
    );
    let _ = env.render(32, 32);
    let _ = env.render(1, 1);
}
