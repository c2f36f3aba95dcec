//! `highway-v0` and `highway-fast-v0` (highway-env `envs/highway_env.py`, `HighwayEnv` and
//! `HighwayEnvFast`): a straight multi-lane road full of IDM/MOBIL traffic, all of it ahead of
//! the ego at the start; reward for speed and the right lane, −1 for crashing.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::action::ActionType;
use super::common::{min_ttc, place_scene};
use super::config::{
    merge_top_level, positive, range, ActionConfig, ObservationConfig, SceneSpec, MAX_VEHICLES,
};
use super::env::{
    ego_is_first, impl_scenario_config, reward_keys, validate_scene, DrivingEnv, Outcome, Scenario,
    ScenarioConfig,
};
use super::observation::{Kinematics, RoadObserver};
use super::road::{lmap, py_mod, LaneIndex, RoadNetwork};
use super::vehicle::{speed_to_index, Kind, Vehicle};
use super::world::World;
use crate::config::invalid;
use crate::{parse_config, EnvEntry, EnvError, Space};

pub const ID: &str = "highway-v0";
pub const FAST_ID: &str = "highway-fast-v0";

/// The `other_vehicles_type` this crate implements.
pub const IDM_VEHICLE: &str = "highway_env.vehicle.behavior.IDMVehicle";

/// highway-v0's config: highway-env's `HighwayEnv.default_config()` merged over
/// `AbstractEnv.default_config()`, every key under its highway-env name (defaults from
/// highway-env 1.12.1, `docs/highway-env.md` §2 and §7.1), plus two hardline keys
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

