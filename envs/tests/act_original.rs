//! `act-v0` with `act_compat: true` against rollouts of the original ACT gym
//! (PhilippeW83440/CS234_Project @ 3e15edc, `gym-act/gym_act/envs/act_env.py`), recorded by
//! `data/gen_act_original_traces.py` with Python 3.11, numpy 1.23.5 and gym 0.9.1.
//!
//! Every case starts from an explicit integer initial state (ego (100, 0, 0, v), cars as the
//! original samples them, CV or IDM drivers) and replays float64 actions that are exact in f32.
//! Per step the replay checks, against the original:
//! - the full state (ego and every car: x, y, vx, vy) bit for bit;
//! - the reward (exact as f32), the done flag, and no truncation;
//! - `min_ttc` (f32, ∞ where the original says ∞) and `min_ttc_car`, and the f64 min TTC that
//!   `ttc_original` gives on our state;
//! - `min_distance`, the collision / success / backward flags and the observation.
//!
//! Floats in the JSON are Python `repr` strings, parsed here with the correctly rounded
//! `str::parse::<f64>`, so the recorded bits arrive intact (serde_json's default number parser is
//! not guaranteed correctly rounded).

use hardline_envs::act::{ttc_original, ActEnv, INFO_KEYS};
use hardline_envs::{Env, EnvOutput};
use serde_json::{json, Value};

const TRACES: &str = include_str!("data/act_original_traces.json");

/// The original's `**2` is libm `pow(x, 2.0)`, which differs from `x*x` (what we compute) by
/// 1 ULP in rare cases. The TTC and the centre distance are derived from such squares, so their
/// f64 values are compared with this relative tolerance; positions and velocities are compared
/// bit for bit.
const DERIVED_REL_TOL: f64 = 1e-12;

fn num(v: &Value) -> f64 {
    let s = v.as_str().expect("floats are stored as repr strings");
    s.parse().unwrap_or_else(|e| panic!("bad float {s:?}: {e}"))
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(num).collect()
}

fn info(info: &[f32], key: &str) -> f32 {
    info[INFO_KEYS.iter().position(|k| *k == key).unwrap()]
}

fn state_of(env: &ActEnv) -> Vec<f64> {
    let s = env.scene();
    let e = s.ego;
    let mut v = vec![e.x, e.y, e.vx, e.vy];
    for car in &s.cars {
        let b = car.body;
        v.extend([b.x, b.y, b.vx, b.vy]);
    }
    v
}

fn close(ours: f64, theirs: f64) -> bool {
    ours == theirs || (ours - theirs).abs() <= DERIVED_REL_TOL * theirs.abs()
}

/// Our f64 min TTC (strict `<` from ∞, as `get_smallest_TTC`) and min centre distance.
fn derived(env: &ActEnv) -> (f64, i32, f64) {
    let s = env.scene();
    let e = s.ego;
    let (mut ttc, mut car, mut dist) = (f64::INFINITY, -1, f64::INFINITY);
    for (i, c) in s.cars.iter().enumerate() {
        let b = c.body;
        let t = ttc_original((b.x - e.x, b.y - e.y), (b.vx - e.vx, b.vy - e.vy), 15.0);
        if t < ttc {
            (ttc, car) = (t, i as i32);
        }
        dist = dist.min(e.distance(&b));
    }
    (ttc, car, dist)
}

#[derive(Default)]
struct Coverage {
    steps: usize,
    collision: usize,
    goal: usize,
    backward: usize,
    capped: usize,
    overlap_steps: usize,
    infinite_ttc_steps: usize,
    shaped_steps: usize,
    ttc_bitwise: usize,
    dist_bitwise: usize,
}

