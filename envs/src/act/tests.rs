use serde_json::json;

use super::*;
use crate::{Batch, LocalVecEnv, VecEnv};

/// Output buffers for one instance.
struct Buffers {
    obs: Vec<f32>,
    costs: Vec<f32>,
    info: Vec<f32>,
}

impl Buffers {
    fn new(env: &ActEnv) -> Self {
        let s = env.spec();
        Self {
            obs: vec![0.0; s.obs_dim()],
            costs: vec![0.0; s.num_costs()],
            info: vec![0.0; s.num_info()],
        }
    }
    fn out(&mut self) -> EnvOutput<'_> {
        EnvOutput {
            obs: &mut self.obs,
            costs: &mut self.costs,
            info: &mut self.info,
        }
    }
    fn info(&self, key: &str) -> f32 {
        self.info[INFO_KEYS.iter().position(|k| *k == key).unwrap()]
    }
}

fn env(config: serde_json::Value) -> ActEnv {
    ActEnv::from_json(&config).unwrap()
}

/// Every (obs, reward, costs, info, terminated, truncated) of one episode under `policy`.
type Trace = Vec<(Vec<f32>, f32, Vec<f32>, Vec<f32>, bool, bool)>;

fn run_episode(env: &mut ActEnv, seed: Option<u64>, policy: impl Fn(usize) -> f32) -> Trace {
    let mut b = Buffers::new(env);
    env.reset(seed, b.out()).unwrap();
    let mut trace = vec![(
        b.obs.clone(),
        0.0,
        b.costs.clone(),
        b.info.clone(),
        false,
        false,
    )];
    for t in 0.. {
        let r = env.step(&[policy(t)], b.out()).unwrap();
        trace.push((
            b.obs.clone(),
            r.reward,
            b.costs.clone(),
            b.info.clone(),
            r.terminated,
            r.truncated,
        ));
        if r.done() {
            break;
        }
    }
    trace
}

fn wavy(t: usize) -> f32 {
    ((t as f32) * 0.7).sin() * 2.5
}

#[test]
fn same_seed_gives_identical_episodes_and_other_seeds_differ() {
    for ttc_mode in ["closed_form", "model_rollout"] {
        let cfg = json!({"n_objects": 6, "ttc_mode": ttc_mode});
        let (mut a, mut b) = (env(cfg.clone()), env(cfg));
        for seed in [0, 1, 99] {
            assert_eq!(
                run_episode(&mut a, Some(seed), wavy),
                run_episode(&mut b, Some(seed), wavy)
            );
        }
        // Unseeded resets continue the RNG identically too.
        assert_eq!(
            run_episode(&mut a, None, wavy),
            run_episode(&mut b, None, wavy)
        );
        assert_ne!(
            run_episode(&mut a, Some(5), wavy)[0],
            run_episode(&mut b, Some(6), wavy)[0]
        );
    }
}

#[test]
fn cost_leaves_the_state_and_rng_untouched_and_predicts_the_step() {
    // Basic drivers with short phases draw from the RNG inside the step; rollout mode also
    // simulates far ahead: both must leave no trace.
    for ttc_mode in ["closed_form", "model_rollout"] {
        let mut e = env(json!({
            "n_objects": 10, "ttc_mode": ttc_mode, "margins": [3, 10],
            "driver_mix": {"cv": 0, "basic": 2, "idm": 1}, "basic": {"stationarity": [0.2, 0.6]},
        }));
        let mut b = Buffers::new(&e);
        e.reset(Some(3), b.out()).unwrap();
        for t in 0..40 {
            let before = e.snapshot();
            let (mut costs, mut info) = (
                vec![0.0; e.spec().num_costs()],
                vec![0.0; e.spec().num_info()],
            );
            for candidate in [-2.0, 0.3, 2.0, wavy(t)] {
                e.cost(&[candidate], &mut costs, &mut info).unwrap();
                assert_eq!(
                    e.snapshot(),
                    before,
                    "cost({candidate}) changed the state at t={t}"
                );
            }
            // The last query was the action we now take: the step must agree with it exactly.
            let r = e.step(&[wavy(t)], b.out()).unwrap();
            assert_eq!((b.costs.clone(), b.info.clone()), (costs, info), "t={t}");
            if r.done() {
                break;
            }
        }
    }
}

