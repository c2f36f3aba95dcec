//! `racetrack-v0` (highway-env `envs/racetrack_env.py`, `RacetrackEnv`): steer a car at a
//! constant 10 m/s around a two-lane closed track with one IDM car; reward for lane centring,
//! a penalty on the action's norm, termination on leaving the road.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::action::ActionType;
use super::common::{min_ttc, place_scene};
use super::config::{
    finite, merge_top_level, ActionConfig, ContinuousConfig, ObservationConfig,
    OccupancyGridConfig, SceneSpec,
};
use super::env::{
    ego_is_first, impl_scenario_config, reward_keys, validate_scene, DrivingEnv, Outcome, Scenario,
    ScenarioConfig,
};
use super::observation::{Kinematics, RoadObserver};
use super::road::{lmap, py_mod, Lane, LaneIndex, LineType, RoadNetwork};
use super::vehicle::{Kind, Vehicle};
use super::world::World;
use crate::config::invalid;
use crate::{parse_config, EnvEntry, EnvError, Space};

pub const ID: &str = "racetrack-v0";

/// racetrack-v0's config: `RacetrackEnv.default_config()` over `AbstractEnv.default_config()`
/// (highway-env 1.12.1; `docs/highway-env.md` §7.2), plus hardline keys at the end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RacetrackConfig {
    /// `{"type": "OccupancyGrid", "features": ["presence", "on_road"], "grid_size":
    /// [[-18, 18], [-18, 18]], "grid_step": [3, 3], "as_image": false,
    /// "align_to_vehicle_axes": true}` (2 × 12 × 12). Kinematics is also accepted.
    pub observation: ObservationConfig,
    /// `{"type": "ContinuousAction", "longitudinal": false, "lateral": true, "target_speeds":
    /// [0, 5, 10]}`: steering only, Box(1).
    pub action: ActionConfig,
    /// 15.
    pub simulation_frequency: u32,
    /// 5.
    pub policy_frequency: u32,
    /// s. 300 (1501 steps through float accumulation).
    pub duration: f64,
    /// −1 (also the low end of the reward's lmap).
    pub collision_reward: f64,
    /// `lane_centering_reward = 1 / (1 + lane_centering_cost · lat²)`. 4.
    pub lane_centering_cost: f64,
    /// 1.
    pub lane_centering_reward: f64,
    /// Weight of ‖action‖₂ (the raw action). −0.3.
    pub action_reward: f64,
    /// Only 1 is implemented.
    pub controlled_vehicles: usize,
    /// One IDM car on ("b","c"), plus `integers(other_vehicles)` random ones. 1.
    pub other_vehicles: usize,
    /// 600 × 600 px, centred, 5.5 px/m.
    pub screen_width: u32,
    pub screen_height: u32,
    pub centering_position: [f64; 2],
    pub scaling: f64,
    /// Set in highway-env's config but never read by `_make_road` (its lanes have 10). Accepted.
    pub speed_limit: f64,
    /// Terminate on leaving the road. true.
    pub terminate_off_road: bool,
    /// Base keys accepted without effect.
    pub other_vehicles_type: String,
    pub show_trajectories: bool,
    pub render_agent: bool,
    pub offscreen_rendering: bool,
    pub manual_control: bool,
    pub real_time_rendering: bool,
    pub neighbour_vehicles_connected_lanes: bool,
    /// hardline: the `ttc` cost channel is 1 when the ego's min TTC is below this, s. 2.
    pub ttc_margin: f64,
    /// hardline: an explicit initial scene (vehicle 0 is the ego).
    pub scene: Option<SceneSpec>,
}

impl_scenario_config!(RacetrackConfig);

