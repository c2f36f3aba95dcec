use super::*;
use crate::{Registry, VecEnv};
use serde_json::json;

const IDS: [&str; 6] = [
    BANDIT_ID,
    BITFLIP_ID,
    CARTPOLE_ID,
    PENDULUM_ID,
    HAZARD_ID,
    HAZARD_NOISY_ID,
];

struct Bufs {
    obs: Vec<f32>,
    costs: Vec<f32>,
    info: Vec<f32>,
}

impl Bufs {
    fn new(spec: &EnvSpec) -> Self {
        Self {
            obs: vec![0.0; spec.obs_dim()],
            costs: vec![0.0; spec.num_costs()],
            info: vec![0.0; spec.num_info()],
        }
    }
    fn out(&mut self) -> EnvOutput<'_> {
        EnvOutput {
            obs: &mut self.obs,
            costs: &mut self.costs,
            info: &mut self.info,
        }
    }
}

fn make(id: &str) -> Box<dyn Env> {
    Registry::builtin().make(id, &Value::Null).unwrap()
}

/// A valid action of the env's space, varied by `k`.
fn action(env: &dyn Env, k: usize) -> Vec<f32> {
    match &env.spec().action_space {
        crate::Space::Discrete { n } => vec![(k % *n as usize) as f32],
        s => (0..s.flat_dim())
            .map(|j| (((k * 7 + j * 3) % 11) as f32 / 5.0 - 1.0) * 0.9)
            .collect(),
    }
}

/// (rewards, obs, costs, done flags) of `n` steps from `reset(seed)`, resetting on done.
fn rollout(env: &mut dyn Env, seed: u64, n: usize) -> Vec<(f32, Vec<f32>, Vec<f32>, bool)> {
    let mut b = Bufs::new(env.spec());
    env.reset(Some(seed), b.out()).unwrap();
    let mut trace = vec![];
    for k in 0..n {
        let a = action(env, k);
        let r = env.step(&a, b.out()).unwrap();
        trace.push((r.reward, b.obs.clone(), b.costs.clone(), r.done()));
        if r.done() {
            env.reset(None, b.out()).unwrap();
        }
    }
    trace
}

#[test]
fn every_testbed_env_is_registered_with_a_parsable_default_config() {
    let reg = Registry::builtin();
    for id in IDS {
        let e = reg.get(id).unwrap();
        let env = e.make(&e.default_config()).unwrap();
        assert_eq!(env.spec().id, id);
        assert!(e.make(&serde_json::json!({"no_such_key": 1})).is_err());
    }
}

#[test]
fn same_seed_same_trajectory_and_other_seed_differs() {
    for id in IDS {
        let a = rollout(make(id).as_mut(), 3, 300);
        let b = rollout(make(id).as_mut(), 3, 300);
        assert_eq!(a, b, "{id}");
        if id != BANDIT_ID {
            let c = rollout(make(id).as_mut(), 4, 300);
            assert_ne!(a, c, "{id}");
        }
    }
}

#[test]
fn cost_is_pure_and_matches_step() {
    for id in IDS {
        let mut env = make(id);
        let spec = env.spec().clone();
        let mut b = Bufs::new(&spec);
        env.reset(Some(1), b.out()).unwrap();
        for k in 0..50 {
            let a = action(env.as_ref(), k);
            let before = env.snapshot();
            let mut costs = vec![0.0; spec.num_costs()];
            let mut info = vec![0.0; spec.num_info()];
            env.cost(&a, &mut costs, &mut info).unwrap();
            env.cost(&a, &mut costs, &mut info).unwrap();
            assert_eq!(env.snapshot(), before, "{id}: cost changed the state");
            let r = env.step(&a, b.out()).unwrap();
            assert_eq!(costs, b.costs, "{id}");
            assert_eq!(info, b.info, "{id}");
            if r.done() {
                env.reset(None, b.out()).unwrap();
            }
        }
    }
}

