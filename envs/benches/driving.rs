//! Driving env step throughput (highway-env drop-ins), single core, in process.
//!
//! `cargo bench -p hardline-envs --bench driving -- --warm-up-time 1 --measurement-time 3`
//!
//! Each bench steps one instance with a fixed cyclic policy and resets it when an episode
//! ends, so the figure includes resets at their natural rate, like highway-env's "incl. resets"
//! column; `cost` is measured from a mid-episode state.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use hardline_envs::{Env, EnvOutput, Registry};
use serde_json::{json, Value};

struct Bufs(Vec<f32>, Vec<f32>, Vec<f32>);

impl Bufs {
    fn new(env: &dyn Env) -> Self {
        let s = env.spec();
        Self(
            vec![0.0; s.obs_dim()],
            vec![0.0; s.num_costs()],
            vec![0.0; s.num_info()],
        )
    }
    fn out(&mut self) -> EnvOutput<'_> {
        EnvOutput {
            obs: &mut self.0,
            costs: &mut self.1,
            info: &mut self.2,
        }
    }
}

/// A cyclic policy over the action space: discrete indices or a wavy continuous action.
fn policy(env: &dyn Env, t: u64) -> Vec<f32> {
    match &env.spec().action_space {
        hardline_envs::Space::Discrete { n } => vec![(t % *n as u64) as f32],
        space => (0..space.flat_dim())
            .map(|i| ((t as f32) * 0.37 + i as f32).sin() * 0.3)
            .collect(),
    }
}

fn cases() -> Vec<(&'static str, &'static str, Value)> {
    vec![
        ("highway-v0", "default", json!({})),
        ("highway-fast-v0", "default", json!({})),
        ("racetrack-v0", "default", json!({})),
        ("intersection-v0", "default", json!({})),
        ("parking-v0", "default", json!({})),
    ]
}

fn step(c: &mut Criterion) {
    let reg = Registry::builtin();
    let mut group = c.benchmark_group("driving/step");
    group.throughput(Throughput::Elements(1));
    for (id, name, cfg) in cases() {
        let mut env = reg.make(id, &cfg).unwrap();
        let mut b = Bufs::new(env.as_ref());
        env.reset(Some(0), b.out()).unwrap();
        let mut t = 0u64;
        group.bench_function(BenchmarkId::new(id, name), |bench| {
            bench.iter(|| {
                t += 1;
                let a = policy(env.as_ref(), t);
                let r = env.step(black_box(&a), b.out()).unwrap();
                if r.done() {
                    env.reset(None, b.out()).unwrap();
                }
            })
        });
    }
    group.finish();
}

fn cost_and_reset(c: &mut Criterion) {
    let reg = Registry::builtin();
    let mut group = c.benchmark_group("driving/cost");
    for (id, name, cfg) in cases() {
        let mut env = reg.make(id, &cfg).unwrap();
        let mut b = Bufs::new(env.as_ref());
        env.reset(Some(1), b.out()).unwrap();
        let a = policy(env.as_ref(), 1);
        let (mut costs, mut info) = (b.1.clone(), b.2.clone());
        group.bench_function(BenchmarkId::new(id, name), |bench| {
            bench.iter(|| env.cost(black_box(&a), &mut costs, &mut info).unwrap())
        });
    }
    group.finish();
    let mut group = c.benchmark_group("driving/reset");
    for (id, name, cfg) in cases() {
        let mut env = reg.make(id, &cfg).unwrap();
        let mut b = Bufs::new(env.as_ref());
        group.bench_function(BenchmarkId::new(id, name), |bench| {
            bench.iter(|| env.reset(None, b.out()).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, step, cost_and_reset);
criterion_main!(benches);
