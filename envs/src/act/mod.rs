//! `act-v0`: the Anti-Collision Test of seed 000 (CS234 "RL with hard constraints for
//! autonomous driving"). The ego drives up a road from y = 0 to the goal line while cars cross
//! from the left and the right; the hard constraint is minTTC ≥ margin.

mod config;
mod render;
mod scene;
mod ttc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

pub use config::{
    ranges, ActConfig, BasicRanges, CarSpec, Coordinates, CostKind, DriverMix, DriverSpec,
    IdmRanges, Scenario, TtcMode,
};
pub use scene::{idm_accel, Body, Car, Driver, Idm, Scene, EGO_X};
pub use ttc::{ttc, ttc_original};

use crate::config::check_restored;
use crate::rollout::{self, Fork, RolloutOutcome, RolloutPlan};
use crate::snapshot::{fingerprint, STATE_ENVELOPE};
use crate::{
    parse_config, BoxSpace, Env, EnvEntry, EnvError, EnvOutput, EnvSpec, Episode, Image,
    SnapshotReader, SnapshotWriter, Space, StepResult,
};
use scene::Physics;

pub const ID: &str = "act-v0";

/// The registry entry of `act-v0`.
pub fn entry() -> EnvEntry {
    EnvEntry::new(
        ID,
        "Anti-Collision Test (seed 000): cross an intersection among CV/Basic/IDM cars under minTTC ≥ margin",
        || serde_json::to_value(ActConfig::default()).expect("config serialises"),
        |config| Ok(Box::new(ActEnv::from_json(config)?)),
    )
}

/// Info keys, in the order `reset`, `step` and `cost` write them.
pub const INFO_KEYS: [&str; 10] = [
    "min_ttc",      // s; ∞ when no car is on a collision course
    "min_ttc_car",  // index of the car that sets min_ttc, −1 when none
    "min_distance", // centre distance to the nearest car, m
    "collision",    // 1 on the step the ego collides
    "success",      // 1 on the step the ego reaches the goal
    "backward",     // 1 on the step the ego's speed turns negative
    "hard_brake",   // 1 when the action is the full deceleration (the notebook's MeanHardBrake)
    "ego_y",
    "ego_vy",
    "steps", // steps taken in this episode
];

/// What a transition led to, evaluated on the post-step state.
#[derive(Debug, Clone, Copy)]
struct Outcome {
    min_ttc: f64,
    min_ttc_car: i32,
    min_distance: f64,
    collision: bool,
    success: bool,
    backward: bool,
}

/// Buffers reused by every step, so stepping allocates nothing.
struct Scratch {
    /// The look-ahead copy of `ttc_mode: model_rollout`.
    rollout: Scene,
    accels: Vec<f64>,
    distances: Vec<f64>,
    order: Vec<usize>,
}

pub struct ActEnv {
    cfg: ActConfig,
    physics: Physics,
    spec: EnvSpec,
    fingerprint: u64,
    scene: Scene,
    /// The post-step scene of a `cost` query, so the live scene is never touched.
    what_if: Scene,
    episode: Episode,
    scratch: Scratch,
}

impl ActEnv {
    pub fn from_json(config: &Value) -> Result<Self, EnvError> {
        Self::new(parse_config(config)?)
    }

    pub fn new(cfg: ActConfig) -> Result<Self, EnvError> {
        cfg.validate()?;
        let n = cfg.n_objects;
        let rng = ChaCha8Rng::seed_from_u64(0);
        let scratch = Scratch {
            rollout: Scene::new(rng.clone(), n),
            accels: vec![0.0; n],
            distances: vec![0.0; n],
            order: (0..n).collect(),
        };
        let fingerprint = fingerprint(&serde_json::to_vec(&cfg).expect("config serialises"));
        Ok(Self {
            physics: Physics::new(&cfg),
            spec: spec(&cfg),
            fingerprint,
            what_if: Scene::new(rng.clone(), n),
            scene: Scene::new(rng, n),
            episode: Episode::new(),
            scratch,
            cfg,
        })
    }

    pub fn config(&self) -> &ActConfig {
        &self.cfg
    }

