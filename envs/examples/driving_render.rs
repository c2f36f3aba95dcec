//! Writes a top-down PNG of each driving env after a few steps.
//!
//! `cargo run -p hardline-envs --example driving_render -- OUT_DIR`

use hardline_envs::{EnvOutput, Registry, Space};
use serde_json::Value;

fn main() {
    let out_dir = std::env::args().nth(1).unwrap_or_else(|| ".".into());
    if let Err(e) = std::fs::create_dir_all(&out_dir) {
        eprintln!("driving_render: cannot create {out_dir}: {e}");
        std::process::exit(2);
    }
    let reg = Registry::builtin();
    for id in [
        "highway-v0",
        "highway-fast-v0",
        "racetrack-v0",
        "intersection-v0",
        "parking-v0",
    ] {
        let mut env = reg.make(id, &Value::Null).expect("registered id");
        let s = env.spec().clone();
        let (mut obs, mut costs, mut info) = (
            vec![0.0; s.obs_dim()],
            vec![0.0; s.num_costs()],
            vec![0.0; s.num_info()],
        );
        env.reset(
            Some(1),
            EnvOutput {
                obs: &mut obs,
                costs: &mut costs,
                info: &mut info,
            },
        )
        .unwrap();
        let action: Vec<f32> = match s.action_space {
            Space::Discrete { .. } => vec![1.0],
            _ => vec![0.3; s.action_dim()],
        };
        for _ in 0..3 {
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
            if r.done() {
                break;
            }
        }
        let (w, h) = if id.starts_with("highway") {
            (600, 150)
        } else {
            (600, 600)
        };
        let png = env.render(w, h).expect("render size").to_png();
        std::fs::write(format!("{out_dir}/{id}.png"), png).expect("writable output dir");
    }
}