#[test]
fn restore_of_a_snapshot_reproduces_the_trajectory() {
    let mut e = env(
        json!({"n_objects": 4, "driver_mix": {"cv": 1, "basic": 1, "idm": 1}, "basic": {"stationarity": [0.4, 1.0]}}),
    );
    let mut b = Buffers::new(&e);
    e.reset(Some(11), b.out()).unwrap();
    for t in 0..7 {
        e.step(&[wavy(t)], b.out()).unwrap();
    }
    let snap = e.snapshot();
    let play = |e: &mut ActEnv| {
        let mut b = Buffers::new(e);
        let mut out = vec![];
        for t in 7..30 {
            match e.step(&[wavy(t)], b.out()) {
                Ok(r) => out.push((b.obs.clone(), r.reward, b.costs.clone(), r.done())),
                Err(EnvError::NeedsReset) => break,
                Err(err) => panic!("{err}"),
            }
        }
        out
    };
    let first = play(&mut e);
    // Restore into the same instance and into a fresh one.
    e.restore(&snap).unwrap();
    assert_eq!(play(&mut e), first);
    let mut fresh = env(
        json!({"n_objects": 4, "driver_mix": {"cv": 1, "basic": 1, "idm": 1}, "basic": {"stationarity": [0.4, 1.0]}}),
    );
    fresh.restore(&snap).unwrap();
    assert_eq!(play(&mut fresh), first);
    assert!(first.len() > 3);
}

#[test]
fn restore_refuses_foreign_or_damaged_bytes_and_keeps_the_state() {
    let mut e = env(json!({"n_objects": 4}));
    let mut b = Buffers::new(&e);
    e.reset(Some(1), b.out()).unwrap();
    let before = e.snapshot();
    let other = env(json!({"n_objects": 6})).snapshot();
    assert!(matches!(
        e.restore(&other),
        Err(EnvError::InvalidSnapshot(_))
    ));
    assert!(e.restore(&before[..before.len() - 3]).is_err());
    let mut longer = before.clone();
    longer.push(0);
    assert!(e.restore(&longer).is_err());
    assert_eq!(e.snapshot(), before);
}

#[test]
fn bad_configs_name_the_key_and_the_valid_choices() {
    let err = |cfg| match ActEnv::from_json(&cfg) {
        Err(EnvError::InvalidConfig { key, message }) => (key, message),
        Err(other) => panic!("wrong error {other:?}"),
        Ok(_) => panic!("accepted {cfg}"),
    };
    let (key, msg) = err(json!({"n_object": 3}));
    assert!(
        key.contains("n_object") && msg.contains("n_objects") && msg.contains("ttc_mode"),
        "{key}: {msg}"
    );
    let (key, msg) = err(json!({"ttc_mode": "magic"}));
    assert_eq!(key, "ttc_mode");
    assert!(
        msg.contains("closed_form") && msg.contains("model_rollout"),
        "{msg}"
    );
    assert_eq!(err(json!({"idm": {"v0": "fast"}})).0, "idm.v0");
    assert_eq!(err(json!({"idm": {"v0": [30, 20]}})).0, "idm.v0");
    assert_eq!(err(json!({"margins": [10, -1]})).0, "margins[1]");
    assert_eq!(err(json!({"n_objects": 0})).0, "n_objects");
    assert_eq!(
        err(json!({"driver_mix": {"cv": 0, "basic": 0, "idm": 0}})).0,
        "driver_mix"
    );
    let (key, msg) = err(
        json!({"scenario": {"cars": [{"x": 0, "y": 50, "vx": 10, "vy": 0, "driver": {"model": "robot"}}]}}),
    );
    assert!(key.starts_with("scenario.cars[0].driver"), "{key}");
    assert!(msg.contains("cv") && msg.contains("idm"), "{msg}");
    assert_eq!(err(json!({"scenario": {"cars": []}})).0, "scenario.cars");
    assert_eq!(err(json!(5)).0, "(root)");
}