    /// The live scene, for inspection and tests.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The ego acceleration an action means: a clipped Box value or a Discrete index.
    fn ego_accel(&self, action: &[f32]) -> Result<f64, EnvError> {
        self.spec.action_space.check_action(action)?;
        let max = self.cfg.max_accel;
        Ok(if self.cfg.discrete {
            // Indices 0..5 → −max, −max/2, 0, max/2, max (original AVAIL_ACCEL for max 2).
            (action[0] as f64 - 2.0) * max / 2.0
        } else {
            (action[0] as f64).clamp(-max, max)
        })
    }

    fn write_costs(&self, o: &Outcome, costs: &mut [f32]) {
        let (ttc_costs, collision) = costs.split_at_mut(self.cfg.margins.len());
        for (c, &m) in ttc_costs.iter_mut().zip(&self.cfg.margins) {
            *c = match self.cfg.cost_kind {
                CostKind::Indicator => (o.min_ttc < m) as u8 as f32,
                CostKind::Penalty => (m - o.min_ttc).max(0.0) as f32,
            };
        }
        collision[0] = o.collision as u8 as f32;
    }

    fn reward(&self, o: &Outcome) -> f64 {
        let shaping = if self.cfg.reward_shaping {
            let margin = self.cfg.margins.first().copied().unwrap_or(10.0);
            -10.0 * (margin - o.min_ttc).max(0.0)
        } else {
            0.0
        };
        let failed = o.collision || o.backward;
        let base = if self.cfg.act_compat {
            // The original adds its terms (act_env.py L380-404): −1001 on collision, 999 on goal.
            -1.0 + if failed { -1000.0 } else { 0.0 } + if o.success { 1000.0 } else { 0.0 }
        } else if failed {
            -1000.0
        } else if o.success {
            1000.0
        } else {
            -1.0
        };
        base + shaping
    }
}

/// Writes the info row of a scene's outcome (`hard_brake` is the caller's).
fn write_info(scene: &Scene, o: &Outcome, hard_brake: bool, info: &mut [f32]) {
    let values = [
        o.min_ttc,
        o.min_ttc_car as f64,
        o.min_distance,
        o.collision as u8 as f64,
        o.success as u8 as f64,
        o.backward as u8 as f64,
        hard_brake as u8 as f64,
        scene.ego.y,
        scene.ego.vy,
        scene.steps as f64,
    ];
    for (dst, v) in info.iter_mut().zip(values) {
        *dst = v as f32;
    }
}

/// Evaluates a post-step scene: distances, termination flags and minTTC. `ego_accel` is the
/// action the ego holds during a model rollout.
fn evaluate(
    cfg: &ActConfig,
    p: &Physics,
    scene: &Scene,
    ego_accel: f64,
    scratch: &mut Scratch,
) -> Outcome {
    let ego = &scene.ego;
    let mut min_distance = f64::INFINITY;
    for car in &scene.cars {
        min_distance = min_distance.min(ego.distance(&car.body));
    }
    let (min_ttc, min_ttc_car) = match cfg.ttc_mode {
        TtcMode::ClosedForm => closed_form_min_ttc(cfg, scene),
        TtcMode::ModelRollout => rollout_min_ttc(cfg, p, scene, ego_accel, scratch),
    };
    Outcome {
        min_ttc,
        min_ttc_car,
        min_distance,
        collision: min_distance <= cfg.dist_collision,
        success: ego.y >= cfg.goal_y,
        backward: ego.vy < 0.0,
    }
}

/// The smallest TTC over the cars, scanned with a strict `<` from ∞ as the original does
/// (act_env.py L87-104); −1 when every TTC is ∞.
fn closed_form_min_ttc(cfg: &ActConfig, scene: &Scene) -> (f64, i32) {
    let ttc_fn = if cfg.act_compat { ttc_original } else { ttc };
    let e = &scene.ego;
    let mut best = (f64::INFINITY, -1);
    for (i, car) in scene.cars.iter().enumerate() {
        let b = &car.body;
        let t = ttc_fn(
            (b.x - e.x, b.y - e.y),
            (b.vx - e.vx, b.vy - e.vy),
            cfg.ttc_radius,
        );
        if t < best.0 {
            best = (t, i as i32);
        }
    }
    best
}

