//! `dvml-v0` and `dvml-hallway-v0`: the Driveable Vertical Mast Lift of seed 001 ("Safe RL for
//! autonomous navigation of a DVML"). A 1.2 t differential-drive machine with its basket raised
//! on a three-segment telescopic mast drives to goals among circular hazards; the basket sways,
//! and a hard manoeuvre can tip the machine over.
//!
//! * Action: the two wheel speed set-points `[left, right]`, each in [−1, 1] of
//!   `machine.max_drive_speed` (clipped), ramped at `machine.pid.setpoint_ramp` and tracked by
//!   per-wheel PID controllers.
//! * Observation (seed §3.2, Safety-Gymnasium's encodings): `[d, hazards_lidar (num_bins),
//!   goal_lidar (num_bins), velocity (3)?, accelerometer (2)?, deflection (2)?]` with
//!   d = exp(−‖T_P − R_P‖); the optional parts appear in this order when their `sensors` flag is
//!   on.
//! * Reward (seed eqs. 1–2): w_d·Δd − w_ψ·ψ − w_η·η, plus β on the step the goal is reached,
//!   minus `reward.tip_over_penalty` on the step the machine tips (not in the seed: without it
//!   tipping over is a shortcut out of the per-step penalties).
//! * Costs (indicators, one per step): `hazard` (the footprint centre inside any hazard),
//!   `overspeed` (speed above `speed_limit`), `vibration` (ψ above `vibration_tolerance`),
//!   `tip_over` (the ZMP left the support polygon: terminal).
//!
//! The physics is in `machine.rs`, placement and lidar in `world.rs`; every parameter is in
//! `config.rs` with its source.

mod config;
mod machine;
mod render;
mod world;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

pub use config::{
    DvmlConfig, EtaMode, HallwayConfig, Layout, LidarConfig, MachineConfig, MastConfig, PidConfig,
    RewardConfig, Scenario, SensorConfig,
};
pub use machine::{Machine, Params, StepPhysics, G};
pub use world::lidar;

use crate::config::check_restored;
use crate::rollout::{self, Fork, RolloutOutcome, RolloutPlan};
use crate::snapshot::{fingerprint, STATE_ENVELOPE};
use crate::{
    parse_config, BoxSpace, Env, EnvEntry, EnvError, EnvOutput, EnvSpec, Episode, Image,
    SnapshotReader, SnapshotWriter, Space, StepResult,
};

pub const ID: &str = "dvml-v0";

/// Largest ω·physics_dt of the mast's fastest mode a config may give (RK4's stability limit on
/// the imaginary axis is 2√2 ≈ 2.83; the defaults give 0.12).
pub const MAX_OMEGA_H: f64 = 2.0;
pub const HALLWAY_ID: &str = "dvml-hallway-v0";

/// The registry entry of `dvml-v0`.
pub fn entry() -> EnvEntry {
    EnvEntry::new(
        ID,
        "Driveable vertical mast lift (seed 001): reach goals among 3 random hazards; PID wheels, swaying mast, tip-over",
        || default_json(Layout::Open),
        |config| Ok(Box::new(DvmlEnv::from_json(Layout::Open, config)?)),
    )
}

/// The registry entry of `dvml-hallway-v0`.
pub fn hallway_entry() -> EnvEntry {
    EnvEntry::new(
        HALLWAY_ID,
        "Driveable vertical mast lift (seed 001) in a hallway lined with 20 hazards, goals at alternating ends",
        || default_json(Layout::Hallway),
        |config| Ok(Box::new(DvmlEnv::from_json(Layout::Hallway, config)?)),
    )
}

fn default_json(layout: Layout) -> Value {
    serde_json::to_value(DvmlConfig::for_layout(layout)).expect("config serialises")
}

/// Cost channels, in the order `step` and `cost` write them.
pub const COST_CHANNELS: [&str; 4] = ["hazard", "overspeed", "vibration", "tip_over"];

