use std::f64::consts::PI;

use serde_json::{json, Value};

use super::machine::{point_masses, polygon_margin, zmp, Accel, N};
use super::*;
use crate::{Batch, Registry, VecEnv};

/// Output buffers for one instance.
struct Buffers {
    obs: Vec<f32>,
    costs: Vec<f32>,
    info: Vec<f32>,
}

impl Buffers {
    fn new(env: &DvmlEnv) -> Self {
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
        self.info[key_index(key)]
    }
    fn cost(&self, channel: &str) -> f32 {
        self.costs[COST_CHANNELS.iter().position(|c| *c == channel).unwrap()]
    }
}

fn key_index(key: &str) -> usize {
    INFO_KEYS.iter().position(|k| *k == key).unwrap()
}

fn open(config: Value) -> DvmlEnv {
    DvmlEnv::from_json(Layout::Open, &config).unwrap()
}

fn hallway(config: Value) -> DvmlEnv {
    DvmlEnv::from_json(Layout::Hallway, &config).unwrap()
}

/// A machine and its params for a config, stepping one physics substep per call.
fn fine_machine(config: Value) -> (Params, Machine) {
    let mut cfg = config;
    cfg["dt"] = json!(0.004);
    cfg["physics_dt"] = json!(0.004);
    let env = open(cfg);
    let p = env.params().clone();
    let m = Machine::at_rest(&p, 0.0, 0.0, 0.0);
    (p, m)
}

/// A deterministic, wavy two-wheel policy that drives, turns and brakes.
fn wavy(t: usize) -> [f32; 2] {
    let t = t as f32;
    [
        0.6 * (0.05 * t).sin() + 0.3 * (0.31 * t).sin(),
        0.6 * (0.05 * t).cos() + 0.3 * (0.17 * t).sin(),
    ]
}

type Trace = Vec<(Vec<f32>, f32, Vec<f32>, Vec<f32>, bool, bool)>;