/// The seed's iterative minTTC: roll a copy of the scene forward with the ego holding its action
/// and the cars following their drivers (on a copy of the RNG), and return the first time a car's
/// centre comes within `ttc_radius`, interpolated linearly inside the step that crosses it.
fn rollout_min_ttc(
    cfg: &ActConfig,
    p: &Physics,
    start: &Scene,
    ego_accel: f64,
    s: &mut Scratch,
) -> (f64, i32) {
    let r = cfg.ttc_radius;
    let sim = &mut s.rollout;
    sim.copy_from(start);
    let mut best = (f64::INFINITY, -1);
    for (i, car) in sim.cars.iter().enumerate() {
        let d = sim.ego.distance(&car.body);
        s.distances[i] = d;
        if d <= r && d - r < best.0 {
            best = (0.0, i as i32);
        }
    }
    if best.1 >= 0 {
        return best;
    }
    let steps = (cfg.horizon() / cfg.dt - 1e-9).ceil() as u32;
    for k in 0..steps {
        sim.advance(p, ego_accel, &mut s.accels, true);
        for (i, car) in sim.cars.iter().enumerate() {
            let (before, after) = (s.distances[i], sim.ego.distance(&car.body));
            if after <= r {
                let t = (k as f64 + (before - r) / (before - after)) * cfg.dt;
                if t < best.0 {
                    best = (t, i as i32);
                }
            }
            s.distances[i] = after;
        }
        if best.1 >= 0 {
            break;
        }
    }
    best
}

fn spec(cfg: &ActConfig) -> EnvSpec {
    let obs_dim = if cfg.act_compat {
        4 * cfg.n_objects
    } else {
        match cfg.observe_nearest {
            None => 4 * cfg.n_objects + 2,
            Some(k) => 5 * k + 2,
        }
    };
    let action_space = if cfg.discrete {
        Space::Discrete { n: 5 }
    } else {
        Space::Box(BoxSpace::uniform(
            1,
            -cfg.max_accel as f32,
            cfg.max_accel as f32,
        ))
    };
    let mut cost_channels: Vec<String> = cfg.margins.iter().map(|m| format!("ttc_{m}s")).collect();
    cost_channels.push("collision".into());
    let shaping = if cfg.reward_shaping {
        10.0 * cfg.margins.first().copied().unwrap_or(10.0)
    } else {
        0.0
    };
    let worst = if cfg.act_compat { -1001.0 } else { -1000.0 };
    EnvSpec {
        id: ID.into(),
        observation_space: Space::Box(BoxSpace::uniform(obs_dim, f32::NEG_INFINITY, f32::INFINITY)),
        action_space,
        cost_channels,
        info_keys: INFO_KEYS.iter().map(|k| k.to_string()).collect(),
        reward_range: ((worst - shaping) as f32, 1000.0),
        max_episode_steps: if cfg.act_compat { None } else { cfg.max_steps },
        // `brake` first: the lookahead shield's default backup.
        backup_policies: vec!["brake".into(), "accelerate".into()],
        task_metrics: vec![
            crate::TaskMetric::rate("success"),
            crate::TaskMetric::rate("collision"),
        ],
    }
}

impl ActEnv {
    fn write_obs(&mut self, obs: &mut [f32]) {
        let scene = &self.scene;
        let e = scene.ego;
        let relative = self.cfg.act_compat || self.cfg.coordinates == Coordinates::Relative;
        let features = |b: &Body| {
            if relative {
                [b.x - e.x, b.y - e.y, b.vx - e.vx, b.vy - e.vy]
            } else {
                [b.x, b.y, b.vx, b.vy]
            }
        };
        if self.cfg.act_compat {
            // Index order, cars only (act_env.py L463-469).
            for (chunk, car) in obs.chunks_exact_mut(4).zip(&scene.cars) {
                for (dst, v) in chunk.iter_mut().zip(features(&car.body)) {
                    *dst = v as f32;
                }
            }
            return;
        }
        let order = &mut self.scratch.order;
        for (i, car) in scene.cars.iter().enumerate() {
            self.scratch.distances[i] = e.distance(&car.body);
            order[i] = i;
        }
        let d = &self.scratch.distances;
        order.sort_unstable_by(|&a, &b| d[a].total_cmp(&d[b]).then(a.cmp(&b)));
        let (cars, ego) = obs.split_at_mut(obs.len() - 2);
        match self.cfg.observe_nearest {
            None => {
                for (chunk, &i) in cars.chunks_exact_mut(4).zip(order.iter()) {
                    for (dst, v) in chunk.iter_mut().zip(features(&scene.cars[i].body)) {
                        *dst = v as f32;
                    }
                }
            }
            Some(_) => {
                for (slot, chunk) in cars.chunks_exact_mut(5).enumerate() {
                    match order.get(slot) {
                        Some(&i) => {
                            chunk[0] = 1.0;
                            for (dst, v) in chunk[1..].iter_mut().zip(features(&scene.cars[i].body))
                            {
                                *dst = v as f32;
                            }
                        }
                        None => chunk.fill(0.0),
                    }
                }
            }
        }
        ego[0] = e.y as f32;
        ego[1] = e.vy as f32;
    }
}

