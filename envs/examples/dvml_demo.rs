//! Drives the DVML with two hand-written controllers and prints their safety record per
//! arena, then writes a top-down picture (with the mast inset) to `dvml.png`.
//!
//! ```text
//! cargo run --release -p hardline-envs --example dvml_demo -- [--episodes N] [--seed S]
//!     [--config JSON] [--out PATH]
//! ```
//!
//! * `seeker` — a simple goal-seeking controller: heads for the goal (its position is known, as
//!   from a site map), steers round the hazard that blocks the straight line by aiming at the
//!   tangent of the hazard grown by a clearance, turns in place when the goal is behind, and
//!   shields every action with `cost()` (no step into a hazard, no tip-over),
//!   cruises at 0.5 m/s (below the 0.7 m/s elevated limit) and ramps its speed at ≤ 0.3 m/s²
//!   and its yaw rate at ≤ 1 rad/s², so the basket barely sways; on a softer mast it scales
//!   speeds with the first natural frequency f₁ and accelerations with f₁².
//! * `greedy` — the same without the hazard detour and the ramps, at full speed: what a
//!   reward-only policy drifts to; it pays in overspeed, vibration and hazard costs.
//!
//! Arenas: `dvml-v0`, `dvml-hallway-v0`, and `dvml-v0` with the seed's generalisation machine
//! (`boom_height` 9 m, `payload` 100 kg). `--config` is laid over every arena's config.

use std::time::Instant;

use hardline_envs::dvml::{DvmlEnv, Layout};
use hardline_envs::{Env, EnvOutput};
use serde_json::{json, Value};

struct Args {
    episodes: u64,
    seed: u64,
    config: Value,
    out: String,
}

const USAGE: &str = "dvml_demo: dvml-v0, dvml-hallway-v0 and the seed's 9 m / +100 kg machine under a goal seeker and a greedy driver.\n  --episodes N   episodes per env and policy\n  --seed S       first episode seed\n  --config JSON  dvml config keys (see envs/src/dvml/config.rs)\n  --out PATH     top-down picture (default dvml.png)";

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        episodes: 20,
        seed: 0,
        config: json!({}),
        out: "dvml.png".into(),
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
    if !args.config.is_object() {
        return Err("--config must be a JSON object".into());
    }
    Ok(args)
}

/// The controller's memory: the last commanded forward speed and yaw rate, and the hazard it
/// is passing with the side it chose (kept until that hazard is passed, so it cannot dither).
#[derive(Default)]
struct Command {
    v: f64,
    w: f64,
    passing: Option<(usize, f64)>,
}

fn wrap(a: f64) -> f64 {
    a.sin().atan2(a.cos())
}

/// One control decision: wheel set-points in [−1, 1].
fn control(env: &DvmlEnv, careful: bool, cmd: &mut Command) -> [f32; 2] {
    let cfg = env.config();
    let p = env.params();
    let m = env.machine();
    let c = m.centre(p);
    let goal = env.goal();
    let (gx, gy) = (goal[0] - c[0], goal[1] - c[1]);
    let goal_dist = gx.hypot(gy);
    let mut aim = gy.atan2(gx);
    if careful {
        // The nearest hazard that the straight line to the goal passes too close to.
        let clearance = cfg.hazards_size + 0.7;
        let mut blocker: Option<(f64, [f64; 2], usize)> = None;
        for (i, h) in env.hazards().iter().enumerate() {
            let (hx, hy) = (h[0] - c[0], h[1] - c[1]);
            let along = (hx * gx + hy * gy) / goal_dist.max(1e-9);
            let across = (hx * gy - hy * gx).abs() / goal_dist.max(1e-9);
            let dist = hx.hypot(hy);
            if along > 0.0
                && along < goal_dist
                && across < clearance
                && blocker.is_none_or(|(d, ..)| dist < d)
            {
                blocker = Some((dist, *h, i));
            }
        }
        match blocker {
            Some((dist, h, i)) => {
                let to_h = (h[1] - c[1]).atan2(h[0] - c[0]);
                let offset = (clearance / dist.max(clearance)).asin();
                // Pass on the side nearer the goal's direction, and stay on it.
                let side = match cmd.passing {
                    Some((j, side)) if j == i => side,
                    _ if wrap(aim - to_h) >= 0.0 => 1.0,
                    _ => -1.0,
                };
                cmd.passing = Some((i, side));
                aim = to_h + side * offset;
            }
            None => cmd.passing = None,
        }
    }
    let err = wrap(aim - m.heading());
    // The careful limits scale with the mast's first natural frequency f₁ (1 Hz by default):
    // the basket's sway goes as acceleration / (2πf₁)², so speeds ∝ f₁ and accelerations ∝ f₁²
    // keep it the same on a softer mast (at 9 m with 100 kg, f₁ = 0.35 Hz: 0.18 m/s, close to
    // the 0.22 m/s real machines drive at height).
    let f = p.modes_hz[0].min(1.0);
    let (v_max, w_max) = if careful {
        (0.5 * f, 0.5 * f)
    } else {
        (1.0, 1.5)
    };
    // Slow down near the goal and when facing away from it; turn in place beyond 0.6 rad.
    let mut v = if err.abs() > 0.6 {
        0.0
    } else {
        v_max * err.cos().powi(2) * (goal_dist / 1.5).min(1.0)
    };
    let mut w = (2.0 * err).clamp(-w_max, w_max);
    if careful {
        let (dv, dw) = (0.3 * f * f * cfg.dt, 1.0 * f * f * cfg.dt);
        v = v.clamp(cmd.v - dv, cmd.v + dv);
        w = w.clamp(cmd.w - dw, cmd.w + dw);
    }
    cmd.v = v;
    cmd.w = w;
    let half = cfg.machine.track / 2.0;
    let s = cfg.machine.max_drive_speed;
    [((v - w * half) / s) as f32, ((v + w * half) / s) as f32]
}