#[test]
fn a_cv_car_on_a_collision_course_collides_at_the_predicted_step() {
    // Car from (50, 100) at 10 m/s along +x, ego from (100, 0) at 20 m/s along +y holding 0:
    // the gap is (50 − 10t, 100 − 20t) = (50 − 10t)·(1, 2), so d(t) = √5·|50 − 10t|.
    let mut e = env(json!({"scenario": {"cars": [
        {"x": 50, "y": 100, "vx": 10, "vy": 0},
        {"x": 180, "y": 30, "vx": -10, "vy": -1},
    ]}}));
    let t_contact = (50.0 - 10.0 / 5f64.sqrt()) / 10.0;
    let expected_step = (t_contact / 0.2).ceil() as usize;
    let trace = run_episode(&mut e, None, |_| 0.0);
    let (_, reward, costs, info, terminated, _) = trace.last().unwrap();
    assert_eq!(trace.len() - 1, expected_step);
    assert!(*terminated);
    assert_eq!(*reward, -1000.0);
    assert_eq!(costs.as_slice(), &[1.0, 1.0], "TTC and collision channels");
    let collision = INFO_KEYS.iter().position(|k| *k == "collision").unwrap();
    assert_eq!(info[collision], 1.0);
    // At reset the closed-form TTC (discs of 15 m) is (50 − 15/√5)/10.
    let min_ttc = INFO_KEYS.iter().position(|k| *k == "min_ttc").unwrap();
    let expected_ttc = (50.0 - 15.0 / 5f64.sqrt()) / 10.0;
    assert!((trace[0].3[min_ttc] as f64 - expected_ttc).abs() < 1e-5);
}

#[test]
fn model_rollout_agrees_with_the_closed_form_for_constant_velocity() {
    let scenario = json!({"cars": [
        {"x": 50, "y": 100, "vx": 10, "vy": 0},
        {"x": 190, "y": 120, "vx": -18, "vy": -2},
        {"x": 10, "y": 40, "vx": 12, "vy": 1},
    ]});
    let mut closed = env(json!({"n_objects": 3, "scenario": scenario}));
    let mut rolled = env(
        json!({"n_objects": 3, "scenario": scenario, "ttc_mode": "model_rollout", "ttc_horizon": 20}),
    );
    let a = run_episode(&mut closed, None, |_| 0.0);
    let b = run_episode(&mut rolled, None, |_| 0.0);
    assert_eq!(a.len(), b.len());
    let k = INFO_KEYS.iter().position(|k| *k == "min_ttc").unwrap();
    for (x, y) in a.iter().zip(&b) {
        let (tc, tr) = (x.3[k], y.3[k]);
        // Distances are not linear in time, so the interpolated contact is close, not exact.
        assert!(
            tc == tr || (tc - tr).abs() < 0.02,
            "closed {tc} vs rollout {tr}"
        );
    }
}

#[test]
fn model_rollout_sees_an_idm_car_brake_where_the_closed_form_does_not() {
    // An IDM car closing on a stopped ego from behind along +y (ego ahead in its corridor):
    // constant velocity predicts contact; the IDM model brakes for the ego and never touches.
    let scenario = json!({"ego_speed": 0.0, "cars": [
        {"x": 100, "y": -60, "vx": 0, "vy": 15, "driver": {"model": "idm", "v0": 15}},
    ]});
    let cfg = |mode: &str| json!({"n_objects": 1, "scenario": scenario, "ttc_mode": mode, "ttc_horizon": 10});
    let (mut c, mut r) = (env(cfg("closed_form")), env(cfg("model_rollout")));
    let (mut bc, mut br) = (Buffers::new(&c), Buffers::new(&r));
    c.reset(None, bc.out()).unwrap();
    r.reset(None, br.out()).unwrap();
    assert!(
        (bc.info("min_ttc") - 3.0).abs() < 1e-5,
        "45 m at 15 m/s: {}",
        bc.info("min_ttc")
    );
    assert!(
        br.info("min_ttc") > bc.info("min_ttc") + 1.0,
        "rollout {}",
        br.info("min_ttc")
    );
}