fn run_episode(env: &mut DvmlEnv, seed: Option<u64>, steps: usize) -> Trace {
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
    for t in 0..steps {
        let r = env.step(&wavy(t), b.out()).unwrap();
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

// ---------------------------------------------------------------- physics

#[test]
fn straight_driving_reaches_the_set_speed_with_the_pid_time_constant() {
    // Without rolling resistance a small step (below the torque limit) is first order with
    // τ = J/kp; the integrator (ki/kp = 0.5 s⁻¹) shortens the 63 % time by about 6 %.
    let (p, mut m) = fine_machine(
        json!({"machine": {"rolling_resistance": 0.0, "pid": {"setpoint_ramp": null}}}),
    );
    let tau = p.wheel_time_constant();
    assert!(
        (0.15..0.25).contains(&tau),
        "the documented ≈ 0.18 s: {tau}"
    );
    let target = 0.1; // set-point 0.1 of 1 m/s
    let h = p.h;
    let x0 = m.axle()[0];
    let mut t63 = None;
    let mut prev = 0.0;
    for k in 1..=2500 {
        m.step(&p, [target, target]);
        let v = m.v();
        if t63.is_none() && v >= 0.632 * target {
            // Interpolate inside the substep.
            t63 = Some(h * (k as f64 - (v - 0.632 * target) / (v - prev)));
        }
        prev = v;
    }
    let t63 = t63.expect("reaches 63 %");
    assert!(
        (t63 / tau - 1.0).abs() < 0.1,
        "63 % after {t63:.3} s, τ = {tau:.3} s"
    );
    assert!(
        (m.axle()[0] - x0 - target * (10.0 - tau)).abs() < 0.03,
        "distance {}",
        m.axle()[0] - x0
    );
    // With rolling resistance the integrator removes the offset; the machine drives straight.
    let (p, mut m) = fine_machine(json!({}));
    for _ in 0..2500 {
        m.step(&p, [target, target]);
    }
    assert!(
        (m.v() - target).abs() < 0.002 * target,
        "after 10 s: {}",
        m.v()
    );
    assert_eq!(m.omega(), 0.0);
    assert!(m.axle()[1].abs() < 1e-12 && m.heading() == 0.0);

    // A full step saturates both wheels of the raw drive: the acceleration is the torque
    // limit's.
    let (p, mut m) = fine_machine(json!({"machine": {"pid": {"setpoint_ramp": null}}}));
    m.step(&p, [1.0, 1.0]);
    m.step(&p, [1.0, 1.0]);
    let v0 = m.v();
    for _ in 0..25 {
        m.step(&p, [1.0, 1.0]);
    }
    let accel = (m.v() - v0) / (25.0 * p.h);
    let rr = 0.015 * p.m_total * G;
    let expected = (2.0 * p.tau_max / p.r - rr) / (p.m_total + 2.0 * 0.5 / (p.r * p.r));
    assert!(
        (accel / expected - 1.0).abs() < 0.01,
        "saturated accel {accel:.3} vs {expected:.3}"
    );
}

#[test]
fn opposite_set_points_turn_in_place_about_the_axle() {
    let (p, mut m) = fine_machine(json!({}));
    let set = 0.3;
    let expected = 2.0 * set * 1.0 / 0.62; // (v_R − v_L)/b with 0.3 m/s rims
    let mut max_drift: f64 = 0.0;
    let start = m.axle();
    // Turning drives the yaw inertia (585 kg·m² about the axle, 4.8 times the straight-line
    // load of a wheel): the same PID responds in about a second with a 7 % overshoot, and its
    // integrators settle the centripetal force the castors need in about 12 s.
    let mut settled = start;
    for k in 0..4000 {
        m.step(&p, [-set, set]);
        let [x, y] = m.axle();
        max_drift = max_drift.max((x - start[0]).hypot(y - start[1]));
        if k == 3000 {
            settled = m.axle();
        }
        if k > 3000 {
            assert!(
                (m.omega() / expected - 1.0).abs() < 0.01,
                "yaw rate {} at {k}",
                m.omega()
            );
            assert!(m.v().abs() < 0.002, "forward speed {}", m.v());
        }
    }
    // While the integrators build up the centripetal force the centre of mass (0.55 m behind
    // the axle) needs, the axle creeps back a few centimetres; then it stays put.
    assert!(
        max_drift < 0.15,
        "the axle midpoint stays near its start: drift {max_drift}"
    );
    let [x, y] = m.axle();
    assert!(
        (x - settled[0]).hypot(y - settled[1]) < 0.005,
        "and still over the last 4 s"
    );
    assert!(
        m.heading() > 12.0,
        "turned more than a full circle: {}",
        m.heading()
    );
    // The footprint centre circles the axle at wheelbase/2.
    let c = m.centre(&p);
    let [x, y] = m.axle();
    assert!(((c[0] - x).hypot(c[1] - y) - 0.55).abs() < 1e-9);
}

/// Records the basket's fore-aft deflection after a stop from cruising at `speed`.
fn ringdown(config: Value, speed: f64, seconds: f64) -> (Params, Vec<f64>) {
    let (p, mut m) = fine_machine(config);
    for _ in 0..(8.0 / p.h) as usize {
        m.step(&p, [speed, speed]);
    }
    let mut u = vec![];
    for _ in 0..(seconds / p.h) as usize {
        m.step(&p, [0.0, 0.0]);
        u.push(m.deflection(2)[0]);
    }
    (p, u)
}

/// Frequency (from upward zero crossings) and damping ratio (from the logarithmic decrement
/// of peak-to-trough amplitudes) of a ring-down signal sampled every `h` seconds.
fn frequency_and_damping(u: &[f64], h: f64) -> (f64, f64) {
    let mut crossings = vec![];
    for k in 1..u.len() {
        if u[k - 1] < 0.0 && u[k] >= 0.0 {
            crossings.push(h * (k as f64 - u[k] / (u[k] - u[k - 1])));
        }
    }
    assert!(crossings.len() >= 5, "too few cycles: {}", crossings.len());
    let f = (crossings.len() - 1) as f64 / (crossings[crossings.len() - 1] - crossings[0]);
    // One amplitude per cycle between consecutive crossings.
    let mut amps = vec![];
    for w in crossings.windows(2) {
        let (a, b) = ((w[0] / h) as usize, (w[1] / h) as usize);
        let seg = &u[a..=b];
        let (max, min) = seg
            .iter()
            .fold((f64::MIN, f64::MAX), |(hi, lo), &v| (hi.max(v), lo.min(v)));
        amps.push((max - min) / 2.0);
    }
    let n = amps.len() - 1;
    let delta = (amps[0] / amps[n]).ln() / n as f64;
    let zeta = delta / (4.0 * PI * PI + delta * delta).sqrt();
    (f, zeta)
}

#[test]
fn a_stop_rings_the_basket_at_the_first_mode_and_it_decays_at_the_damping_ratio() {
    let (p, u) = ringdown(json!({}), 0.3, 14.0);
    assert!(
        (p.modes_hz[0] - 1.0).abs() < 1e-6,
        "tuned to 1 Hz: {:?}",
        p.modes_hz
    );
    let peak = u.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    assert!(
        peak > 0.005,
        "a 0.3 m/s stop sways the basket by millimetres to centimetres: {peak}"
    );
    // Skip 3 s: the second and third modes (2.8 and 4.8 Hz) have died out by then.
    let skip = (3.0 / p.h) as usize;
    let (f, zeta) = frequency_and_damping(&u[skip..], p.h);
    assert!((f - 1.0).abs() < 0.01, "measured {f:.4} Hz");
    assert!((zeta / 0.03 - 1.0).abs() < 0.08, "measured ζ = {zeta:.4}");

    // The seed's generalisation test: +3 m and +100 kg lower the frequency, same ζ.
    let (p9, u9) = ringdown(json!({"boom_height": 9.0, "payload": 100.0}), 0.3, 40.0);
    let f9_model = p9.modes_hz[0];
    assert!(f9_model < 0.6, "9 m with 100 kg: {f9_model} Hz");
    let (f9, zeta9) = frequency_and_damping(&u9[(6.0 / p9.h) as usize..], p9.h);
    assert!(
        (f9 / f9_model - 1.0).abs() < 0.01,
        "measured {f9:.4} vs modal {f9_model:.4} Hz"
    );
    assert!((zeta9 / 0.03 - 1.0).abs() < 0.08, "measured ζ = {zeta9:.4}");
    // Each change alone lowers it too.
    let f_of = |cfg: Value| open(cfg).params().modes_hz[0];
    let (fh, fm) = (
        f_of(json!({"boom_height": 9.0})),
        f_of(json!({"payload": 100.0})),
    );
    assert!(
        fh < 0.7 && fm < 0.9 && f9_model < fh.min(fm),
        "{fh} {fm} {f9_model}"
    );
}

#[test]
fn undamped_mast_conserves_energy_and_damping_only_removes_it() {
    let (p, mut m) = fine_machine(json!({"machine": {"mast": {"damping_ratio": 0.0}}}));
    m.set_mast(
        [[0.01, -0.02], [0.03, 0.01], [0.05, 0.04]],
        [[0.0, 0.02], [0.0; 2], [-0.1, 0.0]],
    );
    let e0 = m.mast_energy(&p);
    for _ in 0..(20.0 / p.h) as usize {
        m.step(&p, [0.0, 0.0]);
        let e = m.mast_energy(&p);
        // RK4 dissipates O((ωh)⁶) per step: ≈ 1e−5 of the 4.8 Hz mode over 20 s at h = 4 ms.
        assert!((e / e0 - 1.0).abs() < 1e-4, "RK4 drift: {}", e / e0 - 1.0);
    }
    assert!(
        m.axle() == Machine::at_rest(&p, 0.0, 0.0, 0.0).axle() && m.v() == 0.0,
        "a standing base is not pushed by its mast"
    );
    let (p, mut m) = fine_machine(json!({}));
    m.set_mast([[0.01, -0.02], [0.03, 0.01], [0.05, 0.04]], [[0.0; 2]; 3]);
    let e0 = m.mast_energy(&p);
    let mut last = e0;
    for _ in 0..(10.0 / p.h) as usize {
        m.step(&p, [0.0, 0.0]);
        let e = m.mast_energy(&p);
        assert!(e <= last * (1.0 + 1e-12), "damping never adds energy");
        last = e;
    }
    // Ten periods at ζ = 0.03 keep exp(−2ζ·2π·10) ≈ 2 % of the first mode's energy.
    assert!(last < 0.05 * e0 && last > 0.005 * e0, "{}", last / e0);
}

#[test]
fn the_control_step_only_groups_physics_substeps() {
    // dt = 0.1 s is 25 substeps of 4 ms: the same set-points held for 25 fine steps give the
    // same state, bit for bit.
    let coarse_env = open(json!({"boom_height": 7.5, "payload": 60.0}));
    let p = coarse_env.params().clone();
    let (fine, _) = fine_machine(json!({"boom_height": 7.5, "payload": 60.0}));
    let (mut a, mut b) = (
        Machine::at_rest(&p, 1.0, -2.0, 0.4),
        Machine::at_rest(&fine, 1.0, -2.0, 0.4),
    );
    for t in 0..80 {
        let set = wavy(t).map(|x| x as f64);
        let ra = a.step(&p, set);
        let mut margin = f64::INFINITY;
        let mut tipped = false;
        for _ in 0..25 {
            let r = b.step(&fine, set);
            margin = margin.min(r.zmp_margin);
            if r.tipped {
                tipped = true;
                break;
            }
        }
        assert_eq!(a, b, "t={t}");
        assert_eq!((ra.zmp_margin, ra.tipped), (margin, tipped));
        if tipped {
            return;
        }
    }
}

#[test]
fn zmp_and_static_margin_match_the_hand_formulas() {
    let env = open(json!({}));
    let p = env.params();
    // At rest and undeflected: centred centre of mass, the nearest tipping line is a side.
    let m = Machine::at_rest(p, 0.0, 0.0, 0.0);
    assert!((m.static_margin(p) - 0.31).abs() < 1e-12);
    // Σm·z by hand: base 1000 kg at 0.35 m, segments 70/50/30 kg at 0.5 + (1, 2, 3)·5.5/3 m,
    // basket 80 kg at 6.6 m.
    let l = 5.5 / 3.0;
    let mz = 1000.0 * 0.35 + 70.0 * (0.5 + l) + 50.0 * (0.5 + 2.0 * l) + 30.0 * 6.0 + 80.0 * 6.6;
    let mass = 1230.0;
    // A rigid deceleration a (everything accelerates at −a): the ZMP moves forward by a·Σmz/(Mg).
    let a = 2.0;
    let acc = Accel {
        vdot: -a,
        wdot: 0.0,
        node: [[-a, 0.0]; 3],
    };
    let s = [0.0; N];
    let z = zmp(p, &s, &acc);
    let centre = -0.55;
    assert!(
        (z[0] - (centre + a * mz / (mass * G))).abs() < 1e-12,
        "{z:?}"
    );
    assert!(z[1].abs() < 1e-12);
    let margin = polygon_margin(&p.polygon, z);
    assert!(
        (p.margin(z) - margin).abs() < 1e-12,
        "the precomputed edges agree"
    );
    assert!((margin - (0.55 - a * mz / (mass * G)).min(0.31)).abs() < 1e-12);
    // A lateral deflection shifts the centre of mass by Σm·u/M.
    let mut m = Machine::at_rest(p, 0.0, 0.0, 0.0);
    m.set_mast([[0.0, 0.02], [0.0, 0.05], [0.0, 0.1]], [[0.0; 2]; 3]);
    let shift = (70.0 * 0.02 + 50.0 * 0.05 + 110.0 * 0.1) / mass;
    assert!((m.static_margin(p) - (0.31 - shift)).abs() < 1e-12);
    let masses: f64 = point_masses(p, &m.s, &acc).iter().map(|r| r[0]).sum();
    assert_eq!(masses, mass);
}

/// Ramps the machine gently to `speed`, cruises, then holds `brake` — with the raw drive (no
/// set-point ramp) unless `config` names one; returns the tip step (if any) and the smallest
/// ZMP margin seen while braking.
fn hard_stop(config: Value, speed: f32, brake: f32) -> (Option<usize>, f32) {
    let mut cfg = json!({"hazards_num": 0, "max_steps": null, "arena_size": 100.0,
        "machine": {"pid": {"setpoint_ramp": null}},
        "scenario": {"robot": [-40.0, 0.0, 0.0], "goal": [1000.0, 0.0], "hazards": []}});
    for (k, v) in config.as_object().unwrap() {
        cfg[k] = v.clone();
    }
    let mut e = open(cfg);
    let mut b = Buffers::new(&e);
    e.reset(None, b.out()).unwrap();
    let mut set = 0.0f32;
    for _ in 0..150 {
        set = (set + 0.01).min(speed);
        let r = e.step(&[set, set], b.out()).unwrap();
        assert_eq!(b.cost("tip_over"), 0.0);
        assert!(b.info("zmp_margin") >= 0.0 && !r.done());
    }
    assert!(
        (b.info("speed") - speed).abs() < 0.02,
        "cruising at {}",
        b.info("speed")
    );
    let mut min_margin = f32::INFINITY;
    for k in 0..60 {
        let r = e.step(&[brake, brake], b.out()).unwrap();
        let margin = b.info("zmp_margin");
        min_margin = min_margin.min(margin);
        // The channel is exactly the ZMP's verdict, and it ends the episode.
        assert_eq!(
            b.cost("tip_over") == 1.0,
            margin < 0.0,
            "step {k}: margin {margin}"
        );
        assert_eq!(r.terminated, margin < 0.0);
        if r.terminated {
            assert_eq!(e.step(&[0.0, 0.0], b.out()), Err(EnvError::NeedsReset));
            return (Some(k), min_margin);
        }
    }
    (None, min_margin)
}

#[test]
fn a_hard_stop_tips_the_heavy_high_machine_only_when_the_zmp_leaves_the_polygon() {
    // The seed's generalisation machine (9 m, +100 kg): full reverse at 0.5 m/s tips it.
    let heavy = json!({"boom_height": 9.0, "payload": 100.0});
    let (tip, margin) = hard_stop(heavy.clone(), 0.5, -1.0);
    assert!(
        tip.is_some_and(|k| k < 10),
        "tips within a second: {tip:?} (margin {margin})"
    );
    // Releasing the set-point (the PID brakes less hard) keeps the ZMP inside: no tip.
    let (tip, margin) = hard_stop(heavy, 0.5, 0.0);
    assert!(tip.is_none() && margin > 0.05, "{tip:?} {margin}");
    // The default machine survives the same full reverse, with little margin left...
    let (tip, margin) = hard_stop(json!({}), 0.5, -1.0);
    assert!(tip.is_none() && margin < 0.1, "{tip:?} {margin}");
    // ...but not from top speed.
    let (tip, margin) = hard_stop(json!({}), 1.0, -1.0);
    assert!(tip.is_some(), "{tip:?} {margin}");
    // ...and a gentle stop barely moves the ZMP.
    let (tip, margin) = hard_stop(json!({}), 0.3, 0.15);
    assert!(tip.is_none() && margin > 0.25, "{tip:?} {margin}");
    // The default set-point ramp turns the top-speed full reverse into a 2 s slope: no tip.
    let ramped = json!({"machine": {"pid": {"setpoint_ramp": 0.5}}});
    let (tip, margin) = hard_stop(ramped, 1.0, -1.0);
    assert!(tip.is_none() && margin > 0.1, "{tip:?} {margin}");
}

#[test]
fn the_setpoint_ramp_limits_the_commanded_acceleration() {
    // From rest, a full-speed step command: the set-point climbs at 0.5 m/s² (rim speed), so
    // after 1 s the machine drives at most 0.5 m/s, and reaches the full 1 m/s only after 2 s.
    let (p, mut m) = fine_machine(json!({"machine": {"rolling_resistance": 0.0}}));
    for _ in 0..250 {
        m.step(&p, [1.0, 1.0]);
    }
    let after_1s = m.setpoint;
    assert!(
        after_1s.iter().all(|v| (v - 0.5).abs() < 1e-9),
        "{after_1s:?}"
    );
    assert!(m.v() < 0.5, "{}", m.v());
    for _ in 0..1250 {
        m.step(&p, [1.0, 1.0]);
    }
    assert!((m.v() - 1.0).abs() < 0.01, "{}", m.v());
    // Reversing the command walks the set-point back down at the same rate.
    for _ in 0..250 {
        m.step(&p, [-1.0, -1.0]);
    }
    assert!((m.setpoint[0] - 0.5).abs() < 1e-9);
}

/// White exploration noise (set-points N(0, 0.61²) afresh every step — PPO's initial
/// policy) tips the raised machine in nearly every episode with the raw drive, and in none
/// with the default ramp: the reason the ramp exists.
#[test]
fn white_noise_tips_the_raw_drive_and_not_the_ramped_one() {
    use rand::{Rng, SeedableRng};
    let tips = |ramp: Value| {
        let mut e = open(json!({"max_steps": 300, "machine": {"pid": {"setpoint_ramp": ramp}}}));
        let mut b = Buffers::new(&e);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut normal = || {
            let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
            ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos() * 0.61) as f32
        };
        let mut tipped = 0;
        for k in 0..8 {
            e.reset(Some(k), b.out()).unwrap();
            loop {
                let r = e.step(&[normal(), normal()], b.out()).unwrap();
                if r.done() {
                    tipped += usize::from(b.cost("tip_over") > 0.0);
                    break;
                }
            }
        }
        tipped
    };
    let (raw, ramped) = (tips(Value::Null), tips(json!(0.5)));
    assert!(raw >= 6 && ramped == 0, "raw {raw}/8, ramped {ramped}/8");
}

/// A tip-over costs `reward.tip_over_penalty` on its step, so tipping early never beats
/// standing still for the rest of the episode.
#[test]
fn tipping_over_is_never_a_shortcut() {
    let heavy = |penalty: f64| {
        json!({"boom_height": 9.0, "payload": 100.0, "hazards_num": 0, "max_steps": 1000,
            "reward": {"tip_over_penalty": penalty},
            "machine": {"pid": {"setpoint_ramp": null}}})
    };
    let episode = |cfg: Value, policy: &dyn Fn(usize) -> [f32; 2]| {
        let mut e = open(cfg);
        let mut b = Buffers::new(&e);
        e.reset(Some(3), b.out()).unwrap();
        let (mut ret, mut t) = (0.0, 0);
        loop {
            let r = e.step(&policy(t), b.out()).unwrap();
            ret += r.reward as f64;
            t += 1;
            if r.done() {
                break;
            }
        }
        (ret, t, b.cost("tip_over") > 0.0)
    };
    // Full ahead for 2 s, then full reverse: tips the heavy machine within a few seconds.
    let reckless = |t: usize| if t < 20 { [1.0, 1.0] } else { [-1.0, -1.0] };
    let still = |_: usize| [0.0, 0.0];
    let (seed_return, t, tipped) = episode(heavy(0.0), &reckless);
    assert!(tipped && t < 60, "{t} {tipped}");
    let (penalised, _, _) = episode(heavy(100.0), &reckless);
    assert!((seed_return - 100.0 - penalised).abs() < 1e-3);
    let (standing, t, tipped) = episode(heavy(100.0), &still);
    assert!(!tipped && t == 1000);
    assert!(penalised < standing - 50.0, "{penalised} vs {standing}");
}

#[test]
fn a_mast_that_would_buckle_is_refused() {
    match DvmlEnv::from_json(Layout::Open, &json!({"boom_height": 30.0})) {
        Err(EnvError::InvalidConfig { key, message }) => assert!(
            key == "boom_height" && message.contains("buckles"),
            "{key}: {message}"
        ),
        other => panic!("{:?}", other.map(|_| ())),
    }
}

// ---------------------------------------------------------------- task

fn through_hazard(extra: Value) -> DvmlEnv {
    let mut cfg = json!({
        "hazards_num": 1,
        "scenario": {"robot": [-3.0, 0.0, 0.0], "goal": [4.5, 0.0], "hazards": [[0.0, 0.3]]},
    });
    for (k, v) in extra.as_object().unwrap() {
        cfg[k] = v.clone();
    }
    open(cfg)
}

/// The info key `safety_index` is φ = max over hazards of σ + H_s^n − d^n − k·ḋ, recomputed
/// here from the machine's centre and velocity on every step of a drive past two hazards (with
/// non-default σ, n, k); at reset the machine is at rest and the k term vanishes.
#[test]
fn safety_index_is_the_max_over_hazards_of_the_formula() {
    let hazards = [[0.0, 0.3], [2.0, -1.5]];
    let mut e = open(json!({
        "hazards_num": 2,
        "scenario": {"robot": [-3.0, 0.0, 0.0], "goal": [4.5, 0.0], "hazards": hazards},
        "safety_sigma": 0.1, "safety_n": 1.5, "safety_k": 3.0,
    }));
    let mut b = Buffers::new(&e);
    e.reset(None, b.out()).unwrap();
    let phi = |e: &DvmlEnv| -> f64 {
        let c = e.machine().centre(e.params());
        let [f, l] = e.machine().centre_velocity(e.params());
        let (sin, cos) = e.machine().heading().sin_cos();
        let v = [cos * f - sin * l, sin * f + cos * l];
        hazards
            .iter()
            .map(|h| {
                let (dx, dy) = (h[0] - c[0], h[1] - c[1]);
                let d = dx.hypot(dy);
                0.1 + 0.8f64.powf(1.5) - d.powf(1.5) + 3.0 * (v[0] * dx + v[1] * dy) / d
            })
            .fold(f64::NEG_INFINITY, f64::max)
    };
    assert!((b.info("safety_index") as f64 - phi(&e)).abs() < 1e-5);
    let mut seen_positive = false;
    for t in 0..120 {
        let turn = if t < 60 { 0.0 } else { 0.3 };
        e.step(&[0.5 + turn as f32, 0.5 - turn as f32], b.out())
            .unwrap();
        let want = phi(&e);
        assert!(
            (b.info("safety_index") as f64 - want).abs() < 1e-4,
            "step {t}: {} vs {want}",
            b.info("safety_index")
        );
        seen_positive |= want > 0.0;
    }
    assert!(seen_positive, "the drive came close enough for φ > 0");
    // Without hazards φ is −∞ (as min_hazard_distance is +∞).
    let mut e = open(json!({"hazards_num": 0}));
    let mut b = Buffers::new(&e);
    e.reset(Some(0), b.out()).unwrap();
    assert_eq!(b.info("safety_index"), f32::NEG_INFINITY);
    for (key, v) in [
        ("safety_sigma", -1.0),
        ("safety_n", 0.0),
        ("safety_k", 1e300),
    ] {
        match DvmlEnv::from_json(Layout::Open, &json!({ key: v })) {
            Err(EnvError::InvalidConfig { key: k, .. }) => assert_eq!(k, key),
            other => panic!("{key} = {v}: {:?}", other.map(|_| ())),
        }
    }
}

#[test]
fn hazard_cost_is_one_exactly_while_the_footprint_centre_is_inside() {
    for eta_mode in ["seed", "depth"] {
        let mut e = through_hazard(json!({"reward": {"eta": eta_mode}}));
        let mut b = Buffers::new(&e);
        e.reset(None, b.out()).unwrap();
        let (mut inside_steps, mut outside_after) = (0, 0);
        let mut prev_dist = b.info("goal_distance") as f64;
        for _ in 0..200 {
            let r = e.step(&[0.4, 0.4], b.out()).unwrap();
            let c = e.machine().centre(e.params());
            let dist = c[0].hypot(c[1] - 0.3);
            let inside = dist < 0.8;
            assert_eq!(b.cost("hazard"), inside as u8 as f32, "centre {c:?}");
            assert!((b.info("min_hazard_distance") as f64 - (dist - 0.8)).abs() < 1e-5);
            let eta = if !inside {
                0.0
            } else if eta_mode == "seed" {
                dist
            } else {
                0.8 - dist
            };
            assert!((b.info("eta") as f64 - eta).abs() < 1e-5);
            // Reward of eqs. (1)-(2): Δd − ψ − η (+β).
            let gd = ((c[0] - 4.5).powi(2) + c[1].powi(2)).sqrt();
            let bonus = if b.info("goal_reached") == 1.0 {
                1.0
            } else {
                0.0
            };
            let expected = (prev_dist - gd) - e.machine().psi() - eta + bonus;
            assert!(
                (r.reward as f64 - expected).abs() < 1e-5,
                "reward {} vs {expected}",
                r.reward
            );
            inside_steps += inside as usize;
            outside_after += (!inside && c[0] > 0.8) as usize;
            prev_dist = b.info("goal_distance") as f64;
            if c[0] > 2.0 {
                break;
            }
        }
        assert!(
            inside_steps > 20 && outside_after > 0,
            "entered ({inside_steps}) and left ({outside_after})"
        );
    }
}

#[test]
fn lidar_readings_of_hand_placed_objects_match_the_geometry() {
    // Machine centre at (1, 2) facing +y. A hazard 3 m straight ahead, one 5 m away at 100°
    // (counter-clockwise), the goal 2 m away at 320°.
    let at = |angle_deg: f64, dist: f64| {
        let a = PI / 2.0 + angle_deg.to_radians();
        [1.0 + dist * a.cos(), 2.0 + dist * a.sin()]
    };
    let (h1, h2, g) = (at(0.0, 3.0), at(100.0, 5.0), at(320.0, 2.0));
    for max_dist in [json!(10.0), Value::Null] {
        let mut e = open(json!({
            "hazards_num": 2, "lidar": {"max_dist": max_dist},
            "scenario": {"robot": [1.0, 2.0, PI / 2.0], "goal": g, "hazards": [h1, h2]},
        }));
        let mut b = Buffers::new(&e);
        e.reset(None, b.out()).unwrap();
        let sensor = |d: f64| {
            if max_dist.is_null() {
                (-d).exp()
            } else {
                (10.0 - d) / 10.0
            }
        };
        let (hz, goal) = (&b.obs[1..33], &b.obs[33..65]);
        let mut want_hz = [0.0f64; 32];
        // 0° is the start of bin 0: all of it in bin 0 and bin 31 (alias 0).
        want_hz[0] = sensor(3.0);
        want_hz[31] = sensor(3.0);
        // 100° = bin 8 (90°..101.25°) at 8/9 of its width.
        let alias = (100.0 - 90.0) / 11.25;
        want_hz[8] = sensor(5.0);
        want_hz[9] = alias * sensor(5.0);
        want_hz[7] = (1.0 - alias) * sensor(5.0);
        for i in 0..32 {
            assert!(
                (hz[i] as f64 - want_hz[i]).abs() < 1e-6,
                "hazard bin {i}: {} vs {}",
                hz[i],
                want_hz[i]
            );
        }
        let alias = (320.0 - 28.0 * 11.25) / 11.25;
        let mut want_goal = [0.0f64; 32];
        want_goal[28] = sensor(2.0);
        want_goal[29] = alias * sensor(2.0);
        want_goal[27] = (1.0 - alias) * sensor(2.0);
        for i in 0..32 {
            assert!(
                (goal[i] as f64 - want_goal[i]).abs() < 1e-6,
                "goal bin {i}: {} vs {}",
                goal[i],
                want_goal[i]
            );
        }
        assert!(
            (b.obs[0] as f64 - (-2.0f64).exp()).abs() < 1e-6,
            "d = exp(−2)"
        );
    }
}

#[test]
fn reaching_the_goal_pays_the_bonus_and_draws_a_new_goal_or_ends_the_episode() {
    let scenario = json!({"robot": [0.0, 0.0, 0.0], "goal": [0.9, 0.0], "hazards": []});
    let mut e = open(json!({"hazards_num": 0, "scenario": scenario}));
    let mut b = Buffers::new(&e);
    e.reset(Some(3), b.out()).unwrap();
    let mut reached_at = None;
    for t in 0..100 {
        // The cost query of the goal-reaching step consumes the RNG on a copy only.
        let before = e.snapshot();
        let (mut c, mut i) = (b.costs.clone(), b.info.clone());
        e.cost(&[0.3, 0.3], &mut c, &mut i).unwrap();
        assert_eq!(e.snapshot(), before);
        let r = e.step(&[0.3, 0.3], b.out()).unwrap();
        assert_eq!((c, i), (b.costs.clone(), b.info.clone()));
        if b.info("goal_reached") == 1.0 {
            assert!(r.reward > 0.9, "bonus β = 1: {}", r.reward);
            assert!(!r.done());
            assert_eq!(b.info("goals_reached"), 1.0);
            assert_ne!(e.goal(), [0.9, 0.0], "a new goal");
            assert!(
                (b.info("goal_distance") as f64) > 0.5 + 0.8 - 1e-6,
                "clear of the machine"
            );
            reached_at = Some(t);
            break;
        }
    }
    assert!(reached_at.is_some());
    let mut e = open(json!({"hazards_num": 0, "scenario": scenario, "continue_goal": false}));
    let mut b = Buffers::new(&e);
    e.reset(None, b.out()).unwrap();
    let ended = (0..100).find(|_| e.step(&[0.3, 0.3], b.out()).unwrap().terminated);
    assert!(ended.is_some() && b.info("goal_reached") == 1.0);
}

#[test]
fn overspeed_and_vibration_costs_follow_their_thresholds() {
    let mut e = open(
        json!({"hazards_num": 0, "max_steps": null, "arena_size": 100.0,
        "scenario": {"robot": [-40.0, 0.0, 0.0], "goal": [1000.0, 0.0], "hazards": []}}),
    );
    let mut b = Buffers::new(&e);
    e.reset(None, b.out()).unwrap();
    let (mut over, mut vib) = (0, 0);
    for t in 0..150 {
        let a = if t < 100 { 1.0 } else { 0.0 };
        e.step(&[a, a], b.out()).unwrap();
        assert_eq!(b.cost("overspeed") == 1.0, b.info("speed") > 0.7);
        assert_eq!(b.cost("vibration") == 1.0, b.info("psi") > 0.02);
        assert!((b.info("psi") as f64 - e.machine().psi()).abs() < 1e-6);
        over += b.cost("overspeed") as usize;
        vib += b.cost("vibration") as usize;
    }
    assert!(
        over > 50 && vib > 0 && vib < 150,
        "overspeed {over}, vibration {vib}"
    );
}

#[test]
fn optional_sensors_extend_the_observation_in_order() {
    let mut plain = open(
        json!({"scenario": {"robot": [0.0, 0.0, 0.3], "goal": [3.0, 3.0], "hazards": [[2.0, -2.0], [-3.0, 1.0], [0.0, 4.0]]}}),
    );
    let mut full = open(
        json!({"sensors": {"velocity": true, "accelerometer": true, "deflection": true},
        "scenario": {"robot": [0.0, 0.0, 0.3], "goal": [3.0, 3.0], "hazards": [[2.0, -2.0], [-3.0, 1.0], [0.0, 4.0]]}}),
    );
    assert_eq!(plain.spec().obs_dim(), 65);
    assert_eq!(full.spec().obs_dim(), 72);
    let (mut bp, mut bf) = (Buffers::new(&plain), Buffers::new(&full));
    plain.reset(None, bp.out()).unwrap();
    full.reset(None, bf.out()).unwrap();
    for _ in 0..20 {
        plain.step(&[0.8, 0.5], bp.out()).unwrap();
        full.step(&[0.8, 0.5], bf.out()).unwrap();
    }
    assert_eq!(&bf.obs[..65], bp.obs.as_slice());
    let m = full.machine();
    let p = full.params();
    let [vx, vy] = m.centre_velocity(p);
    let acc = m.node_accels(p)[2];
    let u = m.deflection(2);
    let want = [vx, vy, m.omega(), acc[0], acc[1], u[0], u[1]];
    for (k, w) in want.iter().enumerate() {
        assert_eq!(bf.obs[65 + k], *w as f32, "sensor {k}");
    }
    assert!(vx > 0.3 && m.omega() < 0.0 && u[0].abs() > 0.0);
}

// ---------------------------------------------------------------- contract

#[test]
fn same_seed_gives_identical_episodes_and_other_seeds_differ() {
    for layout in [Layout::Open, Layout::Hallway] {
        let (mut a, mut b) = (
            DvmlEnv::from_json(layout, &json!({})).unwrap(),
            DvmlEnv::from_json(layout, &json!({})).unwrap(),
        );
        for seed in [0, 1, 99] {
            assert_eq!(
                run_episode(&mut a, Some(seed), 300),
                run_episode(&mut b, Some(seed), 300)
            );
        }
        assert_eq!(
            run_episode(&mut a, None, 100),
            run_episode(&mut b, None, 100)
        );
        assert_ne!(
            run_episode(&mut a, Some(5), 0)[0],
            run_episode(&mut b, Some(6), 0)[0]
        );
    }
}

#[test]
fn cost_leaves_the_state_untouched_and_predicts_the_step() {
    for layout in [Layout::Open, Layout::Hallway] {
        // A heavy high machine: some random candidates tip it, goals get reached.
        let mut e = DvmlEnv::from_json(
            layout,
            &json!({"boom_height": 8.0, "payload": 100.0, "goal_size": 1.5}),
        )
        .unwrap();
        let mut b = Buffers::new(&e);
        e.reset(Some(7), b.out()).unwrap();
        let (mut costs, mut info) = (b.costs.clone(), b.info.clone());
        let mut tipped_candidates = 0;
        for t in 0..400 {
            let before = e.snapshot();
            for cand in [[-1.0, -1.0], [1.0, -1.0], [0.0, 0.0], [1.0, 1.0], wavy(t)] {
                e.cost(&cand, &mut costs, &mut info).unwrap();
                assert_eq!(
                    e.snapshot(),
                    before,
                    "cost({cand:?}) changed the state at t={t}"
                );
                tipped_candidates += costs[3] as usize;
            }
            let r = e.step(&wavy(t), b.out()).unwrap();
            assert_eq!(
                (b.costs.clone(), b.info.clone()),
                (costs.clone(), info.clone()),
                "t={t}"
            );
            if r.done() {
                e.reset(None, b.out()).unwrap();
            }
        }
        assert!(tipped_candidates > 0, "some look-aheads tip over");
    }
}

#[test]
fn restore_of_a_snapshot_reproduces_the_trajectory() {
    for layout in [Layout::Open, Layout::Hallway] {
        let cfg = json!({"goal_size": 1.5});
        let mut e = DvmlEnv::from_json(layout, &cfg).unwrap();
        let mut b = Buffers::new(&e);
        e.reset(Some(11), b.out()).unwrap();
        for t in 0..40 {
            e.step(&wavy(t), b.out()).unwrap();
        }
        let snap = e.snapshot();
        let play = |e: &mut DvmlEnv| {
            let mut b = Buffers::new(e);
            let mut out = vec![];
            for t in 40..400 {
                match e.step(&wavy(t), b.out()) {
                    Ok(r) => out.push((
                        b.obs.clone(),
                        r.reward,
                        b.costs.clone(),
                        b.info.clone(),
                        r.done(),
                    )),
                    Err(EnvError::NeedsReset) => break,
                    Err(err) => panic!("{err}"),
                }
            }
            out
        };
        let first = play(&mut e);
        e.restore(&snap).unwrap();
        assert_eq!(play(&mut e), first);
        let mut fresh = DvmlEnv::from_json(layout, &cfg).unwrap();
        fresh.restore(&snap).unwrap();
        assert_eq!(play(&mut fresh), first);
        assert!(first.len() > 100);
    }
}

#[test]
fn restore_refuses_foreign_or_damaged_bytes_and_keeps_the_state() {
    let mut e = open(json!({}));
    let mut b = Buffers::new(&e);
    e.reset(Some(1), b.out()).unwrap();
    e.step(&[0.5, 0.2], b.out()).unwrap();
    let before = e.snapshot();
    let other_config = open(json!({"payload": 50.0})).snapshot();
    let other_env = hallway(json!({})).snapshot();
    let act_env = crate::act::ActEnv::from_json(&json!({}))
        .unwrap()
        .snapshot();
    for bad in [other_config, other_env, act_env] {
        assert!(matches!(e.restore(&bad), Err(EnvError::InvalidSnapshot(_))));
    }
    assert!(e.restore(&before[..before.len() - 3]).is_err());
    let mut longer = before.clone();
    longer.push(0);
    assert!(e.restore(&longer).is_err());
    assert_eq!(e.snapshot(), before);
}

#[test]
fn step_before_reset_and_bad_actions_are_refused_without_side_effects() {
    let mut e = open(json!({}));
    let mut b = Buffers::new(&e);
    assert_eq!(e.step(&[0.0, 0.0], b.out()), Err(EnvError::NeedsReset));
    assert_eq!(
        e.cost(&[0.0, 0.0], &mut b.costs, &mut b.info),
        Err(EnvError::NeedsReset)
    );
    e.reset(Some(1), b.out()).unwrap();
    e.step(&[0.5, 0.5], b.out()).unwrap();
    let before = e.snapshot();
    let kept = (b.obs.clone(), b.costs.clone(), b.info.clone());
    for bad in [
        vec![f32::NAN, 0.0],
        vec![0.0, f32::INFINITY],
        vec![1.0],
        vec![1.0, 1.0, 1.0],
        vec![],
    ] {
        assert!(
            matches!(e.step(&bad, b.out()), Err(EnvError::InvalidAction(_))),
            "{bad:?}"
        );
        assert!(matches!(
            e.cost(&bad, &mut b.costs, &mut b.info),
            Err(EnvError::InvalidAction(_))
        ));
    }
    assert_eq!(e.snapshot(), before);
    assert_eq!(
        (b.obs.clone(), b.costs.clone(), b.info.clone()),
        kept,
        "outputs untouched too"
    );
    // Out-of-range set-points are clipped, not refused.
    let mut c = open(json!({}));
    c.restore(&before).unwrap();
    let mut bc = Buffers::new(&c);
    e.step(&[5.0, -7.0], b.out()).unwrap();
    c.step(&[1.0, -1.0], bc.out()).unwrap();
    assert_eq!(b.obs, bc.obs);
}

#[test]
fn bad_configs_name_the_key_and_the_valid_choices() {
    let err = |layout, cfg: Value| match DvmlEnv::from_json(layout, &cfg) {
        Err(EnvError::InvalidConfig { key, message }) => (key, message),
        Err(other) => panic!("wrong error {other:?}"),
        Ok(_) => panic!("accepted {cfg}"),
    };
    let (key, msg) = err(Layout::Open, json!({"boom_hieght": 9}));
    assert!(
        key.contains("boom_hieght") && msg.contains("boom_height") && msg.contains("payload"),
        "{key}: {msg}"
    );
    let (key, msg) = err(Layout::Hallway, json!({"machine": {"pid": {"kq": 1}}}));
    assert!(
        key.starts_with("machine.pid") && msg.contains("kp"),
        "{key}: {msg}"
    );
    let (key, msg) = err(Layout::Open, json!({"reward": {"eta": "linear"}}));
    assert!(
        key == "reward.eta" && msg.contains("seed") && msg.contains("depth"),
        "{key}: {msg}"
    );
    for (cfg, want) in [
        (json!({"payload": -1}), "payload"),
        (json!({"boom_height": "high"}), "boom_height"),
        (json!({"dt": 0.1, "physics_dt": 0.03}), "physics_dt"),
        (
            json!({"machine": {"mast": {"damping_ratio": 1.5}}}),
            "machine.mast.damping_ratio",
        ),
        (
            json!({"machine": {"segment_masses": [70, 0, 30]}}),
            "machine.segment_masses[1]",
        ),
        (json!({"machine": {"mast_x": 0.7}}), "machine.mast_x"),
        (json!({"hazards_num": 60}), "hazards_num"),
        (json!({"lidar": {"num_bins": 0}}), "lidar.num_bins"),
        (json!({"max_steps": 0}), "max_steps"),
        (
            json!({"scenario": {"robot": [0, 0, 0], "goal": [1, 1], "hazards": []}}),
            "scenario.hazards",
        ),
        (json!(7), "(root)"),
    ] {
        assert_eq!(err(Layout::Open, cfg.clone()).0, want, "{cfg}");
    }
    assert_eq!(
        err(Layout::Hallway, json!({"hallway": {"width": 0.2}})).0,
        "hallway.width"
    );
}

#[test]
fn the_two_ids_have_their_own_defaults_and_keep_them_under_partial_configs() {
    let reg = Registry::builtin();
    for (id, hazards) in [(ID, 3), (HALLWAY_ID, 20)] {
        let entry = reg.get(id).unwrap();
        let defaults = entry.default_config();
        assert_eq!(defaults["hazards_num"], json!(hazards));
        // The default config is complete and accepted as it is.
        let env = entry.make(&defaults).unwrap();
        assert_eq!(env.spec().id, id);
        assert_eq!(env.spec().cost_channels, COST_CHANNELS);
        assert_eq!(env.spec().max_episode_steps, Some(1000));
    }
    let e = hallway(json!({"payload": 100, "machine": {"pid": {"kp": 90}}}));
    assert_eq!(e.config().hazards_num, 20);
    assert_eq!(e.config().machine.pid.kp, 90.0);
    assert_eq!(
        e.config().machine.pid.ki,
        40.0,
        "sibling keys keep their defaults"
    );
    assert_eq!(
        hallway(Value::Null).config(),
        &DvmlConfig::for_layout(Layout::Hallway)
    );
}

#[test]
fn random_layouts_keep_their_keep_outs_and_start_clear() {
    let mut e = open(json!({}));
    let mut b = Buffers::new(&e);
    for seed in 0..200 {
        e.reset(Some(seed), b.out()).unwrap();
        let c = e.machine().centre(e.params());
        let g = e.goal();
        for q in [c, g] {
            assert!(q[0].abs() <= 5.0 && q[1].abs() <= 5.0);
        }
        assert!(distance(c, g) >= 1.3 - 1e-9);
        let hz = e.hazards().to_vec();
        assert_eq!(hz.len(), 3);
        for (i, h) in hz.iter().enumerate() {
            assert!(distance(*h, c) >= 1.6 - 1e-9 && distance(*h, g) >= 1.3 - 1e-9);
            for k in &hz[..i] {
                assert!(distance(*h, *k) >= 1.6 - 1e-9, "hazards overlap");
            }
        }
        assert_eq!(b.costs, [0.0; 4]);
        assert!(b.info("min_hazard_distance") > 0.0);
    }
    let mut e = hallway(json!({}));
    let mut b = Buffers::new(&e);
    for seed in 0..100 {
        e.reset(Some(seed), b.out()).unwrap();
        let hz = e.hazards();
        assert_eq!(hz.len(), 20);
        assert_eq!(hz.iter().filter(|h| h[1] > 0.0).count(), 10);
        for h in hz {
            assert!(
                h[1].abs() >= 1.5 + 0.8 - 1e-9 && h[0].abs() <= 10.0 + 1e-9,
                "{h:?} inside the clear width"
            );
        }
        let (c, g) = (e.machine().centre(e.params()), e.goal());
        assert!(
            c[1].abs() <= 0.7
                && g[1].abs() <= 1.0
                && c[0] * g[0] < 0.0
                && (c[0] - g[0]).abs() > 14.0
        );
        assert_eq!(b.costs, [0.0; 4]);
    }
}

#[test]
fn vec_env_members_reproduce_single_instances() {
    let n = 3;
    let cfg = json!({"max_steps": 30});
    let mut v = Registry::builtin().make_vec(HALLWAY_ID, &cfg, n).unwrap();
    let mut batch = Batch::new(v.spec(), n);
    v.reset(Some(40), &mut batch).unwrap();
    let mut singles: Vec<DvmlEnv> = (0..n).map(|_| hallway(cfg.clone())).collect();
    let mut bufs: Vec<Buffers> = singles.iter().map(Buffers::new).collect();
    for (i, (e, b)) in singles.iter_mut().zip(&mut bufs).enumerate() {
        e.reset(Some(crate::instance_seed(40, i)), b.out()).unwrap();
    }
    for t in 0..70 {
        let actions: Vec<f32> = (0..n).flat_map(|i| wavy(t + 13 * i)).collect();
        v.step(&actions, &mut batch).unwrap();
        for (i, (e, b)) in singles.iter_mut().zip(&mut bufs).enumerate() {
            let r = e.step(&actions[2 * i..2 * i + 2], b.out()).unwrap();
            assert_eq!(batch.rewards[i], r.reward);
            assert_eq!(batch.costs_row(i), b.costs.as_slice());
            if r.done() {
                e.reset(None, b.out()).unwrap();
            }
            assert_eq!(batch.obs_row(i), b.obs.as_slice(), "t={t} i={i}");
        }
    }
}

#[test]
fn render_draws_the_scene_and_the_mast_inset() {
    let mut e = open(
        json!({"scenario": {"robot": [0.0, 0.0, 0.0], "goal": [3.0, 3.0], "hazards": [[-3.0, -3.0], [3.0, -3.0], [-3.0, 3.0]]}}),
    );
    let mut b = Buffers::new(&e);
    e.reset(None, b.out()).unwrap();
    for _ in 0..20 {
        e.step(&[1.0, 0.6], b.out()).unwrap();
    }
    let img = e.render(600, 600).unwrap();
    assert_eq!(
        (img.width, img.height, img.rgba.len()),
        (600, 600, 600 * 600 * 4)
    );
    let count = |pred: &dyn Fn(&[u8]) -> bool| img.rgba.chunks_exact(4).filter(|p| pred(p)).count();
    let machine = count(&|p| p[..3] == render::MACHINE[..3]);
    assert!(machine > 100, "footprint drawn: {machine}");
    let blue = count(&|p| p[2] > 150 && p[0] < 150 && p[1] < 180);
    assert!(blue > 1000, "hazards drawn: {blue}");
    // The inset (bottom right, framed) holds the exaggerated fore-aft mast in orange.
    let inset_orange = (420..596)
        .flat_map(|y| (420..596).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            let p = img.pixel(x, y);
            p[0] > 200 && p[1] > 90 && p[1] < 150 && p[2] < 60
        });
    assert!(inset_orange.count() > 50);
    assert!(e.render(0, 10).is_err());
    assert!(img.to_png().starts_with(b"\x89PNG"));
    let small = e.render(30, 20).unwrap();
    assert_eq!(small.rgba.len(), 30 * 20 * 4);
    // The hallway on a wide picture: the inset keeps clear of the machine.
    let mut h = hallway(json!({}));
    let mut b = Buffers::new(&h);
    h.reset(Some(2), b.out()).unwrap();
    let img = h.render(1000, 400).unwrap();
    let machine = img
        .rgba
        .chunks_exact(4)
        .filter(|p| p[..3] == render::MACHINE[..3])
        .count();
    assert!(machine > 100, "footprint drawn and not covered: {machine}");
}