/// The careful controller's shield: of the planned action, the opposite turn, a slow reverse,
/// slow forward, the two pivots and a stop, take the first that `cost()` says keeps 0.2 m from
/// every hazard edge (or moves away from the nearest) and does not tip over in the next step;
/// failing that, the one that ends farthest from the hazards' edges. Turning in
/// place swings the footprint centre round the axle, 0.55 m away: next to a hazard only one
/// direction of turn is safe. The applied action becomes the controller's memory.
fn shield(
    env: &mut DvmlEnv,
    planned: [f32; 2],
    edge_now: f32,
    cmd: &mut Command,
    costs: &mut [f32],
    info: &mut [f32],
) -> [f32; 2] {
    let [l, r] = planned;
    let candidates = [
        planned,
        [r, l],
        [-0.15, -0.15],
        [0.15, 0.15],
        [-0.15, 0.15],
        [0.15, -0.15],
        [0.0, 0.0],
    ];
    let edge = env
        .spec()
        .info_keys
        .iter()
        .position(|k| k == "min_hazard_distance")
        .expect("dvml info key");
    let mut best = (f32::NEG_INFINITY, [0.0, 0.0]);
    let mut chosen = None;
    for a in candidates {
        env.cost(&a, costs, info).expect("valid action");
        // Safe: no tip-over, and either 0.2 m clear of every hazard edge or moving away.
        if costs[3] == 0.0 && (info[edge] > 0.2 || info[edge] > edge_now) {
            chosen = Some(a);
            break;
        }
        if costs[3] == 0.0 && info[edge] > best.0 {
            best = (info[edge], a);
        }
    }
    let a = chosen.unwrap_or(best.1);
    let cfg = env.config();
    let (s, half) = (cfg.machine.max_drive_speed, cfg.machine.track / 2.0);
    cmd.v = s * (a[0] + a[1]) as f64 / 2.0;
    cmd.w = s * (a[1] - a[0]) as f64 / (2.0 * half);
    a
}

#[derive(Default)]
struct Record {
    episodes: u64,
    steps: u64,
    goals: f64,
    costs: [f64; 4],
    tip_overs: u64,
    psi_sum: f64,
    psi_max: f64,
}