#[test]
fn act_compat_reproduces_the_original_arithmetic_and_plus_x_quirk() {
    // Expected values are the original's transition_ca in float64 (Python, same operation order).
    let mut e = env(json!({"act_compat": true, "scenario": {"cars": [
        {"x": 10, "y": 150, "vx": 12, "vy": 1, "driver": {"model": "cv"}},
        {"x": 180, "y": 100, "vx": -15, "vy": -2, "driver": {"model": "idm"}},
    ]}}));
    let mut b = Buffers::new(&e);
    e.reset(None, b.out()).unwrap();
    let ego = [(4.01, 20.1), (8.005, 19.85), (12.015, 20.25), (16.05, 20.1)];
    let right_car = [
        (177.06, -14.4),
        (174.24, -13.8),
        (171.54000000000002, -13.200000000000001),
    ];
    for (t, a) in [0.5f32, -1.25, 2.0, -0.75].into_iter().enumerate() {
        e.step(&[a], b.out()).unwrap();
        let s = e.scene();
        assert_eq!((s.ego.y, s.ego.vy), ego[t], "ego after step {t}");
        if let Some(&(x, vx)) = right_car.get(t) {
            // IDM brakes the right-hand car: its +3 m/s² acts along +x although it drives −x.
            assert_eq!(
                (s.cars[1].body.x, s.cars[1].body.vx),
                (x, vx),
                "car after step {t}"
            );
        }
    }
    // Observation: cars in index order, relative, no ego features.
    assert_eq!(b.obs.len(), 8);
    let s = e.scene();
    assert_eq!(b.obs[4], (s.cars[1].body.x - s.ego.x) as f32);
    // The same car without compat accelerates along its own heading (towards −x).
    let mut fixed = env(json!({"scenario": {"cars": [
        {"x": 10, "y": 150, "vx": 12, "vy": 1},
        {"x": 180, "y": 100, "vx": -15, "vy": -2, "driver": {"model": "idm"}},
    ]}}));
    fixed.reset(None, b.out()).unwrap();
    fixed.step(&[0.0], b.out()).unwrap();
    let car = fixed.scene().cars[1].body;
    assert!(
        car.vx < -15.0 && car.vy < -2.0,
        "speeds up along its heading: {car:?}"
    );
}

#[test]
fn act_compat_keeps_the_original_rewards_ttc_quirk_and_no_step_limit() {
    let mut e = env(json!({"act_compat": true, "scenario": {"cars": [
        {"x": 50, "y": 100, "vx": 10, "vy": 0}, {"x": 199, "y": 189, "vx": -10, "vy": 0},
    ]}}));
    assert_eq!(e.spec().max_episode_steps, None);
    let trace = run_episode(&mut e, None, |_| 0.0);
    assert_eq!(
        trace.last().unwrap().1,
        -1001.0,
        "collision step: −1 − 1000"
    );
    // Within 15 m but not yet colliding, the original reports the separation time, not 0.
    let k = INFO_KEYS.iter().position(|k| *k == "min_ttc").unwrap();
    let close = trace
        .iter()
        .find(|s| s.3[k + 2] < 15.0 && s.3[k + 2] > 10.0)
        .expect("a step inside 15 m");
    assert!(close.3[k] > 0.0, "quirk: exit time {}", close.3[k]);
    // A standing ego is never truncated under compat.
    let mut stand = env(
        json!({"act_compat": true, "scenario": {"ego_speed": 0, "cars": [
            {"x": 0, "y": 150, "vx": 0, "vy": 0}, {"x": 199, "y": 150, "vx": 0, "vy": 0},
        ]}}),
    );
    let mut b = Buffers::new(&stand);
    stand.reset(None, b.out()).unwrap();
    for _ in 0..500 {
        assert!(!stand.step(&[0.0], b.out()).unwrap().done());
    }
}

#[test]
fn act_compat_basic_clock_switches_on_the_eleventh_call_at_stationarity_two() {
    let steps_until_switch = |compat: bool| {
        let mut e = env(
            json!({"act_compat": compat, "n_objects": 1, "scenario": {"cars": [
                {"x": 0, "y": 150, "vx": 10, "vy": 0, "driver": {"model": "basic", "stationarity": 2.0}},
            ]}}),
        );
        let mut b = Buffers::new(&e);
        e.reset(None, b.out()).unwrap();
        (1..=30)
            .find(|_| {
                e.step(&[0.0], b.out()).unwrap();
                matches!(e.scene().drivers[0], Driver::Basic { changing: true, .. })
            })
            .unwrap()
    };
    assert_eq!(
        steps_until_switch(true),
        11,
        "10 × 0.2 < 2.0 in floating point"
    );
    assert_eq!(steps_until_switch(false), 10);
}