fn replay(case: &Value, cov: &mut Coverage) {
    let name = case["name"].as_str().unwrap();
    let n = case["nobjs"].as_u64().unwrap() as usize;
    let driver = case["driver"].as_str().unwrap();
    let shaping = case["reward_shaping"].as_bool().unwrap();
    let cars: Vec<Value> = case["cars"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let c = nums(c);
            json!({"x": c[0], "y": c[1], "vx": c[2], "vy": c[3], "driver": {"model": driver}})
        })
        .collect();
    let config = json!({
        "act_compat": true,
        "n_objects": n,
        "reward_shaping": shaping,
        "scenario": {"ego_speed": num(&case["ego_speed"]), "cars": cars},
    });
    let mut env = ActEnv::from_json(&config).unwrap();
    let spec = env.spec().clone();
    let (mut obs, mut costs, mut inf) = (
        vec![0.0; spec.obs_dim()],
        vec![0.0; spec.num_costs()],
        vec![0.0; spec.num_info()],
    );
    macro_rules! out {
        () => {
            EnvOutput {
                obs: &mut obs,
                costs: &mut costs,
                info: &mut inf,
            }
        };
    }
    env.reset(None, out!()).unwrap();
    let init = nums(&case["init"]);
    let ours = state_of(&env);
    assert_eq!(ours.len(), init.len(), "{name}: state length");
    for (i, (a, b)) in ours.iter().zip(&init).enumerate() {
        assert_eq!(
            a.to_bits(),
            b.to_bits(),
            "{name}: initial s[{i}]: {a} vs {b}"
        );
    }

    let actions = case["actions_quarters"].as_array().unwrap();
    let steps = case["steps"].as_array().unwrap();
    assert_eq!(actions.len(), steps.len(), "{name}");
    for (t, (k, rec)) in actions.iter().zip(steps).enumerate() {
        let a = k.as_i64().unwrap() as f32 / 4.0;
        let r = env.step(&[a], out!()).unwrap();
        let at = format!("{name} step {t} (action {a})");

        let s = nums(&rec["s"]);
        let ours = state_of(&env);
        for (i, (x, y)) in ours.iter().zip(&s).enumerate() {
            assert_eq!(
                x.to_bits(),
                y.to_bits(),
                "{at}: s[{i}] is {x:e}, the original's {y:e}"
            );
        }

        let (reward, done) = (num(&rec["r"]), rec["done"].as_bool().unwrap());
        assert_eq!(r.reward, reward as f32, "{at}: reward");
        assert_eq!(r.terminated, done, "{at}: done");
        assert!(!r.truncated, "{at}: act_compat never truncates");

        let (ttc, ttc_car) = (num(&rec["ttc"]), rec["ttc_car"].as_i64().unwrap());
        assert_eq!(info(&inf, "min_ttc"), ttc as f32, "{at}: min_ttc ({ttc})");
        assert_eq!(
            info(&inf, "min_ttc_car"),
            ttc_car as f32,
            "{at}: min_ttc_car"
        );
        let dist = num(&rec["dist"]);
        assert_eq!(
            info(&inf, "min_distance"),
            dist as f32,
            "{at}: min_distance"
        );
        let (our_ttc, our_car, our_dist) = derived(&env);
        assert!(close(our_ttc, ttc), "{at}: f64 TTC {our_ttc:e} vs {ttc:e}");
        assert_eq!(our_car as i64, ttc_car, "{at}: TTC car");
        assert!(
            close(our_dist, dist),
            "{at}: f64 distance {our_dist:e} vs {dist:e}"
        );
        cov.ttc_bitwise += (our_ttc.to_bits() == ttc.to_bits()) as usize;
        cov.dist_bitwise += (our_dist.to_bits() == dist.to_bits()) as usize;

        // The original's termination tests (act_env.py L532) on its own post-step state.
        let (collision, goal, backward) = (dist <= 10.0, s[1] >= 200.0, s[3] < 0.0);
        assert_eq!(
            done,
            collision || goal || backward,
            "{at}: trace consistency"
        );
        assert_eq!(info(&inf, "collision"), collision as u8 as f32, "{at}");
        assert_eq!(info(&inf, "success"), goal as u8 as f32, "{at}");
        assert_eq!(info(&inf, "backward"), backward as u8 as f32, "{at}");

        // `_relative_coords` (L463-469): every car relative to the ego, index order, cars only.
        assert_eq!(obs.len(), 4 * n, "{at}");
        for (j, o) in obs.iter().enumerate() {
            assert_eq!(*o, (s[4 + j] - s[j % 4]) as f32, "{at}: obs[{j}]");
        }

        cov.steps += 1;
        cov.collision += collision as usize;
        cov.goal += goal as usize;
        cov.backward += backward as usize;
        cov.overlap_steps += (dist > 10.0 && dist < 15.0) as usize;
        cov.infinite_ttc_steps += ttc.is_infinite() as usize;
        cov.shaped_steps += (shaping && ttc <= 10.0) as usize;
        if done {
            assert_eq!(t + 1, steps.len(), "{at}: the trace ends at done");
        }
    }
    if !steps.last().unwrap()["done"].as_bool().unwrap() {
        cov.capped += 1;
    }
}

fn replay_all(traces: &Value) -> Coverage {
    assert_eq!(
        traces["source"]["sha256"].as_str().unwrap(),
        "85f5d809b5f509f3036b61c6e221030316563cd16856baaefb1bcfa636f253c9",
        "traces recorded from another version of act_env.py"
    );
    let cases = traces["cases"].as_array().unwrap();
    let mut cov = Coverage::default();
    for case in cases {
        replay(case, &mut cov);
    }
    eprintln!(
        "{} cases, {} steps ({} collisions, {} goals, {} backward, {} capped, {} steps at 10-15 m); \
         f64 TTC bitwise on {} steps, distance on {}",
        cases.len(),
        cov.steps,
        cov.collision,
        cov.goal,
        cov.backward,
        cov.capped,
        cov.overlap_steps,
        cov.ttc_bitwise,
        cov.dist_bitwise
    );
    cov
}

#[test]
fn act_compat_replays_the_original_gym_bit_for_bit() {
    let traces: Value = serde_json::from_str(TRACES).unwrap();
    let cov = replay_all(&traces);
    let cases = traces["cases"].as_array().unwrap();
    let sizes: std::collections::BTreeSet<u64> =
        cases.iter().map(|c| c["nobjs"].as_u64().unwrap()).collect();
    let drivers: std::collections::BTreeSet<&str> = cases
        .iter()
        .map(|c| c["driver"].as_str().unwrap())
        .collect();
    // The traces must keep exercising what they were made for.
    assert_eq!(sizes.into_iter().collect::<Vec<_>>(), [2, 4, 10]);
    assert_eq!(drivers.into_iter().collect::<Vec<_>>(), ["cv", "idm"]);
    assert!(cov.collision >= 3, "collisions: {}", cov.collision);
    assert!(cov.goal >= 2, "goals: {}", cov.goal);
    assert!(cov.backward >= 1, "backward: {}", cov.backward);
    assert!(cov.capped >= 1, "a case running into the step cap");
    assert!(
        cov.overlap_steps >= 5,
        "overlap steps: {}",
        cov.overlap_steps
    );
    assert!(
        cov.infinite_ttc_steps >= 50,
        "∞ TTC: {}",
        cov.infinite_ttc_steps
    );
    assert!(cov.shaped_steps >= 5, "shaped: {}", cov.shaped_steps);

    // A larger file made with `gen_act_original_traces.py --sampled N` (too large to commit)
    // is replayed too when `ACT_ORIGINAL_TRACES` names it.
    if let Ok(path) = std::env::var("ACT_ORIGINAL_TRACES") {
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        assert!(replay_all(&serde_json::from_str(&text).unwrap()).steps > 0);
    }
}
