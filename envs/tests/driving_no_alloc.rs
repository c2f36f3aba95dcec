//! `step` and `cost` of the driving envs allocate nothing once reset (the Env contract).
//! A counting global allocator counts this thread's allocations only.

use hardline_envs::{EnvOutput, Registry};
use serde_json::json;

mod common;
use common::counting::allocations;

#[test]
fn driving_step_and_cost_do_not_allocate() {
    let reg = Registry::builtin();
    for (id, cfg, action) in [
        ("highway-v0", json!({}), vec![3.0f32]),
        ("highway-fast-v0", json!({}), vec![1.0]),
        (
            "highway-v0",
            json!({"action": {"type": "ContinuousAction"}, "observation": {"type": "Kinematics", "order": "shuffled"}}),
            vec![0.2, 0.01],
        ),
    ] {
        let mut env = reg.make(id, &cfg).unwrap();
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
        // Warm up once (a first cost() may size its scratch world).
        env.cost(&action, &mut costs, &mut info).unwrap();
        let before = allocations();
        for _ in 0..5 {
            env.cost(&action, &mut costs, &mut info).unwrap();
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
        assert_eq!(allocations() - before, 0, "{id} {cfg}: step/cost allocated");
    }
}