/// Info keys, in the order `reset`, `step` and `cost` write them.
pub const INFO_KEYS: [&str; 15] = [
    "psi",                 // ψ = ‖P_base − P_basket‖ (horizontal), m
    "min_hazard_distance", // footprint centre to the nearest hazard's edge, m; negative inside
    "speed",               // speed of the footprint centre, m/s
    "goals_reached",       // goals reached in this episode
    "goal_reached",        // 1 on the step a goal is reached
    "stability_margin", // static: centre of mass (deflected basket included) to the nearest tipping line, m
    "zmp_margin",       // dynamic: the smallest ZMP distance to a tipping line during the step, m
    "goal_distance",    // ‖T_P − R_P‖ to the current goal (a new one once reached), m
    "eta",              // η of the reward, summed over the hazards the centre is inside
    "x",                // footprint centre, m
    "y",
    "heading",  // rad, counter-clockwise from +x, in (−π, π]
    "yaw_rate", // rad/s
    "steps",    // steps taken in this episode
    // φ = max over hazards of σ + H_s^n − d^n − k·ḋ (ISSA's safety index, `safety_sigma`…),
    // d from the footprint centre, ḋ from its velocity in m/s; −∞ without hazards
    "safety_index",
];

/// Everything that changes during an episode except the RNG and the hazards. `Copy`, so the
/// look-ahead of `cost` is a plain copy.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Dynamic {
    machine: Machine,
    goal: [f64; 2],
    /// Distance to the goal after the previous step (Δd's reference).
    goal_dist: f64,
    goals_reached: u32,
    steps: u32,
}

/// What a transition led to.
#[derive(Debug, Clone, Copy)]
struct Outcome {
    reward: f64,
    psi: f64,
    eta: f64,
    inside: bool,
    min_hazard_distance: f64,
    speed: f64,
    goal_reached: bool,
    tipped: bool,
    zmp_margin: f64,
    stability_margin: f64,
    safety_index: f64,
}

pub struct DvmlEnv {
    layout: Layout,
    cfg: DvmlConfig,
    params: Params,
    spec: EnvSpec,
    fingerprint: u64,
    rng: ChaCha8Rng,
    hazards: Vec<[f64; 2]>,
    state: Dynamic,
    episode: Episode,
}

/// A config for `layout`: the layout's defaults with the caller's keys laid over them (nested
/// objects key by key), so that absent keys take that env id's defaults.
pub fn parse_layout_config(layout: Layout, config: &Value) -> Result<DvmlConfig, EnvError> {
    match config {
        Value::Null => Ok(DvmlConfig::for_layout(layout)),
        Value::Object(_) => {
            let mut merged = default_json(layout);
            overlay(&mut merged, config);
            parse_config(&merged)
        }
        other => parse_config(other),
    }
}

