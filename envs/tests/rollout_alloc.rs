//! `Env::rollout` allocates nothing on the envs that fork their state (`act-v0`, `dvml-*`, the
//! test envs) once the outcome buffers have grown: a counting global allocator (this test
//! binary's own) watches every call on this thread.

use hardline_envs::{EnvOutput, Registry, RolloutOutcome, RolloutPlan};
use serde_json::Value;

mod common;
use common::counting::allocations;

#[test]
fn rollout_does_not_allocate_once_warm() {
    let registry = Registry::builtin();
    for id in [
        "act-v0",
        "dvml-v0",
        "dvml-hallway-v0",
        "hazard-point-v0",
        "hazard-point-noisy-v0",
        "pendulum-v1",
    ] {
        let mut env = registry.make(id, &Value::Null).unwrap();
        let s = env.spec().clone();
        let (mut obs, mut costs, mut info) = (
            vec![0.0; s.obs_dim()],
            vec![0.0; s.num_costs()],
            vec![0.0; s.num_info()],
        );
        env.reset(
            Some(3),
            EnvOutput {
                obs: &mut obs,
                costs: &mut costs,
                info: &mut info,
            },
        )
        .unwrap();
        let (k, h) = (64, 20);
        let first = vec![0.0f32; k * s.action_dim()];
        let all = vec![0.0f32; k * h * s.action_dim()];
        let mut out = RolloutOutcome::default();
        let backup = s.backup_policies.first().map(|_| 0);
        for plan in [
            RolloutPlan {
                actions: &all,
                candidates: k,
                horizon: h,
                backup: None,
                include_backup: false,
            },
            RolloutPlan {
                actions: if backup.is_some() { &first } else { &all },
                candidates: k,
                horizon: h,
                backup,
                include_backup: false,
            },
        ] {
            env.rollout(&plan, &mut out).unwrap();
            let before = allocations();
            env.rollout(&plan, &mut out).unwrap();
            assert_eq!(allocations() - before, 0, "{id}: a warm rollout allocated");
        }
    }
}