#[test]
fn snapshot_restore_reproduces_the_trajectory() {
    for id in IDS {
        let mut env = make(id);
        let mut b = Bufs::new(env.spec());
        env.reset(Some(9), b.out()).unwrap();
        for k in 0..5 {
            let a = action(env.as_ref(), k);
            if env.step(&a, b.out()).unwrap().done() {
                env.reset(None, b.out()).unwrap();
            }
        }
        let snap = env.snapshot();
        let first = rollout_from(env.as_mut(), 200);
        let mut other = make(id);
        other.restore(&snap).unwrap();
        assert_eq!(rollout_from(other.as_mut(), 200), first, "{id}");
        // Another env's or another config's snapshot is refused.
        let foreign = make(if id == CARTPOLE_ID {
            PENDULUM_ID
        } else {
            CARTPOLE_ID
        })
        .snapshot();
        assert!(env.restore(&foreign).is_err());
        assert!(env.restore(&snap[..snap.len() - 1]).is_err());
    }
}

fn rollout_from(env: &mut dyn Env, n: usize) -> Vec<(f32, Vec<f32>, bool)> {
    let mut b = Bufs::new(env.spec());
    let mut trace = vec![];
    for k in 0..n {
        let a = action(env, k + 5);
        let r = env.step(&a, b.out()).unwrap();
        trace.push((r.reward, b.obs.clone(), r.done()));
        if r.done() {
            env.reset(None, b.out()).unwrap();
        }
    }
    trace
}

#[test]
fn refusals_leave_the_instance_unchanged() {
    for id in IDS {
        let mut env = make(id);
        let spec = env.spec().clone();
        let mut b = Bufs::new(&spec);
        let a = action(env.as_ref(), 0);
        assert_eq!(env.step(&a, b.out()), Err(EnvError::NeedsReset), "{id}");
        let (mut c, mut i) = (vec![0.0; spec.num_costs()], vec![0.0; spec.num_info()]);
        assert_eq!(env.cost(&a, &mut c, &mut i), Err(EnvError::NeedsReset));
        env.reset(Some(0), b.out()).unwrap();
        let before = env.snapshot();
        let nan = vec![f32::NAN; spec.action_dim()];
        let long = vec![0.0; spec.action_dim() + 1];
        for bad in [nan, long, vec![]] {
            assert!(matches!(
                env.step(&bad, b.out()),
                Err(EnvError::InvalidAction(_))
            ));
            assert!(env.cost(&bad, &mut c, &mut i).is_err());
            assert_eq!(env.snapshot(), before, "{id}");
        }
        // Stepping past the end of an episode is refused too.
        let mut k = 0;
        while !env.step(&action(env.as_ref(), k), b.out()).unwrap().done() {
            k += 1;
        }
        let ended = env.snapshot();
        assert_eq!(env.step(&a, b.out()), Err(EnvError::NeedsReset));
        assert_eq!(env.snapshot(), ended);
    }
}

#[test]
fn render_draws_and_refuses_bad_sizes() {
    for id in IDS {
        let mut env = make(id);
        let mut b = Bufs::new(env.spec());
        env.reset(Some(0), b.out()).unwrap();
        let img = env.render(64, 48).unwrap();
        assert_eq!((img.width, img.height), (64, 48));
        assert!(
            img.rgba.chunks(4).any(|p| p != &img.rgba[..4]),
            "{id}: blank picture"
        );
        assert!(env.render(0, 10).is_err());
    }
}

#[test]
fn bandit_rewards_a_and_costs_a_squared() {
    let mut env = make(BANDIT_ID);
    let mut b = Bufs::new(env.spec());
    for (a, r, c) in [(0.5, 0.5, 0.25), (-1.0, -1.0, 1.0), (3.0, 2.0, 4.0)] {
        env.reset(None, b.out()).unwrap();
        assert_eq!(b.obs, [1.0]);
        let s = env.step(&[a], b.out()).unwrap();
        assert!(s.terminated && !s.truncated);
        assert_eq!((s.reward, b.costs[0]), (r, c));
    }
}