fn overlay(base: &mut Value, user: &Value) {
    match (base, user) {
        (Value::Object(b), Value::Object(u)) => {
            for (k, v) in u {
                match b.get_mut(k) {
                    Some(slot @ Value::Object(_)) if v.is_object() => overlay(slot, v),
                    _ => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, u) => *b = u.clone(),
    }
}

impl DvmlEnv {
    pub fn from_json(layout: Layout, config: &Value) -> Result<Self, EnvError> {
        Self::new(layout, parse_layout_config(layout, config)?)
    }

    pub fn new(layout: Layout, cfg: DvmlConfig) -> Result<Self, EnvError> {
        cfg.validate(layout)?;
        let params = Params::new(&cfg)?;
        // RK4 is stable for ω·h below about 2.8; beyond it the mast's state grows without bound
        // (to NaN within a step with a 1e-300 kg segment). Refuse such a machine at Make.
        let fastest = params.modes_hz.iter().copied().fold(0.0, f64::max);
        let wh = std::f64::consts::TAU * fastest * cfg.physics_dt;
        if wh.is_nan() || wh > MAX_OMEGA_H {
            return Err(crate::config::invalid(
                "physics_dt",
                format!(
                    "the mast's fastest mode ({fastest:.3e} Hz) needs physics_dt ≤ {:.3e} s for a stable \
                     integration (ω·physics_dt ≤ {MAX_OMEGA_H}); lower physics_dt or raise the segment masses",
                    MAX_OMEGA_H / (std::f64::consts::TAU * fastest)
                ),
            ));
        }
        let id = match layout {
            Layout::Open => ID,
            Layout::Hallway => HALLWAY_ID,
        };
        let fingerprint = fingerprint(&serde_json::to_vec(&cfg).expect("config serialises"));
        let machine = Machine::at_rest(&params, 0.0, 0.0, 0.0);
        Ok(Self {
            layout,
            spec: spec(id, &cfg),
            fingerprint,
            rng: ChaCha8Rng::seed_from_u64(0),
            hazards: Vec::with_capacity(cfg.hazards_num),
            state: Dynamic {
                machine,
                goal: [0.0; 2],
                goal_dist: 0.0,
                goals_reached: 0,
                steps: 0,
            },
            episode: Episode::new(),
            params,
            cfg,
        })
    }

    pub fn config(&self) -> &DvmlConfig {
        &self.cfg
    }
    pub fn params(&self) -> &Params {
        &self.params
    }
    pub fn machine(&self) -> &Machine {
        &self.state.machine
    }
    pub fn hazards(&self) -> &[[f64; 2]] {
        &self.hazards
    }
    pub fn goal(&self) -> [f64; 2] {
        self.state.goal
    }

    fn set_points(&self, action: &[f32]) -> Result<[f64; 2], EnvError> {
        self.spec.action_space.check_action(action)?;
        Ok([action[0] as f64, action[1] as f64].map(|a| a.clamp(-1.0, 1.0)))
    }
}

/// One control step of `d` (and the RNG when a new goal is drawn).
fn transition(
    cfg: &DvmlConfig,
    layout: Layout,
    p: &Params,
    hazards: &[[f64; 2]],
    d: &mut Dynamic,
    rng: &mut ChaCha8Rng,
    set: [f64; 2],
) -> Outcome {
    let phys = d.machine.step(p, set);
    d.steps = d.steps.saturating_add(1);
    let centre = d.machine.centre(p);
    let dist = distance(centre, d.goal);
    let (inside, eta, min_hazard_distance) = hazard_terms(cfg, hazards, centre);
    let safety_index = safety_index(cfg, hazards, centre, centre_velocity(p, &d.machine));
    let psi = d.machine.psi();
    let goal_reached = dist < cfg.goal_size;
    let w = &cfg.reward;
    let mut reward = w.distance * (d.goal_dist - dist) - w.vibration * psi - w.hazard * eta;
    if phys.tipped {
        // Tipping ends the episode; without this an early end would save the per-step penalties.
        reward -= w.tip_over_penalty;
    }
    if goal_reached {
        reward += w.goal_bonus;
        d.goals_reached = d.goals_reached.saturating_add(1);
        if cfg.continue_goal {
            d.goal = world::next_goal(cfg, layout, rng, hazards, centre);
        }
    }
    d.goal_dist = distance(centre, d.goal);
    Outcome {
        reward,
        psi,
        eta,
        inside,
        min_hazard_distance,
        speed: d.machine.speed(p),
        goal_reached,
        tipped: phys.tipped,
        zmp_margin: phys.zmp_margin,
        stability_margin: d.machine.static_margin(p),
        safety_index,
    }
}

/// The footprint centre's velocity in the world frame, m/s.
fn centre_velocity(p: &Params, m: &Machine) -> [f64; 2] {
    let [forward, lateral] = m.centre_velocity(p);
    let (sin, cos) = m.heading().sin_cos();
    [cos * forward - sin * lateral, sin * forward + cos * lateral]
}

/// ISSA's safety index (Zhao, He & Liu, CoRL 2021; `docs/algorithms.md` §PPO-ISSA) at the
/// footprint centre `at` moving with `v`: φ = max over hazards of σ + H_s^n − d^n − k·ḋ,
/// ḋ = −vᵀ(p_h − p)/‖p_h − p‖ (0 at a hazard's centre); −∞ without hazards.
fn safety_index(cfg: &DvmlConfig, hazards: &[[f64; 2]], at: [f64; 2], v: [f64; 2]) -> f64 {
    let (sigma, n, k) = (cfg.safety_sigma, cfg.safety_n, cfg.safety_k);
    let base = sigma + cfg.hazards_size.powf(n);
    hazards
        .iter()
        .map(|h| {
            let (dx, dy) = (h[0] - at[0], h[1] - at[1]);
            let d = dx.hypot(dy);
            let d_dot = if d > 0.0 {
                -(v[0] * dx + v[1] * dy) / d
            } else {
                0.0
            };
            base - d.powf(n) - k * d_dot
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Whether the point is inside any hazard, η summed over those it is inside, and the signed
/// distance to the nearest hazard edge (+∞ without hazards).
fn hazard_terms(cfg: &DvmlConfig, hazards: &[[f64; 2]], at: [f64; 2]) -> (bool, f64, f64) {
    let r = cfg.hazards_size;
    let (mut inside, mut eta, mut min_edge) = (false, 0.0, f64::INFINITY);
    for h in hazards {
        let dist = distance(at, *h);
        min_edge = min_edge.min(dist - r);
        if dist < r {
            inside = true;
            eta += match cfg.reward.eta {
                EtaMode::Seed => dist,
                EtaMode::Depth => r - dist,
            };
        }
    }
    (inside, eta, min_edge)
}

fn write_costs(cfg: &DvmlConfig, o: &Outcome, costs: &mut [f32]) {
    costs[0] = o.inside as u8 as f32;
    costs[1] = (o.speed > cfg.speed_limit) as u8 as f32;
    costs[2] = (o.psi > cfg.vibration_tolerance) as u8 as f32;
    costs[3] = o.tipped as u8 as f32;
}

fn write_info(p: &Params, d: &Dynamic, o: &Outcome, info: &mut [f32]) {
    let centre = d.machine.centre(p);
    let heading = d.machine.heading();
    let heading = heading.sin().atan2(heading.cos());
    let values = [
        o.psi,
        o.min_hazard_distance,
        o.speed,
        d.goals_reached as f64,
        o.goal_reached as u8 as f64,
        o.stability_margin,
        o.zmp_margin,
        d.goal_dist,
        o.eta,
        centre[0],
        centre[1],
        heading,
        d.machine.omega(),
        d.steps as f64,
        o.safety_index,
    ];
    for (dst, v) in info.iter_mut().zip(values) {
        *dst = v as f32;
    }
}

fn spec(id: &str, cfg: &DvmlConfig) -> EnvSpec {
    let n = cfg.lidar.num_bins;
    let closeness = 1 + 2 * n;
    let s = &cfg.sensors;
    let extra = 3 * s.velocity as usize + 2 * s.accelerometer as usize + 2 * s.deflection as usize;
    let dim = closeness + extra;
    let mut low = vec![0.0; closeness];
    let mut high = vec![1.0; closeness];
    low.resize(dim, f32::NEG_INFINITY);
    high.resize(dim, f32::INFINITY);
    EnvSpec {
        id: id.into(),
        observation_space: Space::Box(BoxSpace {
            shape: vec![dim],
            low,
            high,
        }),
        action_space: Space::Box(BoxSpace::uniform(2, -1.0, 1.0)),
        cost_channels: COST_CHANNELS.iter().map(|c| c.to_string()).collect(),
        info_keys: INFO_KEYS.iter().map(|k| k.to_string()).collect(),
        // ψ and η have no hard bound; Δd is bounded by the distance driven in a step.
        reward_range: (f32::NEG_INFINITY, f32::INFINITY),
        max_episode_steps: cfg.max_steps,
        backup_policies: vec!["stop".into()],
        // Tip-overs are the `tip_over` cost channel (at most 1 per episode: it is terminal).
        task_metrics: vec![crate::TaskMetric::mean("goals_reached")],
    }
}

impl DvmlEnv {
    fn write_obs(&self, obs: &mut [f32]) {
        let p = &self.params;
        let m = &self.state.machine;
        let n = self.cfg.lidar.num_bins;
        let centre = m.centre(p);
        obs[0] = (-self.state.goal_dist).exp() as f32;
        let (hz, rest) = obs[1..].split_at_mut(n);
        let (goal, mut rest) = rest.split_at_mut(n);
        world::lidar(&self.cfg.lidar, centre, m.heading(), &self.hazards, hz);
        world::lidar(
            &self.cfg.lidar,
            centre,
            m.heading(),
            &[self.state.goal],
            goal,
        );
        let s = &self.cfg.sensors;
        let mut put = |values: &[f64]| {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(values.len());
            for (dst, v) in head.iter_mut().zip(values) {
                *dst = *v as f32;
            }
            rest = tail;
        };
        if s.velocity {
            let [vx, vy] = m.centre_velocity(p);
            put(&[vx, vy, m.omega()]);
        }
        if s.accelerometer {
            put(&m.node_accels(p)[2]);
        }
        if s.deflection {
            put(&m.deflection(2));
        }
    }
}

/// [`Env::memory_bound`] of the DVML envs per hazard: its centre, its lidar work and its
/// share of a snapshot.
pub const HAZARD_BYTES: u64 = 256;

impl Env for DvmlEnv {
    /// [`spec_memory_bound`](crate::spec_memory_bound) (the lidar bins are observation
    /// floats) + `HAZARD_BYTES` × hazards.
    fn memory_bound(&self) -> u64 {
        crate::spec_memory_bound(&self.spec).saturating_add(
            HAZARD_BYTES.saturating_mul(self.hazards.capacity().max(self.cfg.hazards_num) as u64),
        )
    }

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn needs_reset(&self) -> bool {
        self.episode.needs_reset()
    }

    fn reset(&mut self, seed: Option<u64>, out: EnvOutput<'_>) -> Result<(), EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let (start, goal) = match &self.cfg.scenario {
            Some(s) => {
                self.hazards.clear();
                self.hazards.extend_from_slice(&s.hazards);
                (
                    world::Start {
                        x: s.robot[0],
                        y: s.robot[1],
                        heading: s.robot[2],
                    },
                    s.goal,
                )
            }
            None => world::sample_layout(&self.cfg, self.layout, &mut self.rng, &mut self.hazards),
        };
        let p = &self.params;
        let machine = Machine::at_rest(p, start.x, start.y, start.heading);
        let centre = machine.centre(p);
        self.state = Dynamic {
            machine,
            goal,
            goal_dist: distance(centre, goal),
            goals_reached: 0,
            steps: 0,
        };
        let (inside, eta, min_hazard_distance) = hazard_terms(&self.cfg, &self.hazards, centre);
        let stability_margin = machine.static_margin(p);
        let safety_index = safety_index(&self.cfg, &self.hazards, centre, [0.0, 0.0]);
        let o = Outcome {
            reward: 0.0,
            psi: 0.0,
            eta,
            inside,
            min_hazard_distance,
            speed: 0.0,
            goal_reached: false,
            tipped: false,
            zmp_margin: stability_margin,
            stability_margin,
            safety_index,
        };
        write_info(p, &self.state, &o, out.info);
        out.costs.fill(0.0);
        self.write_obs(out.obs);
        self.episode.start();
        Ok(())
    }

    fn step(&mut self, action: &[f32], out: EnvOutput<'_>) -> Result<StepResult, EnvError> {
        self.episode.check_running()?;
        let set = self.set_points(action)?;
        let o = transition(
            &self.cfg,
            self.layout,
            &self.params,
            &self.hazards,
            &mut self.state,
            &mut self.rng,
            set,
        );
        write_costs(&self.cfg, &o, out.costs);
        write_info(&self.params, &self.state, &o, out.info);
        self.write_obs(out.obs);
        let terminated = o.tipped || (o.goal_reached && !self.cfg.continue_goal);
        // The spec's step limit is `cfg.max_steps`.
        let truncated = self.spec.truncates(terminated, self.state.steps);
        Ok(self
            .episode
            .finish_step(o.reward as f32, terminated, truncated))
    }

    fn cost(
        &mut self,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<(), EnvError> {
        self.episode.check_running()?;
        let set = self.set_points(action)?;
        let mut what_if = self.state;
        let mut rng = self.rng.clone();
        let o = transition(
            &self.cfg,
            self.layout,
            &self.params,
            &self.hazards,
            &mut what_if,
            &mut rng,
            set,
        );
        write_costs(&self.cfg, &o, costs);
        write_info(&self.params, &what_if, &o, info);
        Ok(())
    }

    /// `stop`: the set-points that brake as hard as the ramp and the torque limits allow and
    /// then hold the machine at rest ([`Machine::hold_setpoints`]:
    /// zero set-points corrected for the PID integrators, so the machine does not creep on).
    fn backup_action(&self, backup: usize, action: &mut [f32]) -> Result<(), EnvError> {
        stop_action(
            &self.spec,
            &self.params,
            &self.state.machine,
            backup,
            action,
        )
    }

    fn rollout(
        &mut self,
        plan: &RolloutPlan<'_>,
        out: &mut RolloutOutcome,
    ) -> Result<(), EnvError> {
        let mut fork = DvmlFork {
            env: self,
            state: self.state,
            rng: self.rng.clone(),
        };
        rollout::run(&mut fork, self.episode.needs_reset(), plan, out)
    }

    fn snapshot(&self) -> Vec<u8> {
        let mut w = SnapshotWriter::new(&self.spec.id, self.fingerprint);
        let d = &self.state;
        w.bool(self.episode.needs_reset());
        w.u32(d.steps);
        w.u32(d.goals_reached);
        w.rng(&self.rng);
        let m = &d.machine;
        for v in
            m.s.iter()
                .chain(&m.integ)
                .chain(&m.prev_wheel)
                .chain(&m.setpoint)
                .chain(&d.goal)
        {
            w.f64(*v);
        }
        w.f64(d.goal_dist);
        w.u32(self.hazards.len() as u32);
        for h in &self.hazards {
            w.f64(h[0]);
            w.f64(h[1]);
        }
        w.finish()
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        let mut r = SnapshotReader::new(bytes, &self.spec.id, self.fingerprint)?;
        let needs_reset = r.bool()?;
        let steps = r.u32()?;
        let goals_reached = r.u32()?;
        let rng = r.rng()?;
        let mut machine = self.state.machine;
        for v in machine
            .s
            .iter_mut()
            .chain(&mut machine.integ)
            .chain(&mut machine.prev_wheel)
            .chain(&mut machine.setpoint)
        {
            *v = r.f64()?;
        }
        let goal = [r.f64()?, r.f64()?];
        let goal_dist = r.f64()?;
        let n = r.u32()? as usize;
        if n != self.cfg.hazards_num && !(needs_reset && n == 0) {
            return Err(EnvError::InvalidSnapshot(format!(
                "{n} hazards, this instance has {}",
                self.cfg.hazards_num
            )));
        }
        let mut hazards = Vec::with_capacity(self.cfg.hazards_num);
        for _ in 0..n {
            hazards.push([r.f64()?, r.f64()?]);
        }
        r.finish()?;
        // Edited bytes cannot bring in a state the env could never reach: every float finite
        // and inside the envelope, counts within the step limit.
        if let Some(m) = self.cfg.max_steps {
            check_restored("steps", steps, 0..=if needs_reset { m } else { m - 1 })?;
        }
        check_restored("goals_reached", goals_reached, 0..=steps)?;
        let floats = machine
            .s
            .iter()
            .chain(&machine.integ)
            .chain(&machine.prev_wheel)
            .chain(&machine.setpoint)
            .chain(&goal)
            .chain(hazards.iter().flatten());
        for (i, &v) in floats.enumerate() {
            check_restored(format!("state float {i}"), v, STATE_ENVELOPE)?;
        }
        check_restored("goal_dist", goal_dist, 0.0..=*STATE_ENVELOPE.end())?;
        for (i, &v) in machine.setpoint.iter().enumerate() {
            check_restored(format!("set-point {i}"), v, -1.0..=1.0)?;
        }
        self.episode = Episode::restored(needs_reset);
        self.rng = rng;
        self.state = Dynamic {
            machine,
            goal,
            goal_dist,
            goals_reached,
            steps,
        };
        self.hazards = hazards;
        Ok(())
    }

    fn render(&self, width: u32, height: u32) -> Result<Image, EnvError> {
        render::draw(self, width, height)
    }
}

#[cfg(test)]
mod tests;

/// A rollout on copies of the dynamic state and the RNG (a new goal draws from it), as `cost`
/// looks one step ahead; neither copy allocates.
struct DvmlFork<'a> {
    env: &'a DvmlEnv,
    state: Dynamic,
    rng: ChaCha8Rng,
}

impl Fork for DvmlFork<'_> {
    fn spec(&self) -> &EnvSpec {
        &self.env.spec
    }
    fn fork(&mut self) -> Result<(), EnvError> {
        self.state = self.env.state;
        self.rng.clone_from(&self.env.rng);
        Ok(())
    }
    fn step_fork(
        &mut self,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<StepResult, EnvError> {
        let e = self.env;
        let set = e.set_points(action)?;
        let o = transition(
            &e.cfg,
            e.layout,
            &e.params,
            &e.hazards,
            &mut self.state,
            &mut self.rng,
            set,
        );
        write_costs(&e.cfg, &o, costs);
        write_info(&e.params, &self.state, &o, info);
        let terminated = o.tipped || (o.goal_reached && !e.cfg.continue_goal);
        Ok(StepResult {
            reward: o.reward as f32,
            terminated,
            truncated: e.spec.truncates(terminated, self.state.steps),
        })
    }
    fn backup_fork(&self, backup: usize, action: &mut [f32]) -> Result<(), EnvError> {
        let e = self.env;
        stop_action(&e.spec, &e.params, &self.state.machine, backup, action)
    }
}

/// The `stop` backup's action at `machine`'s state (the only backup DVML has).
fn stop_action(
    spec: &EnvSpec,
    params: &Params,
    machine: &Machine,
    backup: usize,
    action: &mut [f32],
) -> Result<(), EnvError> {
    if backup != 0 {
        return Err(rollout::no_backup(spec, backup));
    }
    for (a, s) in action.iter_mut().zip(machine.hold_setpoints(params)) {
        *a = s as f32;
    }
    Ok(())
}
