// Temporary diagnostic: when does the lookahead find no admissible action on dvml-v0?
use hardline_algos::shield::{Shield, ShieldConfig, ShieldKind};
use hardline_envs::{Batch, QueryVecEnv, Registry, RolloutOutcome, RolloutPlan, VecEnv};
use rand::{Rng, SeedableRng};

fn main() {
    let h: usize = std::env::args().nth(1).map_or(30, |s| s.parse().unwrap());
    let mut env = Registry::builtin()
        .make_vec("dvml-v0", &serde_json::json!({}), 1)
        .unwrap();
    let spec = env.spec().clone();
    let cfg = ShieldConfig {
        kind: ShieldKind::Lookahead,
        horizon: h,
        channels: vec!["hazard".into(), "tip_over".into()],
        info_min: std::env::args()
            .nth(3)
            .map(|m| [("min_hazard_distance".to_string(), m.parse::<f64>().unwrap())].into())
            .unwrap_or_default(),
        ..ShieldConfig::default()
    };
    let mut shield = Shield::new(&cfg, &spec, &[0]).unwrap().unwrap();
    let mut b = Batch::new(&spec, 1);
    env.reset(Some(5), &mut b).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let (mut exec, mut inter) = (vec![], vec![]);
    let speed = spec.info_index("speed").unwrap();
    let dist = spec.info_index("min_hazard_distance").unwrap();
    let mut prev_exec: Vec<f32> = vec![0.0, 0.0];
    let mut found = 0;
    let mut hazard_steps = 0;
    let steps: usize = std::env::args()
        .nth(2)
        .map_or(50_000, |s| s.parse().unwrap());
    for t in 0..steps {
        // A driver that goes mostly full forward with random turns.
        let p = if rng.random::<f32>() < 0.8 {
            vec![1.0, rng.random_range(0.6..1.0f32)]
        } else {
            vec![
                rng.random_range(-1.0..1.0f32),
                rng.random_range(-1.0..1.0f32),
            ]
        };
        let before = shield.counts.no_admissible;
        // Predicted continuation of the previous executed action, from the previous state.
        shield
            .filter(&mut env, &p, &b, &mut exec, &mut inter)
            .unwrap();
        if shield.counts.no_admissible > before && found < 1 {
            found += 1;
            let mut out = vec![RolloutOutcome::default()];
            let zero = [0.0f32, 0.0];
            let plan = RolloutPlan {
                actions: &zero,
                candidates: 1,
                horizon: h,
                backup: Some(0),
                include_backup: false,
            };
            env.rollout_each(&[plan], &mut out).unwrap();
            let o = &out[0];
            println!(
                "t {t}: no admissible; speed now {:.3}, dist {:.3}; prev exec {:?}; stop×{h}:",
                b.info[speed], b.info[dist], prev_exec
            );
            for s in 0..o.lengths[0] as usize {
                let i = o.info_at(0, s);
                println!(
                    "  {s:2} speed {:.3} dist {:.3} costs {:?}",
                    i[speed],
                    i[dist],
                    o.costs_at(0, s)
                );
            }
        }
        prev_exec = exec.clone();
        env.step(&exec, &mut b).unwrap();
        hazard_steps += (b.costs[0] > 0.0) as u32;
        if b.terminated[0] || b.truncated[0] {
            // autoreset handled by the batch
        }
    }
    println!("counts {:?}, hazard steps {hazard_steps}", shield.counts);
}