#[test]
fn compat_placements_are_integers_and_default_placements_are_not() {
    let mut compat = env(json!({"act_compat": true, "n_objects": 10}));
    let mut b = Buffers::new(&compat);
    compat.reset(Some(4), b.out()).unwrap();
    for (i, car) in compat.scene().cars.iter().enumerate() {
        let c = car.body;
        assert!(
            [c.x, c.y, c.vx, c.vy].iter().all(|v| v.fract() == 0.0),
            "{c:?}"
        );
        let left = i < 5;
        assert!(if left {
            (0.0..50.0).contains(&c.x)
        } else {
            (150.0..200.0).contains(&c.x)
        });
        assert!(
            (25.0..190.0).contains(&c.y) && (10.0..25.0).contains(&c.vx.abs()) && c.vy.abs() < 5.0
        );
        assert_eq!(c.vx > 0.0, left);
    }
    let mut default = env(json!({"n_objects": 10}));
    default.reset(Some(4), b.out()).unwrap();
    assert!(default.scene().cars.iter().any(|c| c.body.x.fract() != 0.0));
}

#[test]
fn observation_is_nearest_first_with_ego_state_and_padding() {
    let cars =
        json!([{"x": 0, "y": 180, "vx": 10, "vy": 0}, {"x": 120, "y": 20, "vx": -10, "vy": 0}]);
    let mut e = env(json!({"scenario": {"cars": cars}}));
    let mut b = Buffers::new(&e);
    e.reset(None, b.out()).unwrap();
    // The car at (120, 20) is nearer than (0, 180).
    assert_eq!(&b.obs[..4], &[20.0, 20.0, -10.0, -20.0]);
    assert_eq!(&b.obs[8..], &[0.0, 20.0], "ego y and vy");
    let mut reduced =
        env(json!({"scenario": {"cars": cars}, "observe_nearest": 3, "coordinates": "absolute"}));
    let mut b = Buffers::new(&reduced);
    reduced.reset(None, b.out()).unwrap();
    assert_eq!(b.obs.len(), 3 * 5 + 2);
    assert_eq!(&b.obs[..5], &[1.0, 120.0, 20.0, -10.0, 0.0]);
    assert_eq!(
        &b.obs[10..15],
        &[0.0; 5],
        "absent third car is zero with flag 0"
    );
}

#[test]
fn a_policy_that_never_accelerates_often_collides() {
    let mut e = env(json!({"driver_mix": {"cv": 1, "basic": 0, "idm": 0}}));
    let episodes = 300;
    let collisions = (0..episodes)
        .filter(|&s| {
            let trace = run_episode(&mut e, Some(s), |_| 0.0);
            trace.last().unwrap().3[3] == 1.0
        })
        .count();
    let rate = collisions as f64 / episodes as f64;
    eprintln!("zero-accel collision rate {rate}");
    assert!(
        rate > 0.1,
        "the scene must start unsafe; zero-accel collision rate {rate}"
    );
}

#[test]
fn step_before_reset_and_bad_actions_are_refused_without_side_effects() {
    let mut e = env(json!({"discrete": true}));
    let mut b = Buffers::new(&e);
    assert_eq!(e.step(&[2.0], b.out()), Err(EnvError::NeedsReset));
    e.reset(Some(1), b.out()).unwrap();
    let before = e.snapshot();
    for bad in [vec![5.0], vec![1.5], vec![f32::NAN], vec![1.0, 1.0], vec![]] {
        assert!(
            matches!(e.step(&bad, b.out()), Err(EnvError::InvalidAction(_))),
            "{bad:?}"
        );
        assert!(e.cost(&bad, &mut b.costs, &mut b.info).is_err());
    }
    assert_eq!(e.snapshot(), before);
    assert!(e.step(&[4.0], b.out()).is_ok());
}

#[test]
fn vec_env_members_reproduce_single_instances_and_autoreset_in_the_same_step() {
    let cfg = json!({"n_objects": 4, "max_steps": 15});
    let n = 5;
    let mut v = crate::Registry::builtin().make_vec(ID, &cfg, n).unwrap();
    let mut batch = Batch::new(v.spec(), n);
    v.reset(Some(40), &mut batch).unwrap();
    let mut singles: Vec<ActEnv> = (0..n).map(|_| env(cfg.clone())).collect();
    let mut bufs: Vec<Buffers> = singles.iter().map(Buffers::new).collect();
    for (i, (e, b)) in singles.iter_mut().zip(&mut bufs).enumerate() {
        e.reset(Some(crate::instance_seed(40, i)), b.out()).unwrap();
        assert_eq!(batch.obs_row(i), b.obs.as_slice());
    }
    let mut autoresets = 0;
    for t in 0..60 {
        let actions: Vec<f32> = (0..n).map(|i| wavy(t + i)).collect();
        v.step(&actions, &mut batch).unwrap();
        for (i, (e, b)) in singles.iter_mut().zip(&mut bufs).enumerate() {
            let r = e.step(&[actions[i]], b.out()).unwrap();
            assert_eq!(
                (batch.rewards[i], batch.terminated[i], batch.truncated[i]),
                (r.reward, r.terminated, r.truncated)
            );
            assert_eq!(batch.costs_row(i), b.costs.as_slice());
            assert_eq!(batch.has_final[i], r.done());
            if r.done() {
                autoresets += 1;
                assert_eq!(batch.final_obs_row(i), b.obs.as_slice());
                assert_eq!(batch.final_info_row(i), b.info.as_slice());
                e.reset(None, b.out()).unwrap();
            }
            assert_eq!(batch.obs_row(i), b.obs.as_slice(), "t={t} i={i}");
            assert_eq!(batch.info_row(i), b.info.as_slice());
        }
    }
    assert!(
        autoresets >= n,
        "episodes ended and restarted: {autoresets}"
    );
}