impl Default for RacetrackConfig {
    fn default() -> Self {
        Self {
            observation: ObservationConfig::OccupancyGrid(OccupancyGridConfig {
                features: vec!["presence".into(), "on_road".into()],
                grid_size: [[-18.0, 18.0], [-18.0, 18.0]],
                grid_step: [3.0, 3.0],
                as_image: false,
                align_to_vehicle_axes: true,
                ..OccupancyGridConfig::default()
            }),
            action: ActionConfig::ContinuousAction(ContinuousConfig {
                longitudinal: false,
                lateral: true,
                target_speeds: Some(vec![0.0, 5.0, 10.0]),
                ..ContinuousConfig::default()
            }),
            simulation_frequency: 15,
            policy_frequency: 5,
            duration: 300.0,
            collision_reward: -1.0,
            lane_centering_cost: 4.0,
            lane_centering_reward: 1.0,
            action_reward: -0.3,
            controlled_vehicles: 1,
            other_vehicles: 1,
            screen_width: 600,
            screen_height: 600,
            centering_position: [0.5, 0.5],
            scaling: 5.5,
            speed_limit: 10.0,
            terminate_off_road: true,
            other_vehicles_type: super::highway::IDM_VEHICLE.into(),
            show_trajectories: false,
            render_agent: true,
            offscreen_rendering: true,
            manual_control: false,
            real_time_rendering: false,
            neighbour_vehicles_connected_lanes: false,
            ttc_margin: 2.0,
            scene: None,
        }
    }
}

/// `RacetrackEnv._make_road`: nine roads a → b → … → i → a, two 5 m lanes each, 10 m/s.
pub fn racetrack_network() -> RoadNetwork {
    use LineType::{Continuous as C, None as N, Striped as S};
    let mut net = RoadNetwork::new();
    let d = f64::to_radians;
    let st = |a: [f64; 2], b: [f64; 2], lt: [LineType; 2]| Lane::straight(a, b, 5.0, lt, 10.0);
    let ci = |c: [f64; 2], r: f64, p0: f64, p1: f64, cw: bool, lt: [LineType; 2]| {
        Lane::circular(c, r, d(p0), d(p1), cw, 5.0, lt, 10.0)
    };
    net.add_lane("a", "b", st([42.0, 0.0], [100.0, 0.0], [C, S]));
    net.add_lane("a", "b", st([42.0, 5.0], [100.0, 5.0], [S, C]));
    let c1 = [100.0, -20.0];
    net.add_lane("b", "c", ci(c1, 20.0, 90.0, -1.0, false, [C, N]));
    net.add_lane("b", "c", ci(c1, 25.0, 90.0, -1.0, false, [S, C]));
    net.add_lane("c", "d", st([120.0, -20.0], [120.0, -30.0], [C, N]));
    net.add_lane("c", "d", st([125.0, -20.0], [125.0, -30.0], [S, C]));
    let c2 = [105.0, -30.0];
    net.add_lane("d", "e", ci(c2, 15.0, 0.0, -181.0, false, [C, N]));
    net.add_lane("d", "e", ci(c2, 20.0, 0.0, -181.0, false, [S, C]));
    let c3 = [70.0, -30.0];
    net.add_lane("e", "f", ci(c3, 20.0, 0.0, 136.0, true, [C, S]));
    net.add_lane("e", "f", ci(c3, 15.0, 0.0, 137.0, true, [N, C]));
    net.add_lane("f", "g", st([55.7, -15.7], [35.7, -35.7], [C, N]));
    net.add_lane("f", "g", st([59.3934, -19.2], [39.3934, -39.2], [S, C]));
    let c4 = [18.1, -18.1];
    net.add_lane("g", "h", ci(c4, 25.0, 315.0, 170.0, false, [C, N]));
    net.add_lane("g", "h", ci(c4, 30.0, 315.0, 165.0, false, [S, C]));
    net.add_lane("h", "i", ci(c4, 25.0, 170.0, 56.0, false, [C, N]));
    net.add_lane("h", "i", ci(c4, 30.0, 170.0, 58.0, false, [S, C]));
    let c5 = [43.2, 23.4];
    net.add_lane("i", "a", ci(c5, 23.5, 240.0, 270.0, true, [C, S]));
    net.add_lane("i", "a", ci(c5, 18.5, 238.0, 268.0, true, [N, C]));
    // The first lane has speed_limit None in highway-env's list but is built with 10.
    net
}

