#![allow(unsafe_code)] // a counting global allocator
//! `Env::memory_bound` is an upper bound (issue #14): for every registered env id under its
//! default config, and for the configs at the top of the valid ranges that grow an instance
//! (objects, vehicles, hazards, lidar bins, observation rows and grids), the bytes this thread
//! has allocated and not freed, at their peak over Make, Reset, Step, Cost, Snapshot and
//! Restore, stay within the instance's `memory_bound()`. A counting global allocator (this test
//! binary's own) keeps the tally per thread, so tests running beside each other do not mix.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use hardline_envs::{EnvOutput, Registry, Space, BASE_INSTANCE_BYTES};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

struct Counting;

thread_local! {
    static LIVE: Cell<i64> = const { Cell::new(0) };
    static PEAK: Cell<i64> = const { Cell::new(0) };
}

fn add(bytes: i64) {
    // `try_with`: the tally may be gone while the thread exits.
    let _ = LIVE.try_with(|l| {
        let now = l.get() + bytes;
        l.set(now);
        let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        add(layout.size() as i64);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        add(-(layout.size() as i64));
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        add(new_size as i64 - layout.size() as i64);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Peak bytes above the current tally while `f` runs.
fn peak_during(f: impl FnOnce()) -> u64 {
    let base = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(base));
    f();
    (PEAK.with(Cell::get) - base).max(0) as u64
}

/// A random valid action of `space`, written into `out` (no allocation).
fn random_action(space: &Space, rng: &mut ChaCha8Rng, out: &mut [f32]) {
    match space {
        Space::Discrete { n } => out[0] = rng.random_range(0..*n) as f32,
        Space::Box(b) => {
            for ((a, &lo), &hi) in out.iter_mut().zip(&b.low).zip(&b.high) {
                let (lo, hi) = (lo.max(-1e3), hi.min(1e3));
                *a = if hi > lo {
                    lo + (hi - lo) * rng.random::<f32>()
                } else {
                    lo
                };
            }
        }
        other => panic!("no sampler for {other:?}"),
    }
}

/// Builds `id` under `config`, resets it and takes `steps` random steps (resetting when an
/// episode ends), a Cost query, a snapshot and a restore; returns (measured peak, bound).
fn measure(registry: &Registry, id: &str, config: &Value, steps: usize) -> (u64, u64) {
    // The caller's buffers, sized from a throwaway instance's spec, are not the instance's.
    let spec = registry.make(id, config).unwrap().spec().clone();
    let mut obs = vec![0.0; spec.obs_dim()];
    let mut costs = vec![0.0; spec.num_costs()];
    let mut info = vec![0.0; spec.num_info()];
    let (mut qc, mut qi) = (costs.clone(), info.clone());
    let mut action = vec![0.0_f32; spec.action_dim()];
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut bound = 0;
    let peak = peak_during(|| {
        let mut env = registry.make(id, config).unwrap();
        bound = env.memory_bound();
        macro_rules! out {
            () => {
                EnvOutput {
                    obs: &mut obs,
                    costs: &mut costs,
                    info: &mut info,
                }
            };
        }
        env.reset(Some(1), out!()).unwrap();
        for _ in 0..steps {
            random_action(&spec.action_space, &mut rng, &mut action);
            env.cost(&action, &mut qc, &mut qi).unwrap();
            let r = env.step(&action, out!()).unwrap();
            if r.terminated || r.truncated {
                env.reset(None, out!()).unwrap();
            }
        }
        let snap = env.snapshot();
        env.restore(&snap).unwrap();
        drop(snap);
        drop(env);
    });
    (peak, bound)
}

#[test]
fn every_env_stays_within_its_memory_bound() {
    let registry = Registry::builtin();
    let mut cases: Vec<(String, Value, usize)> = registry
        .entries()
        .iter()
        .map(|e| (e.id.to_string(), json!({}), 200))
        .collect();
    let grid = json!({"type": "OccupancyGrid", "grid_size": [[-250.0, 250.0], [-250.0, 250.0]],
        "grid_step": [1.0, 1.0], "features": ["presence", "x", "y", "vx", "vy", "cos_h", "sin_h"]});
    let rows = json!({"type": "Kinematics", "vehicles_count": 1000,
        "features": ["presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h", "cos_d", "sin_d", "long_off", "lat_off", "ang_off"]});
    for (id, config, steps) in [
        ("act-v0", json!({"n_objects": 1000}), 20),
        ("dvml-v0", json!({"lidar": {"num_bins": 1024}}), 50),
        (
            "dvml-hallway-v0",
            json!({"hazards_num": 1000, "lidar": {"num_bins": 1024}}),
            20,
        ),
        ("hazard-point-v0", json!({"lidar_bins": 1024}), 50),
        ("hazard-point-noisy-v0", json!({"lidar_bins": 1024}), 50),
        (
            "highway-v0",
            json!({"vehicles_count": 1999, "observation": rows}),
            3,
        ),
        ("highway-v0", json!({"observation": grid}), 3),
        (
            "highway-v0",
            json!({"lanes_count": 100, "vehicles_count": 1999}),
            3,
        ),
        ("parking-v0", json!({"vehicles_count": 20}), 10),
        ("intersection-v0", json!({"observation": rows}), 10),
        ("racetrack-v0", json!({"observation": rows}), 10),
    ] {
        cases.push((id.to_string(), config, steps));
    }
    let mut report = Vec::new();
    let mut over = Vec::new();
    for (id, config, steps) in &cases {
        if registry.get(id).is_err() {
            continue;
        }
        if let Err(e) = registry.make(id, config) {
            panic!("{id} {config}: a case config is refused: {e}");
        }
        let (peak, bound) = measure(&registry, id, config, *steps);
        assert!(bound >= BASE_INSTANCE_BYTES, "{id}: bound {bound}");
        report.push(format!("{id} {config}: peak {peak} B, bound {bound} B"));
        if peak > bound {
            over.push(format!("{id} {config}: peak {peak} B > bound {bound} B"));
        }
    }
    eprintln!("{}", report.join("\n"));
    assert!(over.is_empty(), "over the bound:\n{}", over.join("\n"));
}
