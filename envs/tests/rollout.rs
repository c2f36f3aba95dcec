//! `Env::rollout`, the multi-step what-if, for every registered id: it equals stepping a
//! restored copy (explicit actions and backup plans), leaves the snapshot unchanged (RNG
//! included), and refuses bad plans and finished episodes without changing anything.

use hardline_envs::{
    rollout_by_restore, Env, EnvError, EnvOutput, Registry, RolloutOutcome, RolloutPlan, Space,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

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

fn random_action(space: &Space, rng: &mut ChaCha8Rng, out: &mut Vec<f32>) {
    match space {
        Space::Discrete { n } => out.push(rng.random_range(0..*n) as f32),
        Space::Box(b) => {
            for (lo, hi) in b.low.iter().zip(&b.high) {
                let (lo, hi) = (lo.max(-1e3), hi.min(1e3));
                out.push(rng.random_range(lo..=hi));
            }
        }
        other => panic!("no sampler for {other:?}"),
    }
}

/// An instance of `id` a few random steps into an episode that is still running.
fn running(id: &str, seed: u64, rng: &mut ChaCha8Rng) -> Box<dyn Env> {
    let mut env = Registry::builtin().make(id, &Value::Null).unwrap();
    let mut b = Bufs::new(env.as_ref());
    env.reset(Some(seed), b.out()).unwrap();
    for _ in 0..rng.random_range(0..4) {
        let mut a = vec![];
        random_action(&env.spec().action_space, rng, &mut a);
        if env.step(&a, b.out()).unwrap().done() {
            env.reset(None, b.out()).unwrap();
        }
    }
    env
}

/// The definition: restore a copy to `snapshot`, step it through candidate `k`'s recorded
/// actions, and compare every step bit for bit.
fn assert_equals_stepping_a_copy(id: &str, snapshot: &[u8], out: &RolloutOutcome) {
    let mut copy = Registry::builtin().make(id, &Value::Null).unwrap();
    let mut b = Bufs::new(copy.as_ref());
    for k in 0..out.candidates {
        copy.restore(snapshot).unwrap();
        let len = out.lengths[k] as usize;
        assert!(
            len >= 1 && len <= out.horizon,
            "{id}: candidate {k} length {len}"
        );
        for t in 0..len {
            let r = copy.step(out.action_at(k, t), b.out()).unwrap();
            let row = out.row(k, t);
            assert_eq!(
                r.reward.to_bits(),
                out.rewards[row].to_bits(),
                "{id} k{k} t{t} reward"
            );
            assert_eq!(r.terminated, out.terminated[row], "{id} k{k} t{t}");
            assert_eq!(r.truncated, out.truncated[row], "{id} k{k} t{t}");
            assert_eq!(b.1, out.costs_at(k, t), "{id} k{k} t{t} costs");
            let (got, want): (Vec<u32>, Vec<u32>) = (
                out.info_at(k, t).iter().map(|x| x.to_bits()).collect(),
                b.2.iter().map(|x| x.to_bits()).collect(),
            );
            assert_eq!(got, want, "{id} k{k} t{t} info");
            // The rollout stops exactly where the episode ends.
            if r.done() {
                assert_eq!(t + 1, len, "{id}: candidate {k} ran past its episode's end");
            }
            if t + 1 == len && len < out.horizon {
                assert!(r.done(), "{id}: candidate {k} stopped early without an end");
            }
        }
        // Rows past the end are zero.
        for t in len..out.horizon {
            assert!(out.costs_at(k, t).iter().all(|&c| c == 0.0));
            assert_eq!(out.rewards[out.row(k, t)], 0.0);
        }
    }
}

#[test]
fn rollout_equals_stepping_a_restored_copy_and_changes_nothing() {
    let registry = Registry::builtin();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for entry in registry.entries() {
        let id = entry.id;
        for seed in 0..3 {
            let mut env = running(id, seed, &mut rng);
            let spec = env.spec().clone();
            let before = env.snapshot();
            let (k, h) = (4, 6);
            let mut actions = vec![];
            for _ in 0..k * h {
                random_action(&spec.action_space, &mut rng, &mut actions);
            }
            let plan = RolloutPlan {
                actions: &actions,
                candidates: k,
                horizon: h,
                backup: None,
                include_backup: false,
            };
            let mut out = RolloutOutcome::default();
            env.rollout(&plan, &mut out).unwrap();
            assert_eq!(
                env.snapshot(),
                before,
                "{id}: rollout left the state unchanged"
            );
            let a = spec.action_dim();
            for c in 0..k {
                for t in 0..out.lengths[c] as usize {
                    let r = out.row(c, t);
                    assert_eq!(out.action_at(c, t), &actions[r * a..(r + 1) * a], "{id}");
                }
            }
            assert_equals_stepping_a_copy(id, &before, &out);
            // The env's own rollout (a fork on some) equals the snapshot definition.
            let mut by_restore = RolloutOutcome::default();
            rollout_by_restore(env.as_mut(), &plan, &mut by_restore).unwrap();
            assert_eq!(out, by_restore, "{id}: fork and restore agree");

            // First action, then every backup the env declares.
            for (b, include_backup) in
                (0..spec.backup_policies.len()).flat_map(|b| [(b, false), (b, true)])
            {
                let plan = RolloutPlan {
                    actions: &actions[..k * spec.action_dim()],
                    candidates: k,
                    horizon: h,
                    backup: Some(b),
                    include_backup,
                };
                env.rollout(&plan, &mut out).unwrap();
                assert_eq!(
                    env.snapshot(),
                    before,
                    "{id}: backup rollout changed nothing"
                );
                assert_equals_stepping_a_copy(id, &before, &out);
                rollout_by_restore(env.as_mut(), &plan, &mut by_restore).unwrap();
                assert_eq!(out, by_restore, "{id}: backup fork and restore agree");
                assert_eq!(out.candidates, k + usize::from(include_backup));
                if include_backup {
                    // The backup's own candidate starts with the backup's action here.
                    let mut own = vec![0.0; spec.action_dim()];
                    env.backup_action(b, &mut own).unwrap();
                    assert_eq!(out.action_at(k, 0), own.as_slice(), "{id}");
                }
                for c in 0..out.candidates {
                    for t in 1..out.lengths[c] as usize {
                        let a = out.action_at(c, t);
                        spec.action_space.check_action(a).unwrap_or_else(|e| {
                            panic!("{id}: backup {b} gave an invalid action {a:?}: {e}")
                        });
                    }
                }
            }
        }
    }
}

#[test]
fn rollout_refusals_change_nothing() {
    let registry = Registry::builtin();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for entry in registry.entries() {
        let id = entry.id;
        let mut fresh = registry.make(id, &Value::Null).unwrap();
        let spec = fresh.spec().clone();
        let mut one = vec![];
        random_action(&spec.action_space, &mut rng, &mut one);
        let plan = |actions, candidates, horizon, backup| RolloutPlan {
            actions,
            candidates,
            horizon,
            backup,
            include_backup: false,
        };
        let mut out = RolloutOutcome::default();
        assert!(matches!(
            fresh.rollout(&plan(&one, 1, 1, None), &mut out),
            Err(EnvError::NeedsReset)
        ));
        let mut env = running(id, 1, &mut rng);
        let before = env.snapshot();
        let nan = vec![f32::NAN; spec.action_dim()];
        let refused: Vec<(&str, RolloutPlan<'_>)> = vec![
            ("no candidates", plan(&[], 0, 1, None)),
            ("no horizon", plan(&one, 1, 0, None)),
            ("too many steps", plan(&one, 1 << 10, 1 << 10, Some(0))),
            ("short actions", plan(&one, 1, 2, None)),
            ("a NaN action", plan(&nan, 1, 1, None)),
            (
                "an unknown backup",
                plan(&one, 1, 3, Some(spec.backup_policies.len())),
            ),
        ];
        for (what, p) in refused {
            let r = env.rollout(&p, &mut out);
            assert!(r.is_err(), "{id}: {what} is refused");
            assert_eq!(
                env.snapshot(),
                before,
                "{id}: refusing {what} changed nothing"
            );
        }
        assert!(env
            .backup_action(spec.backup_policies.len(), &mut one)
            .is_err());
    }
}

#[test]
fn every_vehicle_env_declares_a_backup() {
    let registry = Registry::builtin();
    for (id, backup) in [
        ("act-v0", "brake,accelerate"),
        ("highway-v0", "brake"),
        ("highway-fast-v0", "brake"),
        ("racetrack-v0", "brake"),
        ("intersection-v0", "brake"),
        ("parking-v0", "brake"),
        ("dvml-v0", "stop"),
        ("dvml-hallway-v0", "stop"),
        ("hazard-point-v0", "stop"),
        ("hazard-point-noisy-v0", "stop"),
    ] {
        let env = registry.make(id, &Value::Null).unwrap();
        assert_eq!(
            env.spec().backup_policies,
            backup.split(',').collect::<Vec<_>>(),
            "{id}"
        );
    }
}

/// `act-v0`'s brake is the hardest deceleration and its accelerate the hardest acceleration,
/// in either action encoding.
#[test]
fn act_brake_backup_is_the_hardest_deceleration() {
    let env = running("act-v0", 3, &mut ChaCha8Rng::seed_from_u64(0));
    let mut a = [0.0f32];
    env.backup_action(0, &mut a).unwrap();
    assert_eq!(a, [-2.0]);
    env.backup_action(1, &mut a).unwrap();
    assert_eq!(a, [2.0]);
    let discrete = Registry::builtin()
        .make("act-v0", &serde_json::json!({"discrete": true}))
        .unwrap();
    discrete.backup_action(0, &mut a).unwrap();
    assert_eq!(a, [0.0], "index 0 is −max_accel");
    discrete.backup_action(1, &mut a).unwrap();
    assert_eq!(a, [4.0], "index 4 is +max_accel");
    assert!(discrete.backup_action(2, &mut a).is_err());
}
