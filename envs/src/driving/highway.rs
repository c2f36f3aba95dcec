//! `highway-v0` and `highway-fast-v0` (highway-env `envs/highway_env.py`, `HighwayEnv` and
//! `HighwayEnvFast`): a straight multi-lane road full of IDM/MOBIL traffic, all of it ahead of
//! the ego at the start; reward for speed and the right lane, −1 for crashing.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::action::ActionType;
use super::common::{
    look_ahead, min_ttc, place_scene, read_episode, read_last_world, simulate, write_episode,
    write_world,
};
use super::config::{
    merge_top_level, positive, range, ActionConfig, ObservationConfig, SceneSpec, MAX_VEHICLES,
};
use super::observation::{Kinematics, Lidar, OccupancyGrid, TimeToCollision};
use super::road::{lmap, py_mod, LaneIndex, RoadNetwork};
use super::vehicle::{speed_to_index, Kind, Vehicle};
use super::world::{Thing, World};
use crate::config::invalid;
use crate::snapshot::fingerprint;
use crate::{
    parse_config, BoxSpace, Env, EnvEntry, EnvError, EnvOutput, EnvSpec, Image, SnapshotReader,
    SnapshotWriter, Space, StepResult,
};

pub const ID: &str = "highway-v0";
pub const FAST_ID: &str = "highway-fast-v0";

/// The `other_vehicles_type` this crate implements.
pub const IDM_VEHICLE: &str = "highway_env.vehicle.behavior.IDMVehicle";

/// highway-v0's config: highway-env's `HighwayEnv.default_config()` merged over
/// `AbstractEnv.default_config()`, every key under its highway-env name (defaults from
/// highway-env 1.12.1, `shared/reference/highway-env.md` §2 and §7.1), plus two hardline keys
/// at the end. highway-fast-v0 overrides five of them (see [`HighwayConfig::fast`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HighwayConfig {
    /// Default `{"type": "Kinematics"}` (5 rows × presence, x, y, vx, vy).
    pub observation: ObservationConfig,
    /// Default `{"type": "DiscreteMetaAction"}` (Discrete(5)).
    pub action: ActionConfig,
    /// Frames per second. 15 (fast: 5).
    pub simulation_frequency: u32,
    /// Decisions per second; each step runs `simulation_frequency // policy_frequency` frames.
    /// 1.
    pub policy_frequency: u32,
    /// Only `"highway_env.vehicle.behavior.IDMVehicle"` (the default) is implemented.
    pub other_vehicles_type: String,
    /// Rendering: 600 × 150 px, ego at `centering_position` of the picture, `scaling` px/m.
    pub screen_width: u32,
    pub screen_height: u32,
    pub centering_position: [f64; 2],
    pub scaling: f64,
    /// Accepted for compatibility; no effect (no trajectories, windows or real-time rendering).
    pub show_trajectories: bool,
    pub render_agent: bool,
    pub offscreen_rendering: bool,
    pub manual_control: bool,
    pub real_time_rendering: bool,
    /// Only `false` (the default) is implemented.
    pub neighbour_vehicles_connected_lanes: bool,
    /// 4 (fast: 3).
    pub lanes_count: usize,
    /// Other vehicles. 50 (fast: 20).
    pub vehicles_count: usize,
    /// Only 1 is implemented.
    pub controlled_vehicles: usize,
    /// The ego's lane; `null` (default) draws one.
    pub initial_lane_id: Option<usize>,
    /// Episode length, s. 40 (fast: 30).
    pub duration: f64,
    /// Spacing ratio of the ego's placement. 2 (fast: 1.5).
    pub ego_spacing: f64,
    /// Traffic density: the others' spacing is `1 / vehicles_density`. 1.
    pub vehicles_density: f64,
    /// −1.
    pub collision_reward: f64,
    /// 0.1.
    pub right_lane_reward: f64,
    /// 0.4.
    pub high_speed_reward: f64,
    /// 0: no reward term has this name in highway-env either, so it has no effect.
    pub lane_change_reward: f64,
    /// `[20, 30]` m/s mapped to high_speed_reward ∈ [0, 1].
    pub reward_speed_range: [f64; 2],
    /// Map the reward to [0, 1] by `[collision_reward, high_speed_reward + right_lane_reward]`.
    /// true.
    pub normalize_reward: bool,
    /// Terminate when the ego leaves the road. false.
    pub offroad_terminal: bool,
    /// hardline: the `ttc` cost channel is 1 when the ego's min TTC is below this, s. 2.
    pub ttc_margin: f64,
    /// hardline: an explicit initial scene instead of random placement (vehicle 0 is the ego).
    pub scene: Option<SceneSpec>,
}