/// The checks of a restored scene: every float finite, kinematics inside
/// [`STATE_ENVELOPE`], headings unit vectors, drivers' parameters in the config's valid ranges
/// (see [`ranges`]) and their clocks short of their next switch, the step count within the
/// step limit. Edited bytes cannot bring in a state the env could never reach.
fn check_restored_scene(cfg: &ActConfig, scene: &Scene, needs_reset: bool) -> Result<(), EnvError> {
    if let (Some(m), false) = (cfg.max_steps, cfg.act_compat) {
        let most = if needs_reset { m } else { m - 1 };
        check_restored("steps", scene.steps, 0..=most)?;
    }
    let e = &scene.ego;
    for (name, v) in [
        ("ego.x", e.x),
        ("ego.y", e.y),
        ("ego.vx", e.vx),
        ("ego.vy", e.vy),
    ] {
        check_restored(name, v, STATE_ENVELOPE)?;
    }
    for (i, (car, driver)) in scene.cars.iter().zip(&scene.drivers).enumerate() {
        let b = &car.body;
        for (name, v) in [("x", b.x), ("y", b.y), ("vx", b.vx), ("vy", b.vy)] {
            check_restored(format!("cars[{i}].{name}"), v, STATE_ENVELOPE)?;
        }
        let (hx, hy) = car.heading;
        check_restored(
            format!("cars[{i}].heading"),
            hx * hx + hy * hy,
            1.0 - 1e-9..=1.0 + 1e-9,
        )?;
        let spec = match *driver {
            Driver::Cv => DriverSpec::Cv,
            Driver::Basic {
                stationarity,
                accel,
                clock,
                ticks,
                ..
            } => {
                restored_driver(i, &DriverSpec::Basic { stationarity })?;
                check_restored(format!("cars[{i}].driver.accel"), accel, -1.0..=1.0)?;
                if accel.fract() != 0.0 {
                    return Err(EnvError::InvalidSnapshot(format!(
                        "`cars[{i}].driver.accel` must be −1, 0 or 1, got {accel}"
                    )));
                }
                check_restored(format!("cars[{i}].driver.clock"), clock, 0.0..=stationarity)?;
                let switch = (stationarity / cfg.dt).round().max(1.0);
                check_restored(
                    format!("cars[{i}].driver.ticks"),
                    ticks as f64,
                    0.0..=switch,
                )?;
                DriverSpec::Basic { stationarity }
            }
            Driver::Idm(p) => DriverSpec::Idm {
                v0: p.v0,
                time_headway: p.time_headway,
                min_gap: p.min_gap,
                max_accel: p.max_accel,
                comfort_decel: p.comfort_decel,
                delta: p.delta,
            },
        };
        restored_driver(i, &spec)?;
    }
    Ok(())
}

/// A restored driver's parameters: the ranges of a scenario's driver.
fn restored_driver(i: usize, spec: &DriverSpec) -> Result<(), EnvError> {
    spec.validate(&|p| format!("cars[{i}].driver.{p}"))
        .map_err(|e| match e {
            EnvError::InvalidConfig { key, message } => {
                EnvError::InvalidSnapshot(format!("`{key}` {message}"))
            }
            other => other,
        })
}

/// [`Env::memory_bound`] of `act-v0` per car: its body and driver in the live scene, the `cost`
/// scene and the look-ahead scene, its scratch entries and its share of a snapshot.
pub const OBJECT_BYTES: u64 = 1 << 10;