impl RacetrackConfig {
    pub fn validate(&self) -> Result<(), EnvError> {
        match &self.observation {
            ObservationConfig::OccupancyGrid(g) => g.validate("observation")?,
            ObservationConfig::Kinematics(k) => k.validate("observation")?,
            ObservationConfig::LidarObservation(l) => l.validate("observation")?,
            _ => {
                return Err(invalid(
                    "observation.type",
                    "racetrack-v0 implements OccupancyGrid, Kinematics and LidarObservation",
                ))
            }
        }
        self.base().validate()?;
        for (k, v) in [
            ("collision_reward", self.collision_reward),
            ("lane_centering_cost", self.lane_centering_cost),
            ("lane_centering_reward", self.lane_centering_reward),
            ("action_reward", self.action_reward),
            ("speed_limit", self.speed_limit),
        ] {
            finite(k, v)?;
        }
        if self.collision_reward == 1.0 {
            return Err(invalid(
                "collision_reward",
                "the reward maps [collision_reward, 1] to [0, 1]: must not be 1",
            ));
        }
        if self.other_vehicles > 100 {
            return Err(invalid("other_vehicles", "at most 100"));
        }
        if let Some(s) = &self.scene {
            ego_is_first(s)?;
            validate_scene(World::new(racetrack_network()), s, &self.action)?;
        }
        Ok(())
    }
}

/// The registry entry of `racetrack-v0`.
pub fn entry() -> EnvEntry {
    EnvEntry::new(
        ID,
        "highway-env racetrack-v0: steer at 10 m/s round a 2-lane track with an IDM car, 15/5 Hz, 300 s",
        || serde_json::to_value(RacetrackConfig::default()).expect("config serialises"),
        |config| Ok(Box::new(RacetrackEnv::from_json(config)?)),
    )
}

/// Reward terms, in highway-env's `_rewards` order.
pub const REWARD_KEYS: [&str; 4] = [
    "lane_centering_reward",
    "action_reward",
    "collision_reward",
    "on_road_reward",
];

/// racetrack-v0's part of [`DrivingEnv`].
pub struct Racetrack {
    cfg: RacetrackConfig,
    observer: RoadObserver,
}

/// `racetrack-v0`.
pub type RacetrackEnv = DrivingEnv<Racetrack>;

impl DrivingEnv<Racetrack> {
    /// Builds from a user config merged one level deep over the defaults.
    pub fn from_json(config: &Value) -> Result<Self, EnvError> {
        let merged = merge_top_level(
            serde_json::to_value(RacetrackConfig::default()).expect("config serialises"),
            config,
        )?;
        Self::new(parse_config(&merged)?)
    }

    /// Builds from a config (validated here).
    pub fn new(cfg: RacetrackConfig) -> Result<Self, EnvError> {
        cfg.validate()?;
        // The lane count before the first reset sets it: every road of the track has 2.
        let observer = RoadObserver::new(
            &cfg.observation,
            cfg.policy_frequency,
            (0, 0),
            2,
            cfg.vehicle_capacity(),
        )
        .expect("validate admits OccupancyGrid, Kinematics and LidarObservation");
        let scenario = Racetrack { cfg, observer };
        Ok(Self::from_scenario(
            scenario,
            World::new(racetrack_network()),
        ))
    }
}