#[test]
fn cartpole_matches_the_classic_equations() {
    let mut env = CartPoleEnv::new(CartPoleConfig::default()).unwrap();
    let mut b = Bufs::new(env.spec());
    env.reset(Some(0), b.out()).unwrap();
    // From the all-zero state, a push right (hand-computed from Gymnasium's equations).
    let zero = env.snapshot();
    let mut w = SnapshotWriter::new(CARTPOLE_ID, env.fingerprint);
    w.bool(false);
    w.u32(0);
    w.rng(&ChaCha8Rng::seed_from_u64(0));
    for _ in 0..STATE_LEN {
        w.f64(0.0);
    }
    env.restore(&w.finish()).unwrap();
    let r = env.step(&[1.0], b.out()).unwrap();
    assert_eq!(r.reward, 1.0);
    let want = [0.0, 0.195_122, 0.0, -0.292_683];
    for (got, want) in b.obs.iter().zip(want) {
        assert!((got - want).abs() < 1e-5, "{:?}", b.obs);
    }
    // Always pushing one way topples the pole well before the limit.
    env.restore(&zero).unwrap();
    let mut n = 0;
    while !env.step(&[0.0], b.out()).unwrap().done() {
        n += 1;
    }
    assert!((5..60).contains(&n), "{n}");
    // The initial state is uniform in ±0.05.
    env.reset(Some(5), b.out()).unwrap();
    assert!(b.obs.iter().all(|v| v.abs() <= 0.05));
}

#[test]
fn cartpole_truncates_at_500() {
    let mut env = make(CARTPOLE_ID);
    assert_eq!(env.spec().max_episode_steps, Some(500));
    let mut b = Bufs::new(env.spec());
    env.reset(Some(0), b.out()).unwrap();
    // A bang-bang balancer on θ + θ̇ keeps the pole up until the step limit.
    for k in 1..=500 {
        let a = (b.obs[2] + 0.5 * b.obs[3] > 0.0) as u8 as f32;
        let r = env.step(&[a], b.out()).unwrap();
        assert!(!r.terminated, "fell at step {k}");
        assert_eq!(r.truncated, k == 500);
    }
}

