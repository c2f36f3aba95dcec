//! Times the on-policy networks' hot paths, candle against the flat `f32` path of
//! `hardline_algos::fastnet`, in one process (see BENCHMARKS.md §"Networks"):
//!
//! ```text
//! cargo run --release -p hardline-algos --example netbench                # all, interleaved
//! target/release/examples/netbench step-flat 200                          # one path, N times
//! ```
//!
//! Paths: `step-{candle,flat}` — one PPO minibatch step (critics + actor, each clipped and
//! stepped by Adam) of 64×64 tanh networks on minibatch 64; `fwd16-{candle,flat}` — the
//! collector's actor forward and sampling on 16 rows; `fwd4000-{candle,flat}` — the actor
//! forward on 4,000 rows (the KL check after each pass). The networks are act-v0's (obs, action
//! and cost channels from its spec). Under callgrind, run a path at two iteration counts and
//! divide the difference of the instruction counts by the difference of the counts.

use std::time::Instant;

use hardline_algos::algo::{actor_step, candle_step, PpoParams};
use hardline_algos::fastnet::Policy;
use hardline_algos::nets::{matrix, ActorCritic};
use hardline_algos::on_policy::{adam, critic_step, CriticFit, Networks, UpdateData};
use hardline_algos::rollout::Rollout;
use hardline_algos::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A synthetic epoch of `b` rows for `ac` (what PPO's update sees).
fn epoch(ac: &ActorCritic, obs_dim: usize, b: usize) -> Result<UpdateData> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let nc = ac.cost_values.len();
    let obs: Vec<f32> = (0..b * obs_dim)
        .map(|_| rng.random::<f32>() * 2.0 - 1.0)
        .collect();
    let mut actions = vec![];
    let (logp, dist) = ac
        .actor
        .sample(&matrix(&obs, obs_dim)?, false, &mut rng, &mut actions)?;
    let act_dim = actions.len() / b;
    let r = Rollout {
        n: b,
        t: 1,
        obs_dim,
        act_dim,
        num_costs: nc,
        obs,
        actions,
        logp,
        dist_width: dist.len() / b,
        dist,
        rewards: vec![0.0; b],
        costs: vec![0.0; b * nc],
        values: vec![0.0; b],
        cost_values: vec![0.0; b * nc],
        terminated: vec![false; b],
        truncated: vec![false; b],
        final_values: vec![0.0; b],
        final_cost_values: vec![0.0; b * nc],
        snapshots: vec![],
        last_values: vec![0.0; b],
        last_cost_values: vec![0.0; b * nc],
    };
    let adv: Vec<f32> = (0..b).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect();
    let ret: Vec<f32> = (0..b).map(|_| rng.random::<f32>()).collect();
    let cost_ret: Vec<Vec<f32>> = vec![ret.clone(); nc];
    UpdateData::new(ac, &r, &adv, &ret, &cost_ret)
}

struct Bench {
    nets: Networks,
    candle_opts: (candle_nn::AdamW, candle_nn::AdamW),
    policy: Policy,
    data: UpdateData,
    params: PpoParams,
    obs16: Vec<f32>,
    obs4000: Vec<f32>,
    obs_dim: usize,
    rng: ChaCha8Rng,
    actions: Vec<f32>,
    order: Vec<u32>,
    at: usize,
}

impl Bench {
    fn new() -> Result<Self> {
        let env = hardline_envs::Registry::builtin().make("act-v0", &serde_json::Value::Null)?;
        let spec = env.spec().clone();
        let cfg = hardline_algos::config::OnPolicyConfig::default();
        let nets = Networks::new(&cfg, &spec, 0)?;
        let o = spec.obs_dim();
        let data = epoch(&nets.ac, o, 4000)?;
        let candle_opts = (
            adam(nets.ac.actor.vars(), cfg.actor_lr)?,
            adam(nets.ac.critic_vars(), cfg.critic_lr)?,
        );
        let policy = Policy::of(&nets.ac)?;
        let mut order: Vec<u32> = (0..4000).collect();
        rand::seq::SliceRandom::shuffle(&mut order[..], &mut ChaCha8Rng::seed_from_u64(2));
        eprintln!(
            "act-v0: obs {o}, action {:?}, {} cost critics, hidden {:?}",
            spec.action_space,
            nets.ac.cost_values.len(),
            cfg.hidden
        );
        Ok(Self {
            params: PpoParams {
                clip: 0.2,
                target_kl: 0.02,
                entropy_coef: 0.0,
                critics: CriticFit::of(&cfg),
            },
            obs16: data.host.obs[..16 * o].to_vec(),
            obs4000: data.host.obs.clone(),
            obs_dim: o,
            nets,
            candle_opts,
            policy,
            data,
            rng: ChaCha8Rng::seed_from_u64(3),
            actions: vec![],
            order,
            at: 0,
        })
    }

