//! `act-v0` step and cost throughput.
//!
//! `cargo bench -p hardline-envs --bench act`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use hardline_envs::{
    act, rollout_by_restore, Batch, Env, EnvOutput, Registry, RolloutOutcome, RolloutPlan, VecEnv,
};
use serde_json::json;

fn make(n_objects: usize, ttc_mode: &str) -> Box<dyn Env> {
    // Unbounded episodes with a goal out of reach keep the bench in mid-episode states.
    let cfg = json!({"n_objects": n_objects, "ttc_mode": ttc_mode, "max_steps": null});
    Registry::builtin().make(act::ID, &cfg).unwrap()
}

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

fn step_and_cost(c: &mut Criterion) {
    for mode in ["closed_form", "model_rollout"] {
        let mut group = c.benchmark_group(format!("act/{mode}"));
        group.throughput(Throughput::Elements(1));
        for n in [2, 10, 50] {
            let mut env = make(n, mode);
            let mut b = Bufs::new(env.as_ref());
            let mut t = 0u64;
            env.reset(Some(0), b.out()).unwrap();
            group.bench_function(BenchmarkId::new("step", n), |bench| {
                bench.iter(|| {
                    t += 1;
                    let a = if t % 7 < 3 { -1.0 } else { 1.5 };
                    let r = env.step(black_box(&[a]), b.out()).unwrap();
                    if r.done() {
                        env.reset(None, b.out()).unwrap();
                    }
                })
            });
            env.reset(Some(1), b.out()).unwrap();
            for _ in 0..5 {
                env.step(&[0.0], b.out()).unwrap();
            }
            let (mut costs, mut info) = (b.1.clone(), b.2.clone());
            group.bench_function(BenchmarkId::new("cost", n), |bench| {
                bench.iter(|| env.cost(black_box(&[0.5]), &mut costs, &mut info).unwrap())
            });
        }
        group.finish();
    }
}

fn vec_env(c: &mut Criterion) {
    let n = 64;
    let mut v = Registry::builtin()
        .make_vec(act::ID, &json!({}), n)
        .unwrap();
    let mut batch = Batch::new(v.spec(), n);
    v.reset(Some(0), &mut batch).unwrap();
    let actions: Vec<f32> = (0..n).map(|i| (i as f32 / n as f32) * 4.0 - 2.0).collect();
    let mut group = c.benchmark_group("act/vec_env");
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function("step_64", |bench| {
        bench.iter(|| v.step(black_box(&actions), &mut batch).unwrap())
    });
    group.finish();
}

/// The shield's question (issue 13): K = 64 candidate first actions, each followed by the
/// `brake` backup for H − 1 = 19 steps, from a mid-episode state; throughput counts env steps.
/// `by_restore` is the snapshot-based definition every env has, for the ratio.
fn rollout(c: &mut Criterion) {
    let (k, h) = (64, 20);
    let mut group = c.benchmark_group("act/rollout");
    group.throughput(Throughput::Elements((k * h) as u64));
    for n in [2, 10] {
        let mut env = make(n, "closed_form");
        let mut b = Bufs::new(env.as_ref());
        env.reset(Some(1), b.out()).unwrap();
        for _ in 0..5 {
            env.step(&[0.0], b.out()).unwrap();
        }
        let firsts: Vec<f32> = (0..k).map(|i| i as f32 / k as f32 * 4.0 - 2.0).collect();
        let plan = RolloutPlan {
            actions: &firsts,
            candidates: k,
            horizon: h,
            backup: Some(0),
            include_backup: false,
        };
        let mut out = RolloutOutcome::default();
        group.bench_function(BenchmarkId::new("k64_h20_brake", n), |bench| {
            bench.iter(|| env.rollout(black_box(&plan), &mut out).unwrap())
        });
        group.bench_function(BenchmarkId::new("k64_h20_brake_by_restore", n), |bench| {
            bench.iter(|| rollout_by_restore(env.as_mut(), black_box(&plan), &mut out).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, step_and_cost, vec_env, rollout);
criterion_main!(benches);