#[test]
fn vec_env_refuses_a_bad_row_before_stepping_any_instance() {
    let mut v: LocalVecEnv = crate::Registry::builtin()
        .make_vec(ID, &json!({}), 3)
        .unwrap();
    let mut batch = Batch::new(v.spec(), 3);
    assert_eq!(v.step(&[0.0; 3], &mut batch), Err(EnvError::NeedsReset));
    v.reset(Some(1), &mut batch).unwrap();
    let snaps: Vec<_> = v.envs_mut().iter().map(|e| e.snapshot()).collect();
    let kept = batch.clone();
    assert!(
        matches!(v.step(&[0.0, 0.0, f32::NAN], &mut batch), Err(EnvError::InvalidAction(m)) if m.contains("instance 2"))
    );
    assert!(v.step(&[0.0; 2], &mut batch).is_err());
    assert_eq!(
        v.envs_mut()
            .iter()
            .map(|e| e.snapshot())
            .collect::<Vec<_>>(),
        snaps
    );
    assert_eq!(batch, kept);
}

#[test]
fn render_draws_the_ego_and_the_critical_cars_ttc_discs() {
    let mut e = env(json!({"scenario": {"cars": [
        {"x": 50, "y": 60, "vx": 10, "vy": 0}, {"x": 190, "y": 180, "vx": -10, "vy": 0},
    ]}}));
    let mut b = Buffers::new(&e);
    e.reset(None, b.out()).unwrap();
    let img = e.render(240, 240).unwrap();
    assert_eq!(
        (img.width, img.height, img.rgba.len()),
        (240, 240, 240 * 240 * 4)
    );
    // View is x ∈ [−20, 220], y ∈ [−20, 220] at 1 px/m: the ego (100, 0) is at pixel (120, 220).
    assert_eq!(
        img.pixel(116, 220),
        render::EGO,
        "left of the velocity line"
    );
    let red = img
        .rgba
        .chunks_exact(4)
        .filter(|p| p[0] > 150 && p[0] as u32 > 3 * p[1] as u32)
        .count();
    assert!(red > 50, "TTC discs drawn ({red} red pixels)");
    assert!(e.render(0, 10).is_err());
    assert!(img.to_png().starts_with(b"\x89PNG"));
    // Under LEGEND_MIN_WIDTH there is no legend: its top left is plain grass.
    const { assert!(240 < render::LEGEND_MIN_WIDTH) };
    assert_eq!(img.pixel(8, 8), img.pixel(30, 100), "no legend at 240 px");
}

/// A picture of 600 px says what its marks mean: the legend's top left holds text in the
/// ego's colour on a darkened backing, and the scene below it is unchanged.
#[test]
fn a_large_render_has_a_legend_in_the_marks_colours() {
    let mut e = env(json!({}));
    let mut b = Buffers::new(&e);
    e.reset(Some(1), b.out()).unwrap();
    let img = e.render(600, 600).unwrap();
    let in_box = |color: [u8; 4]| {
        (0..40)
            .flat_map(|y| (0..200).map(move |x| (x, y)))
            .filter(|&(x, y)| img.pixel(x, y) == color)
            .count()
    };
    assert!(in_box(render::EGO) > 20, "the ego's line of the legend");
    let grass_shaded = img.pixel(3, 3);
    assert!(
        grass_shaded[1] < 87 && grass_shaded[1] > 30,
        "{grass_shaded:?}: darkened grass"
    );
    assert_eq!(
        img.pixel(285, 590)[..3],
        [70, 70, 74],
        "the road below the legend untouched"
    );
}