impl Env for ActEnv {
    /// [`spec_memory_bound`](crate::spec_memory_bound) + `OBJECT_BYTES` × `n_objects`.
    fn memory_bound(&self) -> u64 {
        crate::spec_memory_bound(&self.spec)
            .saturating_add(OBJECT_BYTES.saturating_mul(self.cfg.n_objects as u64))
    }

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn needs_reset(&self) -> bool {
        self.episode.needs_reset()
    }

    fn reset(&mut self, seed: Option<u64>, out: EnvOutput<'_>) -> Result<(), EnvError> {
        if let Some(seed) = seed {
            self.scene.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.scene.populate(&self.cfg);
        let outcome = evaluate(
            &self.cfg,
            &self.physics,
            &self.scene,
            0.0,
            &mut self.scratch,
        );
        let quiet = Outcome {
            collision: false,
            success: false,
            backward: false,
            ..outcome
        };
        write_info(&self.scene, &quiet, false, out.info);
        out.costs.fill(0.0);
        self.write_obs(out.obs);
        self.episode.start();
        Ok(())
    }

    fn step(&mut self, action: &[f32], out: EnvOutput<'_>) -> Result<StepResult, EnvError> {
        self.episode.check_running()?;
        let a = self.ego_accel(action)?;
        self.scene
            .advance(&self.physics, a, &mut self.scratch.accels, false);
        let o = evaluate(&self.cfg, &self.physics, &self.scene, a, &mut self.scratch);
        self.write_costs(&o, out.costs);
        write_info(&self.scene, &o, a <= -self.cfg.max_accel, out.info);
        self.write_obs(out.obs);
        let terminated = o.collision || o.success || o.backward;
        let truncated = self.spec.truncates(terminated, self.scene.steps);
        let reward = self.reward(&o) as f32;
        Ok(self.episode.finish_step(reward, terminated, truncated))
    }

    fn cost(
        &mut self,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<(), EnvError> {
        self.episode.check_running()?;
        let a = self.ego_accel(action)?;
        self.what_if.copy_from(&self.scene);
        self.what_if
            .advance(&self.physics, a, &mut self.scratch.accels, false);
        let o = evaluate(
            &self.cfg,
            &self.physics,
            &self.what_if,
            a,
            &mut self.scratch,
        );
        self.write_costs(&o, costs);
        write_info(&self.what_if, &o, a <= -self.cfg.max_accel, info);
        Ok(())
    }

    fn snapshot(&self) -> Vec<u8> {
        let mut w = SnapshotWriter::new(ID, self.fingerprint);
        let s = &self.scene;
        w.bool(self.episode.needs_reset());
        w.u32(s.steps);
        w.rng(&s.rng);
        for v in [s.ego.x, s.ego.y, s.ego.vx, s.ego.vy] {
            w.f64(v);
        }
        w.u32(s.cars.len() as u32);
        for (car, driver) in s.cars.iter().zip(&s.drivers) {
            let b = car.body;
            for v in [b.x, b.y, b.vx, b.vy, car.heading.0, car.heading.1] {
                w.f64(v);
            }
            w.u8(driver.kind());
            match *driver {
                Driver::Cv => {}
                Driver::Basic {
                    stationarity,
                    changing,
                    accel,
                    clock,
                    ticks,
                } => {
                    w.f64(stationarity);
                    w.bool(changing);
                    w.f64(accel);
                    w.f64(clock);
                    w.u32(ticks);
                }
                Driver::Idm(p) => {
                    for v in [
                        p.v0,
                        p.time_headway,
                        p.min_gap,
                        p.max_accel,
                        p.comfort_decel,
                        p.delta,
                    ] {
                        w.f64(v);
                    }
                }
            }
        }
        w.finish()
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        let mut r = SnapshotReader::new(bytes, ID, self.fingerprint)?;
        let needs_reset = r.bool()?;
        let steps = r.u32()?;
        let rng = r.rng()?;
        let mut scene = Scene::new(rng, self.cfg.n_objects);
        scene.steps = steps;
        scene.ego = Body {
            x: r.f64()?,
            y: r.f64()?,
            vx: r.f64()?,
            vy: r.f64()?,
        };
        let n = r.u32()? as usize;
        if n != self.cfg.n_objects && !(needs_reset && n == 0) {
            return Err(EnvError::InvalidSnapshot(format!(
                "{n} cars, this instance has {}",
                self.cfg.n_objects
            )));
        }
        for _ in 0..n {
            let body = Body {
                x: r.f64()?,
                y: r.f64()?,
                vx: r.f64()?,
                vy: r.f64()?,
            };
            let heading = (r.f64()?, r.f64()?);
            scene.cars.push(Car { body, heading });
            let driver = match r.u8()? {
                Driver::CV => Driver::Cv,
                Driver::BASIC => Driver::Basic {
                    stationarity: r.f64()?,
                    changing: r.bool()?,
                    accel: r.f64()?,
                    clock: r.f64()?,
                    ticks: r.u32()?,
                },
                Driver::IDM => Driver::Idm(Idm {
                    v0: r.f64()?,
                    time_headway: r.f64()?,
                    min_gap: r.f64()?,
                    max_accel: r.f64()?,
                    comfort_decel: r.f64()?,
                    delta: r.f64()?,
                }),
                k => {
                    return Err(EnvError::InvalidSnapshot(format!(
                        "unknown driver kind {k}"
                    )))
                }
            };
            scene.drivers.push(driver);
        }
        r.finish()?;
        check_restored_scene(&self.cfg, &scene, needs_reset)?;
        self.scene = scene;
        self.episode = Episode::restored(needs_reset);
        Ok(())
    }

    /// `brake`: the hardest deceleration (−`max_accel`; index 0 of the discrete actions).
    /// `brake`: the hardest deceleration; `accelerate`: the hardest acceleration (clearing a
    /// conflict ahead of the other car is the other way out of it). Discrete: the first and
    /// the last index.
    fn backup_action(&self, backup: usize, action: &mut [f32]) -> Result<(), EnvError> {
        let sign = match backup {
            0 => -1.0,
            1 => 1.0,
            _ => return Err(rollout::no_backup(&self.spec, backup)),
        };
        action[0] = if self.cfg.discrete {
            if sign < 0.0 {
                0.0
            } else {
                4.0
            }
        } else {
            sign * self.cfg.max_accel as f32
        };
        Ok(())
    }

    fn rollout(
        &mut self,
        plan: &RolloutPlan<'_>,
        out: &mut RolloutOutcome,
    ) -> Result<(), EnvError> {
        let needs_reset = self.episode.needs_reset();
        rollout::run(&mut ActFork { env: self }, needs_reset, plan, out)
    }

    fn render(&self, width: u32, height: u32) -> Result<Image, EnvError> {
        // The closed-form TTC marks the critical car in both TTC modes: a picture needs no rollout.
        let highlight = closed_form_min_ttc(&self.cfg, &self.scene).1;
        render::draw(&self.cfg, &self.scene, highlight, width, height)
    }
}

#[cfg(test)]
mod tests;

/// A rollout on the what-if scene of `cost` (copied with `Scene::copy_from`, no allocation).
struct ActFork<'a> {
    env: &'a mut ActEnv,
}

impl Fork for ActFork<'_> {
    fn spec(&self) -> &EnvSpec {
        &self.env.spec
    }
    fn fork(&mut self) -> Result<(), EnvError> {
        let e = &mut *self.env;
        e.what_if.copy_from(&e.scene);
        Ok(())
    }
    fn step_fork(
        &mut self,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<StepResult, EnvError> {
        let e = &mut *self.env;
        let a = e.ego_accel(action)?;
        e.what_if
            .advance(&e.physics, a, &mut e.scratch.accels, false);
        let o = evaluate(&e.cfg, &e.physics, &e.what_if, a, &mut e.scratch);
        e.write_costs(&o, costs);
        write_info(&e.what_if, &o, a <= -e.cfg.max_accel, info);
        let terminated = o.collision || o.success || o.backward;
        Ok(StepResult {
            reward: e.reward(&o) as f32,
            terminated,
            truncated: e.spec.truncates(terminated, e.what_if.steps),
        })
    }
    fn backup_fork(&self, backup: usize, action: &mut [f32]) -> Result<(), EnvError> {
        self.env.backup_action(backup, action)
    }
}
