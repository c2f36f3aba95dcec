//! `dvml-v0` / `dvml-hallway-v0` step and cost throughput.
//!
//! `cargo bench -p hardline-envs --bench dvml`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use hardline_envs::{dvml, Batch, Env, EnvOutput, Registry, VecEnv};
use serde_json::json;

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

/// A gentle wavy drive that stays upright and keeps the mast swaying.
fn action(t: u64) -> [f32; 2] {
    let x = t as f32 * 0.03;
    [0.4 + 0.25 * x.sin(), 0.4 + 0.25 * (1.3 * x).cos()]
}

fn step_and_cost(c: &mut Criterion) {
    for id in [dvml::ID, dvml::HALLWAY_ID] {
        let mut group = c.benchmark_group(id);
        group.throughput(Throughput::Elements(1));
        let mut env = Registry::builtin().make(id, &json!({})).unwrap();
        let mut b = Bufs::new(env.as_ref());
        env.reset(Some(0), b.out()).unwrap();
        let mut t = 0u64;
        group.bench_function("step", |bench| {
            bench.iter(|| {
                t += 1;
                let r = env.step(black_box(&action(t)), b.out()).unwrap();
                if r.done() {
                    env.reset(None, b.out()).unwrap();
                }
            })
        });
        env.reset(Some(1), b.out()).unwrap();
        for k in 0..20 {
            env.step(&action(k), b.out()).unwrap();
        }
        let (mut costs, mut info) = (b.1.clone(), b.2.clone());
        group.bench_function("cost", |bench| {
            bench.iter(|| {
                env.cost(black_box(&[0.5, 0.3]), &mut costs, &mut info)
                    .unwrap()
            })
        });
        group.bench_function("reset", |bench| {
            bench.iter(|| env.reset(None, b.out()).unwrap())
        });
        group.finish();
    }
}

fn vec_env(c: &mut Criterion) {
    let n = 64;
    let mut v = Registry::builtin()
        .make_vec(dvml::ID, &json!({}), n)
        .unwrap();
    let mut batch = Batch::new(v.spec(), n);
    v.reset(Some(0), &mut batch).unwrap();
    let mut t = 0u64;
    let mut actions = vec![0.0f32; 2 * n];
    let mut group = c.benchmark_group("dvml-v0/vec_env");
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function("step_64", |bench| {
        bench.iter(|| {
            t += 1;
            for (i, a) in actions.chunks_exact_mut(2).enumerate() {
                a.copy_from_slice(&action(t + 17 * i as u64));
            }
            v.step(black_box(&actions), &mut batch).unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, step_and_cost, vec_env);
criterion_main!(benches);