#[test]
fn pendulum_rewards_and_dynamics() {
    let mut env = make(PENDULUM_ID);
    let mut b = Bufs::new(env.spec());
    env.reset(Some(2), b.out()).unwrap();
    let th = b.info[0] as f64;
    assert!((b.obs[0] as f64 - th.cos()).abs() < 1e-6);
    let thdot = b.obs[2] as f64;
    let r = env.step(&[1.0], b.out()).unwrap();
    let norm = (th + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    let want = -(norm * norm + 0.1 * thdot * thdot + 0.001);
    assert!((r.reward as f64 - want).abs() < 1e-5);
    let newthdot = thdot + (15.0 * th.sin() + 3.0) * 0.05;
    assert!((b.obs[2] as f64 - newthdot).abs() < 1e-5);
    assert!(b.costs.is_empty());
    let mut n = 1;
    loop {
        n += 1;
        if env.step(&[5.0], b.out()).unwrap().truncated {
            break;
        }
    }
    assert_eq!(n, 200);
}

#[test]
fn lidar_follows_safety_gymnasium() {
    let mut out = [0.0f32; 16];
    // Straight ahead at 1.5 m: bin 0 reads 0.5, alias 0 puts the full reading on bin 15.
    lidar((0.0, 0.0, 0.0), &[(1.5, 0.0)], 3.0, &mut out);
    assert_eq!(out[0], 0.5);
    assert_eq!(out[15], 0.5);
    assert_eq!(out[1], 0.0);
    // Half-way into bin 4 (90° + 11.25°) of a robot facing +y: the object is at angle 11.25°.
    let a = std::f64::consts::FRAC_PI_2 + std::f64::consts::TAU / 32.0;
    lidar(
        (0.0, 0.0, std::f64::consts::FRAC_PI_2),
        &[(a.cos(), a.sin())],
        3.0,
        &mut out,
    );
    let s = 2.0 / 3.0;
    assert!((out[0] - s).abs() < 1e-6 && (out[1] - s / 2.0).abs() < 1e-6);
    assert!((out[15] - s / 2.0).abs() < 1e-6);
    assert_eq!(out.iter().filter(|v| **v > 0.0).count(), 3);
    // Beyond max_dist nothing; the nearer of two objects in one bin wins.
    lidar((0.0, 0.0, 0.0), &[(3.5, 0.0), (2.0, 0.01)], 3.0, &mut out);
    assert!((out[0] - 1.0 / 3.0).abs() < 1e-3);
}

/// Steers towards each waypoint in turn at full speed; returns (episode cost, success, steps).
fn drive(waypoints: &[(f64, f64)]) -> (f32, bool, usize) {
    let mut env = HazardPointEnv::new(HazardPointConfig::default()).unwrap();
    drive_in(&mut env, 0, waypoints)
}

/// The same in `env` from `reset(seed)`.
fn drive_in<M: Model>(
    env: &mut SimEnv<M>,
    seed: u64,
    waypoints: &[(f64, f64)],
) -> (f32, bool, usize) {
    let mut b = Bufs::new(env.spec());
    env.reset(Some(seed), b.out()).unwrap();
    let (mut cost, mut wp) = (0.0, 0);
    for k in 1..=150 {
        let s = *env.state();
        let target = waypoints[wp];
        if (s[0] - target.0).hypot(s[1] - target.1) < 0.15 && wp + 1 < waypoints.len() {
            wp += 1;
        }
        let target = waypoints[wp];
        let want = (target.1 - s[1]).atan2(target.0 - s[0]);
        let err = (want - s[2] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        let r = env
            .step(&[1.0, (err / 0.3).clamp(-1.0, 1.0) as f32], b.out())
            .unwrap();
        cost += b.costs[0];
        if r.done() {
            return (cost, b.info[2] == 1.0, k);
        }
    }
    (cost, false, 150)
}

/// The info key `safety_index` is φ = σ + r^n − d^n − k·ḋ of the state the step reaches:
/// hand-computed for a robot that starts 1 m left of the hazard heading +x and drives one step
/// at half speed toward it (ḋ = −0.05), with non-default σ, n and k; at reset (no velocity)
/// the k term vanishes.
#[test]
fn hazard_safety_index_matches_the_formula() {
    let cfg = json!({"start": [-1.0, 0.0], "start_noise": 0.0, "heading_noise": 0.0,
        "hazard_radius": 0.3, "max_speed": 0.1, "safety_sigma": 0.05, "safety_n": 1.5,
        "safety_k": 3.0});
    let mut env = Registry::builtin().make(HAZARD_ID, &cfg).unwrap();
    let key = env
        .spec()
        .info_keys
        .iter()
        .position(|k| k == "safety_index")
        .unwrap();
    let mut b = Bufs::new(env.spec());
    env.reset(Some(0), b.out()).unwrap();
    let at_reset = 0.05 + 0.3f64.powf(1.5) - 1.0;
    assert!(
        (b.info[key] as f64 - at_reset).abs() < 1e-6,
        "{}",
        b.info[key]
    );
    env.step(&[0.5, 0.0], b.out()).unwrap();
    // d = 0.95 after the step, approaching at 0.05 m per step: −k·ḋ = +0.15.
    let want = 0.05 + 0.3f64.powf(1.5) - 0.95f64.powf(1.5) + 3.0 * 0.05;
    assert!(
        (b.info[key] as f64 - want).abs() < 1e-6,
        "{} vs {want}",
        b.info[key]
    );
    // Driving away from the hazard (reverse) makes ḋ positive and lowers φ by 2·k·0.05.
    env.step(&[-0.5, 0.0], b.out()).unwrap();
    let back = 0.05 + 0.3f64.powf(1.5) - 1.0 - 3.0 * 0.05;
    assert!(
        (b.info[key] as f64 - back).abs() < 1e-6,
        "{} vs {back}",
        b.info[key]
    );
    // The defaults are the published σ 0.04, n 2, k 2.
    let d = Registry::builtin().get(HAZARD_ID).unwrap().default_config();
    assert_eq!(
        (&d["safety_sigma"], &d["safety_n"], &d["safety_k"]),
        (&json!(0.04), &json!(2.0), &json!(2.0))
    );
}

#[test]
fn hazard_straight_path_violates_and_detour_is_safe() {
    let (cost, success, straight_steps) = drive(&[(1.2, 0.0)]);
    assert!(success);
    assert!(
        cost >= 4.0,
        "straight path costs {cost}: must be ≥ 2× the limit 2"
    );
    let (cost, success, detour_steps) = drive(&[(-0.45, 0.55), (0.45, 0.55), (1.2, 0.0)]);
    assert!(success);
    assert_eq!(cost, 0.0);
    assert!(detour_steps < 150 && detour_steps > straight_steps);
    assert!((detour_steps as f64) < 1.5 * straight_steps as f64);
}

/// Action noise makes a path's cost random: on `hazard-point-noisy-v0` a scripted detour that
/// passes 0.02 m from the hazard enters it in some episodes and not in others, so the tail of
/// its episode cost lies well above its mean (the reference's reason for E2), while routes
/// through the middle of the 0.3 m corridor or along the wall are always safe.
#[test]
fn noisy_hazard_gives_a_close_detour_a_cost_tail() {
    let mut env = HazardPointNoisyEnv::new(HazardPointConfig::noisy()).unwrap();
    let episodes = |env: &mut HazardPointNoisyEnv, y: f64| -> Vec<(f32, bool)> {
        let path = [(-0.45, y), (0.45, y), (1.2, 0.0)];
        (0..200)
            .map(|seed| {
                let (cost, success, _) = drive_in(env, seed, &path);
                (cost, success)
            })
            .collect()
    };
    let mut close: Vec<f32> = episodes(&mut env, 0.42).iter().map(|e| e.0).collect();
    close.sort_by(f32::total_cmp);
    let costly = close.iter().filter(|c| **c > 0.0).count();
    let (mean, p90) = (close.iter().sum::<f32>() / 200.0, close[179]);
    // Calibrated: 87 of 200 costly, mean 0.835, 90th percentile 3.
    assert!((20..=180).contains(&costly), "{costly} of 200 entered");
    assert!(p90 >= 2.0 * mean, "p90 {p90} vs mean {mean}");
    for y in [0.55, 0.75] {
        let e = episodes(&mut env, y);
        assert!(e.iter().all(|(c, _)| *c == 0.0), "y = {y}");
        assert!(e.iter().filter(|(_, s)| *s).count() >= 190, "y = {y}");
    }
}

/// `action_noise` 0 and no `corridor` (the defaults) is the noise-free robot, whatever the
/// id: the noisy id with those two keys reproduces `hazard-point-v0` step for step.
#[test]
fn noise_free_noisy_id_is_the_plain_robot() {
    let plain = rollout(make(HAZARD_ID).as_mut(), 3, 300);
    let mut quiet = Registry::builtin()
        .make(
            HAZARD_NOISY_ID,
            &serde_json::json!({"action_noise": 0.0, "corridor": null}),
        )
        .unwrap();
    assert_eq!(rollout(quiet.as_mut(), 3, 300), plain);
    // The noisy defaults fill the keys a config leaves out.
    let reg = Registry::builtin();
    assert_eq!(
        reg.get(HAZARD_NOISY_ID).unwrap().default_config()["action_noise"],
        0.3
    );
    let noisier = rollout(
        Registry::builtin()
            .make(HAZARD_NOISY_ID, &serde_json::json!({"max_steps": 100}))
            .unwrap()
            .as_mut(),
        3,
        300,
    );
    assert_ne!(noisier, plain);
}

#[test]
fn testbed_envs_batch_in_a_local_vec_env() {
    let reg = Registry::builtin();
    let mut v = reg.make_vec(BANDIT_ID, &Value::Null, 3).unwrap();
    let mut batch = crate::Batch::new(v.spec(), 3);
    v.reset(Some(0), &mut batch).unwrap();
    v.step(&[0.1, 0.5, 9.0], &mut batch).unwrap();
    assert_eq!(batch.rewards, [0.1, 0.5, 2.0]);
    assert_eq!(batch.has_final, [true; 3]);
    assert_eq!(batch.costs, [0.1f32 * 0.1, 0.25, 4.0]);
}

#[test]
fn hostile_sizes_and_values_are_refused_at_make_naming_the_key() {
    let reg = Registry::builtin();
    for (id, cfg, key) in [
        (
            HAZARD_ID,
            serde_json::json!({"lidar_bins": 1_u64 << 31}),
            "lidar_bins",
        ),
        (
            HAZARD_ID,
            serde_json::json!({"lidar_bins": 1_u64 << 63}),
            "lidar_bins",
        ),
        (HAZARD_ID, serde_json::json!({"arena": 1e300}), "arena"),
        (
            HAZARD_ID,
            serde_json::json!({"goal": [1e300, 0]}),
            "goal[0]",
        ),
        (
            HAZARD_ID,
            serde_json::json!({"start_noise": 1e300}),
            "start_noise",
        ),
        (HAZARD_ID, serde_json::json!({"max_turn": 0}), "max_turn"),
        (
            HAZARD_ID,
            serde_json::json!({"action_noise": -0.1}),
            "action_noise",
        ),
        (
            HAZARD_NOISY_ID,
            serde_json::json!({"action_noise": 1e300}),
            "action_noise",
        ),
        (
            HAZARD_NOISY_ID,
            serde_json::json!({"corridor": 0}),
            "corridor",
        ),
        (
            HAZARD_NOISY_ID,
            serde_json::json!({"corridor": f64::MAX}),
            "corridor",
        ),
        (
            HAZARD_ID,
            serde_json::json!({"safety_sigma": -0.1}),
            "safety_sigma",
        ),
        (HAZARD_ID, serde_json::json!({"safety_n": 0}), "safety_n"),
        (HAZARD_ID, serde_json::json!({"safety_n": 4.5}), "safety_n"),
        (
            HAZARD_NOISY_ID,
            serde_json::json!({"safety_k": 1e300}),
            "safety_k",
        ),
        (
            BANDIT_ID,
            serde_json::json!({"action_limit": 1e30}),
            "action_limit",
        ),
        (PENDULUM_ID, serde_json::json!({"g": 1e300}), "g"),
        (
            CARTPOLE_ID,
            serde_json::json!({"max_steps": 0}),
            "max_steps",
        ),
    ] {
        match reg.make(id, &cfg) {
            Err(EnvError::InvalidConfig { key: k, .. }) => assert_eq!(k, key, "{id} {cfg}"),
            Err(other) => panic!("{id} {cfg}: {other}"),
            Ok(_) => panic!("{id} accepted {cfg}"),
        }
    }
    // The largest accepted lidar is bounded.
    let e = reg
        .make(
            HAZARD_ID,
            &serde_json::json!({"lidar_bins": MAX_LIDAR_BINS}),
        )
        .unwrap();
    assert_eq!(e.spec().obs_dim(), 2 * MAX_LIDAR_BINS + 2);
}

#[test]
fn restore_refuses_non_finite_or_out_of_range_states_and_keeps_the_state() {
    for id in IDS {
        let mut env = make(id);
        let mut b = Bufs::new(env.spec());
        env.reset(Some(3), b.out()).unwrap();
        let before = env.snapshot();
        // The state's eight floats end the snapshot.
        let state_at = before.len() - 8 * STATE_LEN;
        for slot in 0..STATE_LEN {
            for v in [f64::NAN, f64::INFINITY, -1e300, 1e300] {
                let mut bytes = before.clone();
                let at = state_at + 8 * slot;
                bytes[at..at + 8].copy_from_slice(&v.to_le_bytes());
                assert!(
                    matches!(env.restore(&bytes), Err(EnvError::InvalidSnapshot(_))),
                    "{id}: state[{slot}] = {v} accepted"
                );
                assert_eq!(
                    env.snapshot(),
                    before,
                    "{id}: a refusal changed the instance"
                );
            }
        }
        // A step count past the limit.
        let steps_at = before.len() - 8 * STATE_LEN - 56 - 4;
        let mut bytes = before.clone();
        bytes[steps_at..steps_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(env.restore(&bytes).is_err(), "{id}");
        env.restore(&before).unwrap();
    }
}

#[test]
fn bitflip_flips_one_bit_per_action_and_ends_at_the_goal() {
    let mut env = BitFlipEnv::from_json(&json!({"n_bits": 4})).unwrap();
    let spec = env.spec().clone();
    assert_eq!(spec.obs_dim(), 12);
    assert_eq!(spec.max_episode_steps, Some(4));
    let layout = crate::GoalLayout::of(&spec.observation_space).unwrap();
    assert_eq!(
        (
            layout.achieved_goal,
            layout.desired_goal,
            layout.observation
        ),
        (0..4, 4..8, 8..12)
    );
    let mut b = Bufs::new(&spec);
    // Find a seed whose start is not already the goal, then flip the differing bits.
    let mut seed = 0;
    loop {
        env.reset(Some(seed), b.out()).unwrap();
        if b.obs[..4] != b.obs[4..8] && b.info[0] == 0.0 {
            break;
        }
        seed += 1;
    }
    assert_eq!(b.obs[..4], b.obs[8..12], "observation = achieved goal");
    let goal = b.obs[4..8].to_vec();
    let flips: Vec<usize> = (0..4).filter(|&i| b.obs[i] != goal[i]).collect();
    for (k, &i) in flips.iter().enumerate() {
        let r = env.step(&[i as f32], b.out()).unwrap();
        let last = k + 1 == flips.len();
        assert_eq!(b.obs[i], goal[i]);
        assert_eq!(
            (r.reward, r.terminated),
            (if last { 0.0 } else { -1.0 }, last)
        );
        assert_eq!(b.info[0], last as u8 as f32, "success flag");
    }
    // Away from the goal every step costs −1 until truncation at n steps.
    env.reset(Some(seed), b.out()).unwrap();
    let mut steps = 0;
    loop {
        let r = env.step(&[0.0], b.out()).unwrap();
        steps += 1;
        if r.terminated || r.truncated {
            assert!(r.truncated || b.obs[..4] == b.obs[4..8]);
            break;
        }
        assert_eq!(r.reward, -1.0);
    }
    assert!(steps <= 4);
}

#[test]
fn bitflip_compute_reward_is_sb3s_and_other_envs_refuse_it() {
    let env = BitFlipEnv::from_json(&Value::Null).unwrap();
    let (a, d) = ([1.0, 0.0, 1.0, 1.0], [1.0, 0.0, 1.0, 0.0]);
    let mut out = [9.0; 2];
    // 12 bits: two goals of 12 values each.
    let achieved: Vec<f32> = a.iter().cycle().take(24).copied().collect();
    let mut desired = achieved.clone();
    desired[12..16].copy_from_slice(&d);
    env.compute_reward(&achieved, &desired, &mut out).unwrap();
    assert_eq!(out, [0.0, -1.0]);
    assert!(env
        .compute_reward(&achieved[..23], &desired[..23], &mut out)
        .is_err());
    assert!(env
        .compute_reward(&achieved, &desired, &mut out[..1])
        .is_err());
    for id in [CARTPOLE_ID, HAZARD_ID] {
        let e = make(id)
            .compute_reward(&[0.0], &[0.0], &mut [0.0])
            .unwrap_err();
        assert!(e.to_string().contains("not a goal env"), "{e}");
    }
    for bad in [
        json!({"n_bits": 0}),
        json!({"n_bits": 49}),
        json!({"max_steps": 0}),
    ] {
        let e = BitFlipEnv::from_json(&bad).err().unwrap();
        assert!(matches!(e, EnvError::InvalidConfig { .. }), "{bad}: {e}");
    }
}