    fn chunk(&mut self) -> Vec<u32> {
        let c = self.order[self.at * 64..(self.at + 1) * 64].to_vec();
        self.at = (self.at + 1) % (4000 / 64);
        c
    }

    fn run(&mut self, what: &str) -> Result<()> {
        match what {
            "step-candle" => {
                let c = self.chunk();
                let (a, b) = &mut self.candle_opts;
                candle_step(&self.nets.ac, (a, b), &self.data, &c, &self.params)?;
            }
            "step-flat" => {
                let c = self.chunk();
                let n = &mut self.nets;
                critic_step(
                    &mut n.flat,
                    &mut n.critic_opt,
                    &self.data,
                    &c,
                    &self.params.critics,
                );
                actor_step(&mut n.flat, &mut n.actor_opt, &self.data, &c, &self.params);
            }
            "fwd16-candle" => {
                let x = matrix(&self.obs16, self.obs_dim)?;
                let (lp, _) =
                    self.nets
                        .ac
                        .actor
                        .sample(&x, false, &mut self.rng, &mut self.actions)?;
                std::hint::black_box(lp);
            }
            "fwd16-flat" => {
                let (lp, _) =
                    self.policy
                        .sample(&self.obs16, false, &mut self.rng, &mut self.actions);
                std::hint::black_box(lp);
            }
            "fwd4000-candle" => {
                let x = matrix(&self.obs4000, self.obs_dim)?;
                let out: Vec<f32> = self.nets.ac.actor.dist(&x)?.out.flatten_all()?.to_vec1()?;
                std::hint::black_box(out);
            }
            "fwd4000-flat" => {
                self.nets.flat.actor_forward(&self.obs4000);
                std::hint::black_box(&self.nets.flat.rows.out);
            }
            _ => anyhow::bail!("unknown path `{what}`"),
        }
        Ok(())
    }

    /// Median over `rounds` of the mean seconds per call over `iters` calls.
    fn time(&mut self, what: &str, iters: usize) -> Result<f64> {
        let start = Instant::now();
        for _ in 0..iters {
            self.run(what)?;
        }
        Ok(start.elapsed().as_secs_f64() / iters as f64)
    }
}

fn main() -> Result<()> {
    hardline_algos::set_threads(1);
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut b = Bench::new()?;
    if let Some(what) = args.first().filter(|a| *a != "all") {
        let iters: usize = args.get(1).map_or(Ok(100), |s| s.parse())?;
        let s = b.time(what, iters)?;
        println!("{what}: {:.2} µs per call ({iters} calls)", s * 1e6);
        return Ok(());
    }
    let rounds: usize = args.get(1).map_or(Ok(7), |s| s.parse())?;
    println!("| path | candle µs | flat µs | candle / flat |");
    println!("|---|---:|---:|---:|");
    for (path, iters) in [("step", 200), ("fwd16", 2000), ("fwd4000", 20)] {
        let (mut c, mut f) = (vec![], vec![]);
        // Interleaved rounds, medians: the two paths see the same machine state.
        for _ in 0..rounds {
            c.push(b.time(&format!("{path}-candle"), iters)?);
            f.push(b.time(&format!("{path}-flat"), iters)?);
        }
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (c, f) = (med(&mut c), med(&mut f));
        println!(
            "| {path} | {:.1} | {:.2} | {:.1}× |",
            c * 1e6,
            f * 1e6,
            c / f
        );
    }
    Ok(())
}