impl_scenario_config!(HighwayConfig);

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
        self.base().validate()?;
        if self.other_vehicles_type != IDM_VEHICLE {
            return Err(invalid(
                "other_vehicles_type",
                format!("only \"{IDM_VEHICLE}\" is implemented"),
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
        if let Some(l) = self.initial_lane_id {
            if l >= self.lanes_count {
                return Err(invalid(
                    "initial_lane_id",
                    format!("must be below lanes_count {}", self.lanes_count),
                ));
            }
        }
        positive("ego_spacing", self.ego_spacing)?;
        // Spacing between spawned vehicles grows as 1/density: bounded below so the road a
        // scene spans stays finite.
        crate::check_range("vehicles_density", self.vehicles_density, 1e-3..=1e3)?;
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
        if let Some(s) = &self.scene {
            ego_is_first(s)?;
            let road = RoadNetwork::straight_road(self.lanes_count, 10000.0, 30.0);
            validate_scene(World::new(road), s, &self.action)?;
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

/// highway-v0's (and highway-fast-v0's) part of [`DrivingEnv`].
pub struct Highway {
    cfg: HighwayConfig,
    /// highway-fast-v0: only the ego checks collisions.
    fast: bool,
    observer: RoadObserver,
}

/// `highway-v0` or `highway-fast-v0`.
pub type HighwayEnv = DrivingEnv<Highway>;

impl DrivingEnv<Highway> {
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

    /// Builds from a config (validated here).
    pub fn new(cfg: HighwayConfig, fast: bool) -> Result<Self, EnvError> {
        cfg.validate()?;
        let observer = RoadObserver::new(
            &cfg.observation,
            cfg.policy_frequency,
            (
                3.max(ActionType::new(&cfg.action).target_speed_count()),
                cfg.lanes_count,
            ),
            cfg.lanes_count,
            cfg.vehicle_capacity(),
        )
        .expect("validate refuses KinematicsGoal");
        let world = World::new(RoadNetwork::straight_road(cfg.lanes_count, 10000.0, 30.0));
        let scenario = Highway {
            cfg,
            fast,
            observer,
        };
        Ok(Self::from_scenario(scenario, world))
    }
}

impl HighwayConfig {
    /// The ego and every other vehicle of an episode.
    fn vehicle_capacity(&self) -> usize {
        self.scene
            .as_ref()
            .map_or(self.vehicles_count + 1, |s| s.vehicles.len())
    }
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
        uniform(rng, 0.7 * limit, 0.8 * limit)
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
    x0 += offset * uniform(rng, 0.9, 1.1);
    (lane.position(x0, 0.0), lane.heading_at(x0), speed)
}

impl Scenario for Highway {
    type Config = HighwayConfig;
    /// The four reward terms, in `REWARD_KEYS` order.
    type Details = [f64; 4];
    /// The auto Kinematics range's lane count.
    type Extras = usize;

    fn id(&self) -> &'static str {
        if self.fast {
            FAST_ID
        } else {
            ID
        }
    }

    fn config(&self) -> &HighwayConfig {
        &self.cfg
    }

    fn observation_space(&self) -> Space {
        self.observer.space()
    }

    fn reward_range(&self) -> (f32, f32) {
        let cfg = &self.cfg;
        if cfg.normalize_reward {
            return (0.0, 1.0);
        }
        let lo = cfg.collision_reward.min(0.0)
            + cfg.right_lane_reward.min(0.0)
            + cfg.high_speed_reward.min(0.0);
        let hi = cfg.collision_reward.max(0.0)
            + cfg.right_lane_reward.max(0.0)
            + cfg.high_speed_reward.max(0.0);
        (lo.min(0.0) as f32, hi.max(0.0) as f32)
    }

    fn detail_keys(&self) -> Vec<String> {
        reward_keys(&REWARD_KEYS)
    }

    fn capacity(&self) -> (usize, usize) {
        (self.cfg.vehicle_capacity(), 0)
    }

    fn populate(
        &mut self,
        world: &mut World,
        rng: &mut ChaCha8Rng,
        action: &ActionType,
    ) -> Result<(), EnvError> {
        let cfg = &self.cfg;
        if let Some(scene) = &cfg.scene {
            place_scene(world, scene, action.ego_kind())?;
        } else {
            let (p, h, s) =
                create_random(world, rng, Some(25.0), cfg.initial_lane_id, cfg.ego_spacing);
            let g = world.network.closest_lane(p, h);
            let mut ego = Vehicle::new(action.ego_kind(), p, h, s, world.network.index_of(g), g);
            if ego.kind == Kind::Mdp {
                ego.speed_index = speed_to_index(ego.target_speed, &world.target_speeds);
                ego.target_speed = world.target_speeds[ego.speed_index];
            }
            world.vehicles.push(ego);
            for _ in 0..cfg.vehicles_count {
                let (p, h, s) = create_random(world, rng, None, None, 1.0 / cfg.vehicles_density);
                let g = world.network.closest_lane(p, h);
                let mut v = Vehicle::new(Kind::Idm, p, h, s, world.network.index_of(g), g);
                v.timer = py_mod(
                    (p[0] + p[1]) * std::f64::consts::PI,
                    world.idm.lane_change_delay,
                );
                let [lo, hi] = world.idm.delta_range;
                v.delta = uniform(rng, lo, hi);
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

    fn after_reset(&mut self, world: &World) {
        self.observer.auto_lanes = Kinematics::auto_lanes(world, 0);
    }

    fn observe(&mut self, world: &World, rng: &mut ChaCha8Rng, obs: &mut [f32]) {
        self.observer.observe(world, 0, rng, obs);
    }

    fn outcome(&self, world: &World, _action: &[f32]) -> Outcome<[f64; 4]> {
        let cfg = &self.cfg;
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
            reward: r,
            terminated: ego.crashed || (cfg.offroad_terminal && !on_road),
            crashed: ego.crashed,
            off_road: !on_road,
            min_ttc: min_ttc(world, 0),
            speed: ego.speed,
            details: terms,
        }
    }

    fn extras(&self) -> usize {
        self.observer.auto_lanes
    }

    fn set_extras(&mut self, auto_lanes: usize) {
        self.observer.auto_lanes = auto_lanes;
    }

    fn render_anchor(&self, world: &World) -> [f64; 2] {
        world.vehicles.first().map_or([0.0; 2], |v| v.position)
    }
}