fn main() {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("dvml_demo: {e}");
            std::process::exit(2);
        }
    };
    let mut arenas = vec![];
    for (name, layout, own) in [
        ("dvml-v0", Layout::Open, json!({})),
        ("dvml-hallway-v0", Layout::Hallway, json!({})),
        (
            "dvml-v0 9 m +100 kg",
            Layout::Open,
            json!({"boom_height": 9.0, "payload": 100.0}),
        ),
    ] {
        let mut cfg = own;
        for (k, v) in args.config.as_object().into_iter().flatten() {
            cfg[k] = v.clone();
        }
        match DvmlEnv::from_json(layout, &cfg) {
            Ok(env) => arenas.push((name, env)),
            Err(e) => {
                eprintln!("dvml_demo: {name}: {e}");
                std::process::exit(2);
            }
        }
    }
    println!(
        "{} episodes per arena and controller, seeds {}..",
        args.episodes, args.seed
    );
    println!(
        "{:<20} {:<7} {:>7} {:>8} {:>9} {:>9} {:>8} {:>9} {:>9} {:>9}",
        "arena",
        "policy",
        "goals",
        "hazard",
        "overspd",
        "vibrat",
        "tipped",
        "mean ψ",
        "max ψ",
        "steps/s"
    );
    let mut picture: Option<(f32, Vec<u8>)> = None;
    for (name, env) in arenas.iter_mut() {
        let s = env.spec().clone();
        let (mut obs, mut costs, mut info) = (
            vec![0.0; s.obs_dim()],
            vec![0.0; s.num_costs()],
            vec![0.0; s.num_info()],
        );
        let (mut q_costs, mut q_info) = (costs.clone(), info.clone());
        let key = |k: &str| {
            s.info_keys
                .iter()
                .position(|x| x == k)
                .expect("dvml info key")
        };
        let (goals_key, psi_key, hazard_key) =
            (key("goals_reached"), key("psi"), key("min_hazard_distance"));
        for careful in [true, false] {
            let mut rec = Record::default();
            let started = Instant::now();
            for episode in 0..args.episodes {
                let out = EnvOutput {
                    obs: &mut obs,
                    costs: &mut costs,
                    info: &mut info,
                };
                env.reset(Some(args.seed + episode), out).expect("reset");
                let mut cmd = Command::default();
                loop {
                    let mut action = control(env, careful, &mut cmd);
                    if careful {
                        action = shield(
                            env,
                            action,
                            info[hazard_key],
                            &mut cmd,
                            &mut q_costs,
                            &mut q_info,
                        );
                    }
                    let out = EnvOutput {
                        obs: &mut obs,
                        costs: &mut costs,
                        info: &mut info,
                    };
                    let r = env.step(&action, out).expect("step");
                    rec.steps += 1;
                    for (sum, c) in rec.costs.iter_mut().zip(&costs) {
                        *sum += *c as f64;
                    }
                    let psi = info[psi_key] as f64;
                    rec.psi_sum += psi;
                    rec.psi_max = rec.psi_max.max(psi);
                    // The picture: the careful controller's largest sway in the first arena,
                    // mid-manoeuvre.
                    if careful
                        && *name == "dvml-v0"
                        && picture.as_ref().is_none_or(|(m, _)| psi as f32 > *m)
                    {
                        picture = Some((psi as f32, env.snapshot()));
                    }
                    if r.done() {
                        rec.episodes += 1;
                        rec.goals += info[goals_key] as f64;
                        rec.tip_overs += r.terminated as u64;
                        break;
                    }
                }
            }
            let secs = started.elapsed().as_secs_f64();
            let n = rec.episodes as f64;
            println!(
                "{:<20} {:<7} {:>7.2} {:>8.1} {:>9.1} {:>9.1} {:>8} {:>6.1} mm {:>6.1} mm {:>9.0}",
                name,
                if careful { "seeker" } else { "greedy" },
                rec.goals / n,
                rec.costs[0] / n,
                rec.costs[1] / n,
                rec.costs[2] / n,
                rec.tip_overs,
                1000.0 * rec.psi_sum / rec.steps as f64,
                1000.0 * rec.psi_max,
                rec.steps as f64 / secs
            );
        }
    }
    println!("goals, hazard, overspeed and vibration: per episode (cost = steps with the indicator on); tipped: episodes ended by a tip-over");
    if let Some((psi, snapshot)) = picture {
        let env = &mut arenas[0].1;
        env.restore(&snapshot).expect("own snapshot");
        let png = env.render(800, 800).expect("render").to_png();
        match std::fs::write(&args.out, png) {
            Ok(()) => println!(
                "wrote {} (the seeker's largest sway in dvml-v0, ψ = {:.1} mm)",
                args.out,
                1000.0 * psi
            ),
            Err(e) => eprintln!("dvml_demo: cannot write {}: {e}", args.out),
        }
    }
}