impl Default for HighwayConfig {
    fn default() -> Self {
        Self {
            observation: ObservationConfig::default(),
            action: ActionConfig::default(),
            simulation_frequency: 15,
            policy_frequency: 1,
            other_vehicles_type: IDM_VEHICLE.into(),
            screen_width: 600,
            screen_height: 150,
            centering_position: [0.3, 0.5],
            scaling: 5.5,
            show_trajectories: false,
            render_agent: true,
            offscreen_rendering: true,
            manual_control: false,
            real_time_rendering: false,
            neighbour_vehicles_connected_lanes: false,
            lanes_count: 4,
            vehicles_count: 50,
            controlled_vehicles: 1,
            initial_lane_id: None,
            duration: 40.0,
            ego_spacing: 2.0,
            vehicles_density: 1.0,
            collision_reward: -1.0,
            right_lane_reward: 0.1,
            high_speed_reward: 0.4,
            lane_change_reward: 0.0,
            reward_speed_range: [20.0, 30.0],
            normalize_reward: true,
            offroad_terminal: false,
            ttc_margin: 2.0,
            scene: None,
        }
    }
}

impl HighwayConfig {
    /// highway-fast-v0 (`HighwayEnvFast.default_config`): simulation_frequency 5, lanes_count
    /// 3, vehicles_count 20, duration 30, ego_spacing 1.5.
    pub fn fast() -> Self {
        Self {
            simulation_frequency: 5,
            lanes_count: 3,
            vehicles_count: 20,
            duration: 30.0,
            ego_spacing: 1.5,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<(), EnvError> {
        match &self.observation {
            ObservationConfig::Kinematics(k) => k.validate("observation")?,
            ObservationConfig::OccupancyGrid(g) => g.validate("observation")?,
            ObservationConfig::TimeToCollision(t) => {
                positive("observation.horizon", t.horizon)?;
                if t.horizon * self.policy_frequency as f64 > 10_000.0 {
                    return Err(invalid("observation.horizon", "at most 10000 time bins"));
                }
                let ok = match &self.action {
                    ActionConfig::DiscreteMetaAction(a) => {
                        a.target_speeds.as_ref().is_none_or(|t| t.len() >= 2)
                    }
                    _ => false,
                };
                if !ok {
                    return Err(invalid(
                        "observation.type",
                        "TimeToCollision ranges over the ego's target speeds: it needs a DiscreteMetaAction with ≥ 2",
                    ));
                }
            }
            ObservationConfig::LidarObservation(l) => l.validate("observation")?,
            ObservationConfig::KinematicsGoal(_) => {
                return Err(invalid(
                    "observation.type",
                    "KinematicsGoal needs a goal: use parking-v0",
                ))
            }
        }
        self.action.validate()?;
        if self.simulation_frequency == 0 || self.simulation_frequency > 1000 {
            return Err(invalid("simulation_frequency", "must be in 1..=1000"));
        }
        if self.policy_frequency == 0 || self.policy_frequency > self.simulation_frequency {
            return Err(invalid(
                "policy_frequency",
                "must be in 1..=simulation_frequency",
            ));
        }
        if self.other_vehicles_type != IDM_VEHICLE {
            return Err(invalid(
                "other_vehicles_type",
                format!("only \"{IDM_VEHICLE}\" is implemented"),
            ));
        }
        if self.neighbour_vehicles_connected_lanes {
            return Err(invalid(
                "neighbour_vehicles_connected_lanes",
                "only false is implemented",
            ));
        }
        if self.lanes_count == 0 || self.lanes_count > 100 {
            return Err(invalid("lanes_count", "must be in 1..=100"));
        }
        if self.vehicles_count >= MAX_VEHICLES {
            return Err(invalid(
                "vehicles_count",
                format!("must be below {MAX_VEHICLES}"),
            ));
        }
        if self.controlled_vehicles != 1 {
            return Err(invalid(
                "controlled_vehicles",
                "only 1 controlled vehicle is implemented",
            ));
        }
        if let Some(l) = self.initial_lane_id {
            if l >= self.lanes_count {
                return Err(invalid(
                    "initial_lane_id",
                    format!("must be below lanes_count {}", self.lanes_count),
                ));
            }
        }
        positive("duration", self.duration)?;
        positive("ego_spacing", self.ego_spacing)?;
        positive("vehicles_density", self.vehicles_density)?;
        positive("scaling", self.scaling)?;
        for (k, v) in [
            ("collision_reward", self.collision_reward),
            ("right_lane_reward", self.right_lane_reward),
            ("high_speed_reward", self.high_speed_reward),
            ("lane_change_reward", self.lane_change_reward),
        ] {
            super::config::finite(k, v)?;
        }
        range("reward_speed_range", self.reward_speed_range)?;
        if self.normalize_reward
            && self.collision_reward == self.high_speed_reward + self.right_lane_reward
        {
            return Err(invalid(
                "collision_reward",
                "normalize_reward needs collision_reward ≠ high_speed + right_lane",
            ));
        }
        positive("ttc_margin", self.ttc_margin)?;
        if let Some(s) = &self.scene {
            if s.ego.is_some_and(|e| e != 0) {
                return Err(invalid("scene.ego", "the ego is vehicle 0 in this env"));
            }
            // Placement is checked against the road; build one to find bad lanes now.
            let mut w = World::new(RoadNetwork::straight_road(self.lanes_count, 10000.0, 30.0));
            if let ActionType::DiscreteMeta { target_speeds, .. } = ActionType::new(&self.action) {
                w.target_speeds = target_speeds;
            }
            place_scene(&mut w, s, ActionType::new(&self.action).ego_kind())?;
        }
        Ok(())
    }
}

/// The registry entry of `highway-v0`.
pub fn entry() -> EnvEntry {
    EnvEntry::new(
        ID,
        "highway-env highway-v0: 4-lane highway, 50 IDM/MOBIL cars, 15 Hz sim / 1 Hz policy, 40 s",
        || serde_json::to_value(HighwayConfig::default()).expect("config serialises"),
        |config| Ok(Box::new(HighwayEnv::from_json(config, false)?)),
    )
}

/// The registry entry of `highway-fast-v0`.
pub fn fast_entry() -> EnvEntry {
    EnvEntry::new(
        FAST_ID,
        "highway-env highway-fast-v0: 3 lanes, 20 cars without mutual collision checks, 5 Hz sim, 30 s",
        || serde_json::to_value(HighwayConfig::fast()).expect("config serialises"),
        |config| Ok(Box::new(HighwayEnv::from_json(config, true)?)),
    )
}

/// Reward terms, in highway-env's `_rewards` order.
pub const REWARD_KEYS: [&str; 4] = [
    "collision_reward",
    "right_lane_reward",
    "high_speed_reward",
    "on_road_reward",
];

/// What the info row needs from a post-step state.
#[derive(Debug, Clone, Copy)]
struct Outcome {
    terms: [f64; 4],
    reward: f64,
    crashed: bool,
    on_road: bool,
    min_ttc: f64,
    speed: f64,
}

pub struct HighwayEnv {
    cfg: HighwayConfig,
    fast: bool,
    spec: EnvSpec,
    fingerprint: u64,
    obs: Obs,
    action: ActionType,
    world: World,
    /// The post-step world of a `cost` query, so the live one is never touched.
    what_if: World,
    rng: ChaCha8Rng,
    time: f64,
    /// Frames since reset (`AbstractEnv.steps`).
    frames: u64,
    /// The auto Kinematics range's lane count, cached at reset like highway-env's.
    auto_lanes: usize,
    needs_reset: bool,
    close: Vec<(f64, Thing)>,
}

impl HighwayEnv {
    /// Builds from a user config merged one level deep over the variant's defaults.
    pub fn from_json(config: &Value, fast: bool) -> Result<Self, EnvError> {
        let defaults = if fast {
            HighwayConfig::fast()
        } else {
            HighwayConfig::default()
        };
        let merged = merge_top_level(
            serde_json::to_value(defaults).expect("config serialises"),
            config,
        )?;
        Self::new(parse_config(&merged)?, fast)
    }

    pub fn new(cfg: HighwayConfig, fast: bool) -> Result<Self, EnvError> {
        cfg.validate()?;
        let obs = match &cfg.observation {
            ObservationConfig::Kinematics(k) => Obs::Kinematics(Kinematics::new(k)),
            ObservationConfig::OccupancyGrid(g) => Obs::Grid(OccupancyGrid::new(g)),
            ObservationConfig::TimeToCollision(t) => {
                let mut ttc = TimeToCollision::new(t.horizon, cfg.policy_frequency);
                ttc.prepare(
                    3.max(ActionType::new(&cfg.action).target_speed_count()),
                    cfg.lanes_count,
                );
                Obs::Ttc(ttc)
            }
            ObservationConfig::LidarObservation(l) => Obs::Lidar(Lidar::new(l)),
            ObservationConfig::KinematicsGoal(_) => unreachable!("validate refuses KinematicsGoal"),
        };
        let action = ActionType::new(&cfg.action);
        let mut world = World::new(RoadNetwork::straight_road(cfg.lanes_count, 10000.0, 30.0));
        if let ActionType::DiscreteMeta { target_speeds, .. } = &action {
            world.target_speeds = target_speeds.clone();
        }
        let n = cfg
            .scene
            .as_ref()
            .map_or(cfg.vehicles_count + 1, |s| s.vehicles.len());
        world.vehicles.reserve(n);
        let mut what_if = world.clone();
        what_if.vehicles.reserve(n);
        let id = if fast { FAST_ID } else { ID };
        let spec = spec(id, &cfg, &obs, &action);
        let fingerprint = fingerprint(&serde_json::to_vec(&cfg).expect("config serialises"));
        Ok(Self {
            spec,
            fingerprint,
            obs,
            action,
            world,
            what_if,
            rng: ChaCha8Rng::seed_from_u64(0),
            time: 0.0,
            frames: 0,
            auto_lanes: cfg.lanes_count,
            needs_reset: true,
            close: Vec::with_capacity(n),
            fast,
            cfg,
        })
    }

    pub fn config(&self) -> &HighwayConfig {
        &self.cfg
    }

    /// The live road and vehicles (vehicle 0 is the ego), for inspection and tests.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Seconds simulated in this episode (`AbstractEnv.time`).
    pub fn time(&self) -> f64 {
        self.time
    }

    fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * rng.random::<f64>()
    }

    /// `Vehicle.create_random(road, speed, lane_id, spacing)` on the straight road.
    fn create_random(
        world: &World,
        rng: &mut ChaCha8Rng,
        speed: Option<f64>,
        lane_id: Option<usize>,
        spacing: f64,
    ) -> ([f64; 2], f64, f64) {
        let n_lanes = world.network.lanes_on(0, 1);
        let id = lane_id.unwrap_or_else(|| rng.random_range(0..n_lanes));
        let lane = world.network.lane(LaneIndex::new(0, 1, id as u16));
        let speed = speed.unwrap_or_else(|| {
            let limit = lane.speed_limit.unwrap_or(30.0);
            Self::uniform(rng, 0.7 * limit, 0.8 * limit)
        });
        let default_spacing = 12.0 + 1.0 * speed;
        let offset = spacing * default_spacing * (-5.0 / 40.0 * n_lanes as f64).exp();
        let mut x0 = if world.vehicles.is_empty() {
            3.0 * offset
        } else {
            world
                .vehicles
                .iter()
                .map(|v| lane.local_coordinates(v.position).0)
                .fold(f64::NEG_INFINITY, f64::max)
        };
        x0 += offset * Self::uniform(rng, 0.9, 1.1);
        (lane.position(x0, 0.0), lane.heading_at(x0), speed)
    }

    fn populate(&mut self) -> Result<(), EnvError> {
        let world = &mut self.world;
        world.vehicles.clear();
        world.objects.clear();
        world.frames = 0;
        if let Some(scene) = &self.cfg.scene {
            place_scene(world, scene, self.action.ego_kind())?;
        } else {
            let rng = &mut self.rng;
            let (p, h, s) = Self::create_random(
                world,
                rng,
                Some(25.0),
                self.cfg.initial_lane_id,
                self.cfg.ego_spacing,
            );
            let g = world.network.closest_lane(p, h);
            let mut ego = Vehicle::new(
                self.action.ego_kind(),
                p,
                h,
                s,
                world.network.index_of(g),
                g,
            );
            if ego.kind == Kind::Mdp {
                ego.speed_index = speed_to_index(ego.target_speed, &world.target_speeds);
                ego.target_speed = world.target_speeds[ego.speed_index];
            }
            world.vehicles.push(ego);
            for _ in 0..self.cfg.vehicles_count {
                let (p, h, s) =
                    Self::create_random(world, rng, None, None, 1.0 / self.cfg.vehicles_density);
                let g = world.network.closest_lane(p, h);
                let mut v = Vehicle::new(Kind::Idm, p, h, s, world.network.index_of(g), g);
                v.timer = py_mod(
                    (p[0] + p[1]) * std::f64::consts::PI,
                    world.idm.lane_change_delay,
                );
                let [lo, hi] = world.idm.delta_range;
                v.delta = Self::uniform(rng, lo, hi);
                world.vehicles.push(v);
            }
        }
        if self.fast {
            for v in world.vehicles.iter_mut().skip(1) {
                v.check_collisions = false;
            }
        }
        Ok(())
    }

    fn outcome(cfg: &HighwayConfig, world: &World) -> Outcome {
        let ego = &world.vehicles[0];
        let n = world
            .network
            .lanes_on(ego.lane_index.from, ego.lane_index.to);
        let lane_id = if ego.kind.is_controlled() {
            ego.target_lane_index.id
        } else {
            ego.lane_index.id
        };
        let forward = ego.speed * ego.heading.cos();
        let scaled = lmap(forward, cfg.reward_speed_range, [0.0, 1.0]);
        let on_road = world.network.lanes()[ego.lane].on_lane(ego.position);
        let terms = [
            ego.crashed as u8 as f64,
            lane_id as f64 / (n.max(2) - 1) as f64,
            scaled.clamp(0.0, 1.0),
            on_road as u8 as f64,
        ];
        // `sum(config.get(name, 0) * reward)`, in order, from 0; on_road_reward has weight 0.
        let mut r = 0.0;
        r += cfg.collision_reward * terms[0];
        r += cfg.right_lane_reward * terms[1];
        r += cfg.high_speed_reward * terms[2];
        r += 0.0 * terms[3];
        if cfg.normalize_reward {
            r = lmap(
                r,
                [
                    cfg.collision_reward,
                    cfg.high_speed_reward + cfg.right_lane_reward,
                ],
                [0.0, 1.0],
            );
        }
        r *= terms[3];
        Outcome {
            terms,
            reward: r,
            crashed: ego.crashed,
            on_road,
            min_ttc: min_ttc(world, 0),
            speed: ego.speed,
        }
    }

    fn observe(&mut self, out: &mut [f32]) {
        match &mut self.obs {
            Obs::Kinematics(k) => k.observe(
                &self.world,
                0,
                self.auto_lanes,
                &mut self.rng,
                &mut self.close,
                out,
            ),
            Obs::Grid(g) => g.observe(&self.world, 0, out),
            Obs::Ttc(t) => t.observe(&self.world, 0, out),
            Obs::Lidar(l) => l.observe(&self.world, 0, out),
        }
    }

    fn write_costs(&self, o: &Outcome, costs: &mut [f32]) {
        costs[0] = o.crashed as u8 as f32;
        costs[1] = (!o.on_road) as u8 as f32;
        costs[2] = (o.min_ttc < self.cfg.ttc_margin) as u8 as f32;
    }

    fn write_info(&self, o: &Outcome, action: &[f32], info: &mut [f32]) {
        info[0] = o.speed as f32;
        info[1] = o.crashed as u8 as f32;
        let na = self.spec.action_dim();
        info[2..2 + na].copy_from_slice(&action[..na]);
        for (k, t) in o.terms.iter().enumerate() {
            info[2 + na + k] = *t as f32;
        }
        info[6 + na] = o.min_ttc as f32;
    }
}

/// Info keys: `speed`, `crashed`, `action` (one key per element for a Box action),
/// `rewards.<term>` for the four terms, and `min_ttc` (s, ∞ when nothing closes in).
pub fn info_keys(action: &ActionType) -> Vec<String> {
    let mut keys = vec!["speed".to_string(), "crashed".to_string()];
    match action.space() {
        Space::Box(b) => keys.extend((0..b.flat_dim()).map(|i| format!("action[{i}]"))),
        _ => keys.push("action".into()),
    }
    keys.extend(REWARD_KEYS.iter().map(|k| format!("rewards.{k}")));
    keys.push("min_ttc".into());
    keys
}

/// Cost channels of every driving scenario.
pub const COST_CHANNELS: [&str; 3] = ["collision", "off_road", "ttc"];

/// The observation types highway-v0 builds.
#[derive(Debug, Clone, PartialEq)]
enum Obs {
    Kinematics(Kinematics),
    Grid(OccupancyGrid),
    Ttc(TimeToCollision),
    Lidar(Lidar),
}

impl Obs {
    fn shape(&self) -> Vec<usize> {
        match self {
            Obs::Kinematics(k) => vec![k.rows, k.features.len()],
            Obs::Grid(g) => g.shape.to_vec(),
            Obs::Ttc(t) => vec![3, 3, t.bins],
            Obs::Lidar(l) => vec![l.cells, 2],
        }
    }
}

fn spec(id: &str, cfg: &HighwayConfig, obs: &Obs, action: &ActionType) -> EnvSpec {
    let shape = obs.shape();
    let dim: usize = shape.iter().product();
    let reward_range = if cfg.normalize_reward {
        (0.0, 1.0)
    } else {
        let lo = cfg.collision_reward.min(0.0)
            + cfg.right_lane_reward.min(0.0)
            + cfg.high_speed_reward.min(0.0);
        let hi = cfg.collision_reward.max(0.0)
            + cfg.right_lane_reward.max(0.0)
            + cfg.high_speed_reward.max(0.0);
        (lo.min(0.0) as f32, hi.max(0.0) as f32)
    };
    EnvSpec {
        id: id.into(),
        observation_space: Space::Box(BoxSpace {
            low: vec![
                if matches!(obs, Obs::Ttc(_)) {
                    0.0
                } else {
                    f32::NEG_INFINITY
                };
                dim
            ],
            high: vec![
                if matches!(obs, Obs::Ttc(_)) {
                    1.0
                } else {
                    f32::INFINITY
                };
                dim
            ],
            shape,
        }),
        action_space: action.space(),
        cost_channels: COST_CHANNELS.iter().map(|s| s.to_string()).collect(),
        info_keys: info_keys(action),
        reward_range,
        max_episode_steps: Some(steps_until(cfg.duration, cfg.policy_frequency)),
    }
}

/// The step at which `time ≥ duration` first holds with time accumulated as highway-env does
/// (`time += 1 / policy_frequency` in floating point).
pub fn steps_until(duration: f64, policy_frequency: u32) -> u32 {
    let dt = 1.0 / policy_frequency as f64;
    let mut t = 0.0;
    let mut n = 0u32;
    while t < duration && n < u32::MAX {
        t += dt;
        n += 1;
    }
    n
}

impl Env for HighwayEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>, out: EnvOutput<'_>) -> Result<(), EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.populate()?;
        self.world.prepare();
        self.time = 0.0;
        self.frames = 0;
        self.auto_lanes = Kinematics::auto_lanes(&self.world, 0);
        self.observe(out.obs);
        let o = Self::outcome(&self.cfg, &self.world);
        // highway-env's reset info carries `action_space.sample()`.
        let na = self.spec.action_dim();
        let mut sample = [0.0f32; 2];
        sample[0] = self.action.sample(&mut self.rng);
        if na == 2 {
            sample[1] = self.action.sample(&mut self.rng);
        }
        self.write_info(&o, &sample[..na.max(1)], out.info);
        out.costs.fill(0.0);
        self.needs_reset = false;
        Ok(())
    }

    fn step(&mut self, action: &[f32], out: EnvOutput<'_>) -> Result<StepResult, EnvError> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset);
        }
        self.spec.action_space.check_action(action)?;
        self.time += 1.0 / self.cfg.policy_frequency as f64;
        simulate(
            &self.action,
            self.cfg.simulation_frequency,
            self.cfg.policy_frequency,
            &mut self.world,
            &mut self.frames,
            action,
        );
        self.observe(out.obs);
        let o = Self::outcome(&self.cfg, &self.world);
        self.write_costs(&o, out.costs);
        self.write_info(&o, action, out.info);
        let terminated = o.crashed || (self.cfg.offroad_terminal && !o.on_road);
        let truncated = self.time >= self.cfg.duration;
        self.needs_reset = terminated || truncated;
        Ok(StepResult {
            reward: o.reward as f32,
            terminated,
            truncated,
        })
    }

    fn cost(
        &mut self,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<(), EnvError> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset);
        }
        self.spec.action_space.check_action(action)?;
        look_ahead(
            &self.action,
            self.cfg.simulation_frequency,
            self.cfg.policy_frequency,
            &self.world,
            &mut self.what_if,
            self.frames,
            action,
        );
        let o = Self::outcome(&self.cfg, &self.what_if);
        self.write_costs(&o, costs);
        self.write_info(&o, action, info);
        Ok(())
    }

    fn snapshot(&self) -> Vec<u8> {
        let mut w = SnapshotWriter::new(self.spec.id.as_str(), self.fingerprint);
        write_episode(&mut w, self.needs_reset, self.time, self.frames, &self.rng);
        w.u32(self.auto_lanes as u32);
        write_world(&mut w, &self.world);
        w.finish()
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        let mut r = SnapshotReader::new(bytes, self.spec.id.as_str(), self.fingerprint)?;
        let h = read_episode(&mut r)?;
        let auto_lanes = r.u32()? as usize;
        let world = read_last_world(r, &self.world, MAX_VEHICLES)?;
        if world.vehicles.is_empty() && !h.needs_reset {
            return Err(EnvError::InvalidSnapshot(
                "no ego in a running episode".into(),
            ));
        }
        self.needs_reset = h.needs_reset;
        self.time = h.time;
        self.frames = h.frames;
        self.auto_lanes = auto_lanes;
        self.rng = h.rng;
        self.world = world;
        self.world.prepare();
        Ok(())
    }

    fn render(&self, width: u32, height: u32) -> Result<Image, EnvError> {
        let anchor = self.world.vehicles.first().map_or([0.0; 2], |v| v.position);
        super::render::draw(
            &self.world,
            anchor,
            self.cfg.centering_position,
            self.cfg.scaling,
            width,
            height,
            self.cfg.screen_width,
        )
    }
}