impl RacetrackConfig {
    /// The ego, the IDM car, the random extras and a scene's vehicles.
    fn vehicle_capacity(&self) -> usize {
        2 + self.other_vehicles + self.scene.as_ref().map_or(0, |s| s.vehicles.len())
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// `make_on_lane(road, lane_index, longitudinal, speed)` for a vehicle of `kind`.
fn make_on_lane(world: &World, kind: Kind, li: LaneIndex, s: f64, speed: Option<f64>) -> Vehicle {
    let lane = world.network.lane(li);
    let speed = speed.unwrap_or(lane.speed_limit.unwrap_or(0.0));
    let (p, h) = (lane.position(s, 0.0), lane.heading_at(s));
    let g = world.network.closest_lane(p, h);
    let mut v = Vehicle::new(kind, p, h, speed, world.network.index_of(g), g);
    v.timer = py_mod(
        (p[0] + p[1]) * std::f64::consts::PI,
        world.idm.lane_change_delay,
    );
    v
}

impl Scenario for Racetrack {
    type Config = RacetrackConfig;
    /// The four reward terms, in `REWARD_KEYS` order.
    type Details = [f64; 4];
    /// The auto Kinematics range's lane count.
    type Extras = usize;

    fn id(&self) -> &'static str {
        ID
    }

    fn config(&self) -> &RacetrackConfig {
        &self.cfg
    }

    fn observation_space(&self) -> Space {
        self.observer.space()
    }

    fn reward_range(&self) -> (f32, f32) {
        // Unclipped: the action penalty can push it below 0.
        (f32::NEG_INFINITY, 1.0)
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
        if let Some(scene) = &self.cfg.scene {
            return place_scene(world, scene, action.ego_kind());
        }
        let node = |name: &str| world.network.node_id(name).expect("track node");
        let (a, b, c) = (node("a"), node("b"), node("c"));
        let id = rng.random_range(0..2u16);
        let s = uniform(rng, 20.0, 50.0);
        let ego = make_on_lane(world, action.ego_kind(), LaneIndex::new(a, b, id), s, None);
        world.vehicles.push(ego);
        if self.cfg.other_vehicles > 0 {
            let len = world.network.lane(LaneIndex::new(b, c, 0)).length;
            let s = uniform(rng, 0.0, len);
            let speed = 6.0 + uniform(rng, 0.0, 3.0);
            let v = make_on_lane(world, Kind::Idm, LaneIndex::new(b, c, id), s, Some(speed));
            world.vehicles.push(v);
            let extra = rng.random_range(0..self.cfg.other_vehicles);
            let lanes: Vec<LaneIndex> = world.network.all_lanes().map(|(i, _)| i).collect();
            for _ in 0..extra {
                // `random_lane_index`: a random road, then a random lane of it (every road has 2).
                let li = lanes[rng.random_range(0..lanes.len())];
                let len = world.network.lane(li).length;
                let s = uniform(rng, 0.0, len);
                let speed = 6.0 + uniform(rng, 0.0, 3.0);
                let v = make_on_lane(world, Kind::Idm, li, s, Some(speed));
                let clear = world.vehicles.iter().all(|o| {
                    let (dx, dy) = (v.position[0] - o.position[0], v.position[1] - o.position[1]);
                    (dx * dx + dy * dy).sqrt() >= 20.0
                });
                if clear {
                    world.vehicles.push(v);
                }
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

    fn outcome(&self, world: &World, action: &[f32]) -> Outcome<[f64; 4]> {
        let cfg = &self.cfg;
        let ego = &world.vehicles[0];
        let lane = &world.network.lanes()[ego.lane];
        let (_, lat) = lane.local_coordinates(ego.position);
        let on_road = lane.on_lane(ego.position);
        // `np.linalg.norm(action)` on the float32 action, then the float32 weight product.
        let norm32 = action.iter().map(|a| a * a).sum::<f32>().sqrt();
        let terms = [
            1.0 / (1.0 + cfg.lane_centering_cost * lat * lat),
            norm32 as f64,
            ego.crashed as u8 as f64,
            on_road as u8 as f64,
        ];
        let mut r = 0.0;
        r += cfg.lane_centering_reward * terms[0];
        r += (cfg.action_reward as f32 * norm32) as f64;
        r += cfg.collision_reward * terms[2];
        r += 0.0 * terms[3];
        let r = lmap(r, [cfg.collision_reward, 1.0], [0.0, 1.0]) * terms[3];
        Outcome {
            reward: r,
            terminated: ego.crashed || (cfg.terminate_off_road && !on_road),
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
        world.vehicles.first().map_or([70.0, -10.0], |v| v.position)
    }
}
