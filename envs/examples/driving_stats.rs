//! Random-policy statistics and single-core throughput of a driving env, to set beside
//! highway-env's (`envs/tests/data/driving/random_policy_stats.py`).
//!
//! `cargo run --release -p hardline-envs --example driving_stats -- highway-v0 200`
//!
//! Episode i: `reset(Some(i))`, uniform random actions until terminated or truncated. Prints
//! mean/std episode length, crash rate, mean/std return and env steps/s (step() only).

use std::time::Instant;

use hardline_envs::{EnvOutput, Registry, Space};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

/// This process's user + system CPU time, s (from /proc; 0 where it is unavailable).
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the command name (which ends with ')'): utime is the 12th, stime the 13th.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64;
    (m, var.sqrt())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let id = args.get(1).map_or("highway-v0", |s| s.as_str());
    let episodes: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(200);
    let config: Value = args.get(3).map_or(Value::Null, |s| {
        serde_json::from_str(s).expect("config JSON")
    });
    let mut env = Registry::builtin()
        .make(id, &config)
        .expect("known id and valid config");
    let spec = env.spec().clone();
    let crashed_key = spec.info_keys.iter().position(|k| k == "crashed");
    let (mut obs, mut costs, mut info) = (
        vec![0.0; spec.obs_dim()],
        vec![0.0; spec.num_costs()],
        vec![0.0; spec.num_info()],
    );
    let mut rng = ChaCha8Rng::seed_from_u64(12345);
    let (mut lengths, mut returns, mut crashes) = (Vec::new(), Vec::new(), Vec::new());
    let mut action = vec![0.0f32; spec.action_dim()];
    let mut step_time = 0.0;
    let mut steps = 0u64;
    let (wall0, cpu0) = (Instant::now(), cpu_seconds());
    for ep in 0..episodes {
        env.reset(
            Some(ep),
            EnvOutput {
                obs: &mut obs,
                costs: &mut costs,
                info: &mut info,
            },
        )
        .unwrap();
        let (mut len, mut ret, mut crashed) = (0u64, 0.0f64, false);
        loop {
            match &spec.action_space {
                Space::Discrete { n } => action[0] = rng.random_range(0..*n) as f32,
                _ => action
                    .iter_mut()
                    .for_each(|a| *a = rng.random_range(-1.0f32..=1.0)),
            }
            let t0 = Instant::now();
            let r = env
                .step(
                    &action,
                    EnvOutput {
                        obs: &mut obs,
                        costs: &mut costs,
                        info: &mut info,
                    },
                )
                .unwrap();
            step_time += t0.elapsed().as_secs_f64();
            steps += 1;
            len += 1;
            ret += r.reward as f64;
            crashed |= crashed_key.is_some_and(|k| info[k] != 0.0) || costs[0] != 0.0;
            if r.done() {
                break;
            }
        }
        lengths.push(len as f64);
        returns.push(ret);
        crashes.push(crashed as u8 as f64);
    }
    let (wall, cpu) = (wall0.elapsed().as_secs_f64(), cpu_seconds() - cpu0);
    let (ml, sl) = mean_std(&lengths);
    let (mr, sr) = mean_std(&returns);
    let (cr, _) = mean_std(&crashes);
    println!(
        "{{\"env\": \"{id}\", \"episodes\": {episodes}, \"mean_length\": {ml:.3}, \"std_length\": {sl:.3}, \"crash_rate\": {cr:.3}, \"mean_return\": {mr:.3}, \"std_return\": {sr:.3}, \"steps\": {steps}, \"steps_per_s\": {:.1}, \"steps_per_wall_s_incl_resets\": {:.1}, \"steps_per_cpu_s_incl_resets\": {:.1}}}",
        steps as f64 / step_time,
        steps as f64 / wall,
        if cpu > 0.0 { steps as f64 / cpu } else { f64::NAN },
    );
}
