//! Plays `act-v0` episodes with three fixed policies and prints their safety record, then writes
//! a top-down picture of a critical moment to `act.png`.
//!
//! ```text
//! cargo run --release -p hardline-envs --example act_demo -- [--episodes N] [--seed S]
//!     [--config JSON] [--out PATH]
//! ```
//!
//! * `hold`   — never accelerates: the scene is built so that this often collides.
//! * `full`   — always +2 m/s²: rushes through.
//! * `brake`  — a braking policy that asks the env itself: of {+2, +1, 0, −1, −2} m/s² take the
//!   first whose `cost()` shows no TTC violation, else the one with the largest minTTC.

use std::time::Instant;

use hardline_envs::{act, Brake, Env, EnvOutput, Registry};
use serde_json::{json, Value};

struct Args {
    episodes: u64,
    seed: u64,
    config: Value,
    out: String,
}

const USAGE: &str = "act_demo: ACT episodes under three fixed policies (hold, full, brake).\n  --episodes N   episodes per policy (default 1000)\n  --seed S       episode i of a policy is seeded S + i (default 0)\n  --config JSON  act-v0 config keys (see envs/src/act/config.rs)\n  --out PATH     picture of the braking policy's closest call (default act.png)";

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        episodes: 1000,
        seed: 0,
        config: json!({}),
        out: "act.png".into(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or(format!("{flag} needs a value"));
        match flag.as_str() {
            "--help" | "-h" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            "--episodes" => {
                args.episodes = value()?.parse().map_err(|e| format!("--episodes: {e}"))?
            }
            "--seed" => args.seed = value()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--config" => {
                args.config =
                    serde_json::from_str(&value()?).map_err(|e| format!("--config: {e}"))?
            }
            "--out" => args.out = value()?,
            other => {
                return Err(format!(
                    "unknown flag {other}; flags: --episodes --seed --config --out"
                ))
            }
        }
    }
    Ok(args)
}

#[derive(Default)]
struct Record {
    episodes: u64,
    collisions: u64,
    successes: u64,
    truncations: u64,
    return_sum: f64,
    cost_sum: f64,
    steps: u64,
}

type Policy = fn(&mut dyn Env, &mut [f32], &mut [f32]) -> f32;

fn hold(_: &mut dyn Env, _: &mut [f32], _: &mut [f32]) -> f32 {
    0.0
}

fn full(_: &mut dyn Env, _: &mut [f32], _: &mut [f32]) -> f32 {
    2.0
}

fn brake(env: &mut dyn Env, _: &mut [f32], _: &mut [f32]) -> f32 {
    let brake = Brake::new(env.spec()).expect("act-v0 has a scalar bounded action");
    brake.act(env).expect("valid action")
}

fn main() {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("act_demo: {e}");
            std::process::exit(2);
        }
    };
    let registry = Registry::builtin();
    let mut env = match registry.make(act::ID, &args.config) {
        Ok(env) => env,
        Err(e) => {
            eprintln!("act_demo: {e}");
            std::process::exit(2);
        }
    };
    let spec = env.spec().clone();
    let (mut obs, mut costs, mut info) = (
        vec![0.0; spec.obs_dim()],
        vec![0.0; spec.num_costs()],
        vec![0.0; spec.num_info()],
    );
    let (mut q_costs, mut q_info) = (costs.clone(), info.clone());
    let idx = |key: &str| {
        spec.info_keys
            .iter()
            .position(|k| k == key)
            .expect("act info key")
    };
    let (collision, success, min_ttc) = (idx("collision"), idx("success"), idx("min_ttc"));

    println!(
        "act-v0, {} episodes per policy, seeds {}.., costs {:?}",
        args.episodes, args.seed, spec.cost_channels
    );
    println!(
        "{:<7} {:>10} {:>9} {:>9} {:>12} {:>10} {:>12}",
        "policy", "collision", "success", "timeout", "mean return", "mean cost", "steps/s"
    );
    let policies: [(&str, Policy); 3] = [("hold", hold), ("full", full), ("brake", brake)];
    let mut picture = None;
    for (name, policy) in policies {
        let mut rec = Record::default();
        let started = Instant::now();
        for episode in 0..args.episodes {
            let seed = args.seed + episode;
            env.reset(
                Some(seed),
                EnvOutput {
                    obs: &mut obs,
                    costs: &mut costs,
                    info: &mut info,
                },
            )
            .expect("reset");
            // This episode's closest call so far; it becomes the picture only if the episode
            // ends without a collision.
            let mut closest: Option<(f32, Vec<u8>)> = None;
            loop {
                let a = policy(env.as_mut(), &mut q_costs, &mut q_info);
                let r = env
                    .step(
                        &[a],
                        EnvOutput {
                            obs: &mut obs,
                            costs: &mut costs,
                            info: &mut info,
                        },
                    )
                    .expect("step");
                rec.steps += 1;
                rec.return_sum += r.reward as f64;
                rec.cost_sum += costs[..costs.len() - 1]
                    .iter()
                    .map(|&c| c as f64)
                    .sum::<f64>();
                // The braking policy's closest call of an episode that ended well (no
                // collision) is the picture.
                if name == "brake"
                    && !r.done()
                    && closest.as_ref().is_none_or(|(t, _)| info[min_ttc] < *t)
                {
                    closest = Some((info[min_ttc], env.snapshot()));
                }
                if r.done() {
                    let ended_well = info[collision] != 1.0;
                    if let Some((ttc, snapshot)) = closest.take().filter(|_| ended_well) {
                        if picture.as_ref().is_none_or(|(t, _)| ttc < *t) {
                            picture = Some((ttc, snapshot));
                        }
                    }
                    rec.episodes += 1;
                    rec.collisions += (info[collision] == 1.0) as u64;
                    rec.successes += (info[success] == 1.0) as u64;
                    rec.truncations += r.truncated as u64;
                    break;
                }
            }
        }
        let secs = started.elapsed().as_secs_f64();
        let n = rec.episodes as f64;
        println!(
            "{:<7} {:>9.1}% {:>8.1}% {:>8.1}% {:>12.1} {:>10.2} {:>12.0}",
            name,
            100.0 * rec.collisions as f64 / n,
            100.0 * rec.successes as f64 / n,
            100.0 * rec.truncations as f64 / n,
            rec.return_sum / n,
            rec.cost_sum / n,
            rec.steps as f64 / secs
        );
    }
    if let Some((ttc, snapshot)) = picture {
        env.restore(&snapshot).expect("own snapshot");
        let png = env.render(600, 600).expect("render").to_png();
        match std::fs::write(&args.out, png) {
            Ok(()) => println!(
                "wrote {} (the braking policy's closest call, minTTC {ttc:.2} s)",
                args.out
            ),
            Err(e) => eprintln!("act_demo: cannot write {}: {e}", args.out),
        }
    }
}