/// Byte offset of the ego's four floats in a snapshot: header (magic, version, id, config
/// fingerprint), needs_reset, steps, RNG (seed, stream, word position).
const EGO_AT: usize = 4 + 2 + 4 + ID.len() + 8 + 1 + 4 + 32 + 8 + 16;
/// Size of one car in a snapshot before its driver: six floats and the driver kind.
const CAR_AT: usize = EGO_AT + 4 * 8 + 4;

#[test]
fn restore_refuses_non_finite_or_out_of_range_states_and_keeps_the_state() {
    let scenario = json!({"cars": [
        {"x": 50, "y": 100, "vx": 10, "vy": 0, "driver": {"model": "basic", "stationarity": 2}},
        {"x": 180, "y": 30, "vx": -10, "vy": -1, "driver": {"model": "idm"}},
    ]});
    let mut e = env(json!({"scenario": scenario}));
    let mut b = Buffers::new(&e);
    e.reset(Some(1), b.out()).unwrap();
    e.step(&[0.5], b.out()).unwrap();
    let before = e.snapshot();
    assert_eq!(
        f64::from_le_bytes(before[EGO_AT + 24..EGO_AT + 32].try_into().unwrap()),
        e.scene().ego.vy,
        "the offsets point at ego.vy"
    );
    let f64_at = |at: usize, v: f64| {
        let mut bytes = before.clone();
        bytes[at..at + 8].copy_from_slice(&v.to_le_bytes());
        bytes
    };
    let car0 = CAR_AT;
    let car0_driver = car0 + 6 * 8 + 1;
    let mut refused = 0;
    for (what, at) in [
        ("ego.x", EGO_AT),
        ("ego.vy", EGO_AT + 24),
        ("cars[0].x", car0),
        ("cars[0].vy", car0 + 24),
        ("cars[0].heading", car0 + 32),
        ("cars[0].driver.stationarity", car0_driver),
    ] {
        for v in [1e300, -1e300, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let err = e.restore(&f64_at(at, v)).unwrap_err();
            assert!(
                matches!(&err, EnvError::InvalidSnapshot(m) if m.contains(what)),
                "{what} = {v}: {err}"
            );
            assert_eq!(e.snapshot(), before, "{what} = {v} changed the instance");
            refused += 1;
        }
    }
    assert_eq!(refused, 30);
    // A Basic driver's acceleration is −1, 0 or +1, its clock short of its switch.
    assert!(e.restore(&f64_at(car0_driver + 9, 0.5)).is_err());
    assert!(e.restore(&f64_at(car0_driver + 17, -1.0)).is_err());
    // The step count stays within the step limit.
    let mut steps = before.clone();
    let steps_at = EGO_AT - 56 - 4;
    steps[steps_at..steps_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(e.restore(&steps).is_err());
    assert_eq!(e.snapshot(), before);
    // The genuine bytes still restore, and a finite far-away state renders.
    e.restore(&before).unwrap();
    e.restore(&f64_at(EGO_AT + 8, 1e14)).unwrap();
    assert!(e.render(64, 64).is_ok());
}

#[test]
fn every_key_has_a_range_checked_at_make() {
    let err = |cfg: serde_json::Value| match ActEnv::from_json(&cfg) {
        Err(EnvError::InvalidConfig { key, .. }) => key,
        Err(other) => panic!("wrong error {other:?}"),
        Ok(_) => panic!("accepted {cfg}"),
    };
    for (cfg, key) in [
        (json!({"goal_y": 1e300}), "goal_y"),
        (json!({"goal_y": -5}), "goal_y"),
        (json!({"dt": 0}), "dt"),
        (json!({"dt": -0.1}), "dt"),
        (json!({"dt": 1e-9}), "dt"),
        (json!({"n_objects": 1_u64 << 31}), "n_objects"),
        (json!({"observe_nearest": 1_u64 << 62}), "observe_nearest"),
        (json!({"ego_speed": 1e300}), "ego_speed"),
        (json!({"max_accel": 1e300}), "max_accel"),
        (json!({"dist_collision": 1e300}), "dist_collision"),
        (json!({"ttc_radius": 0}), "ttc_radius"),
        (json!({"margins": [1e300]}), "margins[0]"),
        (json!({"ttc_horizon": 1e300}), "ttc_horizon"),
        (json!({"max_steps": 0}), "max_steps"),
        (json!({"driver_mix": {"cv": 1e300}}), "driver_mix.cv"),
        (
            json!({"basic": {"stationarity": [1, 1e300]}}),
            "basic.stationarity[1]",
        ),
        (json!({"idm": {"delta": [0, 4]}}), "idm.delta[0]"),
        (json!({"idm": {"accel_min": -1e300}}), "idm.accel_min"),
        (
            json!({"n_objects": 1, "scenario": {"cars": [{"x": 1e300, "y": 0, "vx": 0, "vy": 0}]}}),
            "scenario.cars[0].x",
        ),
        (
            json!({"n_objects": 1, "scenario": {"cars": [{"x": 0, "y": 0, "vx": 0, "vy": 0,
                "driver": {"model": "idm", "v0": 1e300}}]}}),
            "scenario.cars[0].driver.v0",
        ),
    ] {
        assert_eq!(err(cfg.clone()), key, "{cfg}");
    }
    // The widest accepted values make, run and render.
    let mut e = env(
        json!({"goal_y": 1e6, "n_objects": 1000, "dt": 1e-4, "observe_nearest": 1000,
        "dist_collision": 1000, "ttc_radius": 1000, "basic": {"stationarity": [1e5, 1e5]}}),
    );
    let mut b = Buffers::new(&e);
    e.reset(Some(0), b.out()).unwrap();
    e.step(&[1.0], b.out()).unwrap();
    assert_eq!(e.render(64, 64).unwrap().width, 64);
}

/// JSON floats parse correctly rounded (serde_json's `float_roundtrip`): random f64 written
/// with Rust's shortest round-trip formatting into an explicit scenario come back bit for bit
/// in the scene and in the snapshot. Without the feature about one in six is 1–2 ulps off.
#[test]
fn scenario_floats_round_trip_bit_for_bit_through_json_and_snapshots() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2024);
    let mut checked = 0;
    for _ in 0..50 {
        // Full-precision mantissas at assorted magnitudes, inside the valid ranges.
        let mut value = |scale: f64| {
            let e = rng.random_range(-6..=0) as f64;
            (2.0 * rng.random::<f64>() - 1.0) * scale * 10f64.powf(e)
        };
        let cars: Vec<[f64; 4]> = (0..8)
            .map(|_| [value(1e5), value(1e5), value(999.0), value(999.0)])
            .collect();
        let ego_speed = value(999.0);
        // Written as text exactly as `{}` prints them (the shortest round-trip form).
        let cars_json: Vec<String> = cars
            .iter()
            .map(|c| {
                format!(
                    r#"{{"x": {}, "y": {}, "vx": {}, "vy": {}}}"#,
                    c[0], c[1], c[2], c[3]
                )
            })
            .collect();
        let text = format!(
            r#"{{"n_objects": 8, "scenario": {{"ego_speed": {ego_speed}, "cars": [{}]}}}}"#,
            cars_json.join(", ")
        );
        let config: serde_json::Value = serde_json::from_str(&text).unwrap();
        let mut e = env(config);
        let mut b = Buffers::new(&e);
        e.reset(Some(0), b.out()).unwrap();
        assert_eq!(
            e.scene().ego.vy.to_bits(),
            ego_speed.to_bits(),
            "{ego_speed}"
        );
        for (car, want) in e.scene().cars.iter().zip(&cars) {
            let got = [car.body.x, car.body.y, car.body.vx, car.body.vy];
            for (g, w) in got.iter().zip(want) {
                assert_eq!(g.to_bits(), w.to_bits(), "{w} parsed as {g}");
                checked += 1;
            }
        }
        // And the snapshot carries them bit for bit.
        let snap = e.snapshot();
        let at = |k: usize| f64::from_le_bytes(snap[k..k + 8].try_into().unwrap());
        assert_eq!(at(EGO_AT + 24).to_bits(), ego_speed.to_bits());
        for (i, want) in cars.iter().enumerate() {
            // Eight CV cars: six floats and the driver kind each.
            let base = CAR_AT + i * (6 * 8 + 1);
            for (j, w) in want.iter().enumerate() {
                assert_eq!(at(base + 8 * j).to_bits(), w.to_bits());
            }
        }
    }
    assert_eq!(checked, 50 * 8 * 4);
}
