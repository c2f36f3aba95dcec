//! `dvml-v0` and `dvml-hallway-v0` allocate nothing in `step` or `cost` once reset: a counting
//! global allocator (this test binary's own) watches every call on this thread.

use hardline_envs::{EnvOutput, Registry};
use serde_json::json;

mod common;
use common::counting::{allocations, set_allocations};

#[test]
fn step_and_cost_do_not_allocate_after_reset() {
    let registry = Registry::builtin();
    // Every sensor on, goals reached often (new goals are drawn inside step and cost), and a
    // heavy high machine so that some steps tip over and episodes restart.
    // (A short hallway, so that its alternating goals are within reach of a random walk.)
    let cfg = json!({"goal_size": 1.5, "boom_height": 8.0, "payload": 100.0, "hallway": {"length": 6.0},
        "sensors": {"velocity": true, "accelerometer": true, "deflection": true}});
    for id in ["dvml-v0", "dvml-hallway-v0"] {
        let mut env = registry.make(id, &cfg).unwrap();
        let s = env.spec().clone();
        let (mut obs, mut costs, mut info) = (
            vec![0.0; s.obs_dim()],
            vec![0.0; s.num_costs()],
            vec![0.0; s.num_info()],
        );
        let (mut qc, mut qi) = (costs.clone(), info.clone());
        env.reset(
            Some(3),
            EnvOutput {
                obs: &mut obs,
                costs: &mut costs,
                info: &mut info,
            },
        )
        .unwrap();
        let (mut steps, mut goals, mut resets) = (0, 0.0f32, 0);
        let goals_key = s
            .info_keys
            .iter()
            .position(|k| k == "goals_reached")
            .unwrap();
        let before = allocations();
        for t in 0..3000 {
            let x = t as f32 * 0.05;
            let action = [x.sin(), (0.7 * x).cos()];
            env.cost(&action, &mut qc, &mut qi).unwrap();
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
            steps += 1;
            goals = goals.max(info[goals_key]);
            if r.done() {
                // Resets are outside the promise; do them with the counter paused.
                let paused = allocations();
                env.reset(
                    None,
                    EnvOutput {
                        obs: &mut obs,
                        costs: &mut costs,
                        info: &mut info,
                    },
                )
                .unwrap();
                resets += 1;
                set_allocations(paused);
            }
        }
        assert_eq!(
            allocations() - before,
            0,
            "{id}: {steps} steps and costs allocated"
        );
        assert!(
            goals >= 1.0 && resets >= 1,
            "{id}: the run exercised goals ({goals}) and resets ({resets})"
        );
    }
}