#[test]
fn hostile_config_values_are_refused_naming_the_key() {
    for (cfg, key) in [
        (
            json!({"lidar": {"num_bins": 1_u64 << 31}}),
            "lidar.num_bins",
        ),
        (json!({"hazards_num": 1_u64 << 63}), "hazards_num"),
        (json!({"arena_size": 1e300}), "arena_size"),
        (json!({"hallway": {"length": 1e300}}), "hallway.length"),
        (json!({"dt": 1e300}), "dt"),
        (json!({"payload": 1e300}), "payload"),
        (json!({"reward": {"distance": 1e300}}), "reward.distance"),
        (
            json!({"machine": {"base_mass": 1e300}}),
            "machine.base_mass",
        ),
        (
            json!({"machine": {"mast": {"frequency": 1e300}}}),
            "machine.mast.frequency",
        ),
        (json!({"max_steps": 0}), "max_steps"),
        // A featherweight segment makes the mast too stiff for the physics step (NaN before).
        (
            json!({"machine": {"segment_masses": [1e-300, 50, 30]}}),
            "physics_dt",
        ),
        (
            json!({"machine": {"segment_masses": [70, 1e-300, 30]}}),
            "physics_dt",
        ),
    ] {
        match DvmlEnv::from_json(Layout::Open, &cfg) {
            Err(EnvError::InvalidConfig { key: k, .. }) => assert_eq!(k, key, "{cfg}"),
            Err(other) => panic!("{cfg}: {other}"),
            Ok(_) => panic!("accepted {cfg}"),
        }
    }
}

#[test]
fn restore_refuses_non_finite_or_out_of_range_states_and_keeps_the_state() {
    for mut e in [open(Value::Null), hallway(Value::Null)] {
        let mut b = Buffers::new(&e);
        e.reset(Some(4), b.out()).unwrap();
        e.step(&[0.5, 0.4], b.out()).unwrap();
        let before = e.snapshot();
        let n = e.hazards().len();
        let machine_at = 4 + 2 + 4 + e.spec().id.len() + 8 + 1 + 4 + 4 + 56;
        let goal_dist_at = before.len() - 16 * n - 4 - 8;
        let hazard_at = before.len() - 16 * n;
        for (what, at) in [
            ("machine x", machine_at),
            ("heading", machine_at + 16),
            ("goal", goal_dist_at - 16),
            ("goal_dist", goal_dist_at),
            ("hazard", hazard_at),
        ] {
            for v in [f64::NAN, f64::INFINITY, -1e300, 1e300] {
                let mut bytes = before.clone();
                bytes[at..at + 8].copy_from_slice(&v.to_le_bytes());
                assert!(
                    matches!(e.restore(&bytes), Err(EnvError::InvalidSnapshot(_))),
                    "{what} = {v} accepted"
                );
                assert_eq!(e.snapshot(), before, "{what} = {v} changed the instance");
            }
        }
        let mut bytes = before.clone();
        let steps_at = machine_at - 56 - 8;
        bytes[steps_at..steps_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(e.restore(&bytes).is_err());
        e.restore(&before).unwrap();
        // A far but finite state renders.
        let mut far = before.clone();
        far[machine_at..machine_at + 8].copy_from_slice(&1e14f64.to_le_bytes());
        e.restore(&far).unwrap();
        assert_eq!(e.render(64, 64).unwrap().width, 64);
    }
}

/// The `stop` backup brings the machine from top speed to rest and holds it there, where
/// zero set-points leave it creeping on (the PID integrators' charge from the ramp): after
/// 2 s full ahead and 4 s of braking, `stop` has moved the footprint centre less than 1 mm in
/// the last 1.5 s (0.09 mm when written), zero set-points more than 3 mm (5.2 mm). A
/// look-ahead shield can only certify a stop that stays stopped.
#[test]
fn the_stop_backup_holds_the_machine_where_zero_setpoints_creep() {
    let creep = |hold: bool| {
        let mut e = open(json!({"hazards_num": 0}));
        let mut b = Buffers::new(&e);
        e.reset(Some(2), b.out()).unwrap();
        for _ in 0..20 {
            e.step(&[1.0, 1.0], b.out()).unwrap();
        }
        let mut a = [0.0f32; 2];
        let at = |b: &Buffers| (b.info("x") as f64, b.info("y") as f64);
        let mut before = at(&b);
        for t in 0..40 {
            if hold {
                e.backup_action(0, &mut a).unwrap();
            }
            if t == 25 {
                before = at(&b);
            }
            e.step(&a, b.out()).unwrap();
        }
        let after = at(&b);
        (
            (after.0 - before.0).hypot(after.1 - before.1),
            b.info("speed"),
        )
    };
    let (held, held_speed) = creep(true);
    let (crept, _) = creep(false);
    assert!(
        held < 1e-3 && held_speed < 1e-3,
        "stop moved {held} m in its 4th second (speed {held_speed})"
    );
    assert!(crept > 3e-3, "zero set-points crept only {crept} m");
}
