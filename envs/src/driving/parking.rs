//! `parking-v0` (highway-env `envs/parking_env.py`, `ParkingEnv`): a goal-conditioned
//! continuous-control task. The ego starts at rest at the centre of a walled lot with a random
//! heading and must park in a random free spot; the reward is the negative weighted 0.5-norm
//! distance to the goal, and `compute_reward(achieved, desired)` is exposed for HER.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::action::ActionType;
use super::common::{min_ttc_swept, object_from_spec, place_scene};
use super::config::{
    finite, merge_top_level, ActionConfig, ContinuousConfig, KinematicsGoalConfig,
    ObservationConfig, SceneSpec,
};
use super::env::{
    ego_is_first, impl_scenario_config, validate_scene, DrivingEnv, Outcome, Scenario,
    ScenarioConfig,
};
use super::observation::{vehicle_features, Feature};
use super::road::{Lane, LaneIndex, LineType, RoadNetwork};
use super::vehicle::{Kind, Object, Vehicle};
use super::world::World;
use crate::config::invalid;
use crate::{parse_config, BoxSpace, EnvEntry, EnvError, Space};

pub const ID: &str = "parking-v0";

/// Lot size: walls at y = ±21 (70 m long) and x = ±35 (42 m long), 1 m thick.
const LOT_WIDTH: f64 = 70.0;
const LOT_HEIGHT: f64 = 42.0;

/// parking-v0's config: `ParkingEnv.default_config()` over `AbstractEnv.default_config()`
/// (highway-env 1.12.1; `docs/highway-env.md` §7.4), plus hardline keys at the end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ParkingConfig {
    /// `{"type": "KinematicsGoal", "features": [x, y, vx, vy, cos_h, sin_h], "scales":
    /// [100, 100, 5, 5, 1, 1], "normalize": false}`.
    pub observation: ObservationConfig,
    /// `{"type": "ContinuousAction"}`: [acceleration ±5 m/s², steering ±π/4].
    pub action: ActionConfig,
    /// `[1, 0.3, 0, 0, 0.02, 0.02]` on |achieved − desired| of the default features.
    pub reward_weights: [f64; 6],
    /// Success when `compute_reward > −success_goal_reward`. 0.12.
    pub success_goal_reward: f64,
    /// Added once per crashed controlled vehicle. −5.
    pub collision_reward: f64,
    /// 45° in rad; highway-env never reads it (the action's own range applies). Accepted.
    pub steering_range: f64,
    /// 15.
    pub simulation_frequency: u32,
    /// 5.
    pub policy_frequency: u32,
    /// s. 100 (500 steps).
    pub duration: f64,
    /// 600 × 300 px, centred, 7 px/m.
    pub screen_width: u32,
    pub screen_height: u32,
    pub centering_position: [f64; 2],
    pub scaling: f64,
    /// Only 1 is implemented.
    pub controlled_vehicles: usize,
    /// Parked vehicles in free spots. 0.
    pub vehicles_count: usize,
    /// The four walls (obstacles). true.
    pub add_walls: bool,
    /// Base keys accepted without effect.
    pub other_vehicles_type: String,
    pub show_trajectories: bool,
    pub render_agent: bool,
    pub offscreen_rendering: bool,
    pub manual_control: bool,
    pub real_time_rendering: bool,
    pub neighbour_vehicles_connected_lanes: bool,
    /// hardline: the `ttc` cost is 1 when the ego would touch a vehicle or solid object within
    /// this many seconds at constant velocities. 1.
    pub ttc_margin: f64,
    /// hardline: an explicit initial scene (ego, parked vehicles, extra objects, goal).
    pub scene: Option<SceneSpec>,
}

impl_scenario_config!(ParkingConfig);

impl Default for ParkingConfig {
    fn default() -> Self {
        Self {
            observation: ObservationConfig::KinematicsGoal(KinematicsGoalConfig::default()),
            action: ActionConfig::ContinuousAction(ContinuousConfig::default()),
            reward_weights: [1.0, 0.3, 0.0, 0.0, 0.02, 0.02],
            success_goal_reward: 0.12,
            collision_reward: -5.0,
            steering_range: 45f64.to_radians(),
            simulation_frequency: 15,
            policy_frequency: 5,
            duration: 100.0,
            screen_width: 600,
            screen_height: 300,
            centering_position: [0.5, 0.5],
            scaling: 7.0,
            controlled_vehicles: 1,
            vehicles_count: 0,
            add_walls: true,
            other_vehicles_type: super::highway::IDM_VEHICLE.into(),
            show_trajectories: false,
            render_agent: true,
            offscreen_rendering: true,
            manual_control: false,
            real_time_rendering: false,
            neighbour_vehicles_connected_lanes: false,
            ttc_margin: 1.0,
            scene: None,
        }
    }
}

/// The 28 spots: for k in 0..14, ("a","b",k) at x = 4k − 26 from y = 10 to 18, then
/// ("b","c",k) from y = −10 to −18; 4 m wide, continuous lines, speed limit 20.
pub fn parking_network() -> RoadNetwork {
    let mut net = RoadNetwork::new();
    let lt = [LineType::Continuous, LineType::Continuous];
    for k in 0..14 {
        let x = (k as f64 + 1.0 - 7.0) * (4.0 + 0.0) - 4.0 / 2.0;
        net.add_lane(
            "a",
            "b",
            Lane::straight([x, 10.0], [x, 18.0], 4.0, lt, 20.0),
        );
        net.add_lane(
            "b",
            "c",
            Lane::straight([x, -10.0], [x, -18.0], 4.0, lt, 20.0),
        );
    }
    net
}

impl ParkingConfig {
    pub fn validate(&self) -> Result<(), EnvError> {
        match &self.observation {
            ObservationConfig::KinematicsGoal(k) => k.validate("observation")?,
            _ => {
                return Err(invalid(
                    "observation.type",
                    "parking-v0 implements KinematicsGoal observations",
                ))
            }
        }
        self.base().validate()?;
        if matches!(self.action, ActionConfig::DiscreteMetaAction(_)) {
            return Err(invalid(
                "action.type",
                "parking-v0 has no lanes to drive: use ContinuousAction or DiscreteAction",
            ));
        }
        for (i, w) in self.reward_weights.iter().enumerate() {
            if !(w.is_finite() && *w >= 0.0) {
                return Err(invalid(
                    format!("reward_weights[{i}]"),
                    "must be finite and ≥ 0",
                ));
            }
        }
        finite("success_goal_reward", self.success_goal_reward)?;
        finite("collision_reward", self.collision_reward)?;
        finite("steering_range", self.steering_range)?;
        if self.vehicles_count > 27 {
            return Err(invalid(
                "vehicles_count",
                "at most 26 parked vehicles fit beside the ego's and goal's spots",
            ));
        }
        if let Some(s) = &self.scene {
            ego_is_first(s)?;
            if s.goal.is_none() {
                return Err(invalid("scene.goal", "parking-v0 scenes need a goal"));
            }
            validate_scene(World::new(parking_network()), s, &self.action)?;
        }
        Ok(())
    }
}

/// The registry entry of `parking-v0`.
pub fn entry() -> EnvEntry {
    EnvEntry::new(
        ID,
        "highway-env parking-v0: goal-conditioned parking (Dict obs, HER-ready compute_reward), 15/5 Hz, 100 s",
        || serde_json::to_value(ParkingConfig::default()).expect("config serialises"),
        |config| Ok(Box::new(ParkingEnv::from_json(config)?)),
    )
}

/// `features / scales` of the default KinematicsGoal (`PARKING_OBS`) that the reward and the
/// success test always use, whatever the observation config says.
const GOAL_FEATURES: [Feature; 6] = [
    Feature::X,
    Feature::Y,
    Feature::Vx,
    Feature::Vy,
    Feature::CosH,
    Feature::SinH,
];
const GOAL_SCALES: [f64; 6] = [100.0, 100.0, 5.0, 5.0, 1.0, 1.0];

/// `ParkingEnv.compute_reward(achieved, desired, p = 0.5)`: `−(Σ wᵢ·|aᵢ − gᵢ|)^p`.
pub fn compute_reward(weights: &[f64; 6], achieved: &[f64], desired: &[f64]) -> f64 {
    let mut dot = 0.0;
    for i in 0..6 {
        dot += (achieved[i] - desired[i]).abs() * weights[i];
    }
    -dot.powf(0.5)
}

fn goal_features(
    world: &World,
    features: &[Feature],
    scales: &[f64],
    out: &mut [f64],
    achieved: bool,
) {
    let f = if achieved {
        vehicle_features(world, &world.vehicles[0], true)
    } else {
        let g = &world.objects[0];
        [
            1.0,
            g.position[0],
            g.position[1],
            0.0,
            0.0,
            g.heading,
            g.heading.cos(),
            g.heading.sin(),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ]
    };
    for (k, feat) in features.iter().enumerate() {
        out[k] = f[*feat as usize] / scales[k];
    }
}

/// parking-v0's part of [`DrivingEnv`].
pub struct Parking {
    cfg: ParkingConfig,
    /// The observation's features and their scales (from the `observation` dict).
    features: Vec<Feature>,
    scales: Vec<f64>,
    /// Scratch: the free spots while an episode is placed.
    spots: Vec<LaneIndex>,
}

/// `parking-v0`.
pub type ParkingEnv = DrivingEnv<Parking>;

impl DrivingEnv<Parking> {
    /// Builds from a user config merged one level deep over the defaults.
    pub fn from_json(config: &Value) -> Result<Self, EnvError> {
        let merged = merge_top_level(
            serde_json::to_value(ParkingConfig::default()).expect("config serialises"),
            config,
        )?;
        Self::new(parse_config(&merged)?)
    }

    /// Builds from a config (validated here).
    pub fn new(cfg: ParkingConfig) -> Result<Self, EnvError> {
        cfg.validate()?;
        let ObservationConfig::KinematicsGoal(kc) = &cfg.observation else {
            unreachable!("validate admits KinematicsGoal only")
        };
        let features: Vec<Feature> = kc
            .features
            .iter()
            .filter_map(|f| Feature::parse(f))
            .collect();
        let scales = kc.scales.clone();
        let scenario = Parking {
            cfg,
            features,
            scales,
            spots: Vec::with_capacity(28),
        };
        Ok(Self::from_scenario(scenario, World::new(parking_network())))
    }

    /// `_is_success(achieved, desired)`: `compute_reward > −success_goal_reward`.
    pub fn is_success(&self, achieved: &[f64; 6], desired: &[f64; 6]) -> bool {
        let cfg = self.config();
        compute_reward(&cfg.reward_weights, achieved, desired) > -cfg.success_goal_reward
    }
}

fn walls(world: &mut World) {
    let net = &world.network;
    let mut push = |p: [f64; 2], h: f64, l: f64| {
        let g = net.closest_lane(p, h);
        world.objects.push(Object {
            position: p,
            heading: h,
            length: l,
            width: 1.0,
            solid: true,
            crashed: false,
            hit: false,
            lane_index: net.index_of(g),
            lane: g,
        });
    };
    for y in [-LOT_HEIGHT / 2.0, LOT_HEIGHT / 2.0] {
        push([0.0, y], 0.0, LOT_WIDTH);
    }
    for x in [-LOT_WIDTH / 2.0, LOT_WIDTH / 2.0] {
        push([x, 0.0], std::f64::consts::FRAC_PI_2, LOT_HEIGHT);
    }
}

impl Scenario for Parking {
    type Config = ParkingConfig;
    /// `is_success`.
    type Details = bool;
    type Extras = ();

    fn id(&self) -> &'static str {
        ID
    }

    fn config(&self) -> &ParkingConfig {
        &self.cfg
    }

    fn observation_space(&self) -> Space {
        let part = || BoxSpace::uniform(self.features.len(), f32::NEG_INFINITY, f32::INFINITY);
        // gymnasium's Dict sorts its keys.
        Space::Dict {
            parts: vec![
                ("achieved_goal".into(), part()),
                ("desired_goal".into(), part()),
                ("observation".into(), part()),
            ],
        }
    }

    fn reward_range(&self) -> (f32, f32) {
        let cfg = &self.cfg;
        let worst = -(cfg.reward_weights.iter().sum::<f64>() * 200.0).sqrt()
            + cfg.collision_reward.min(0.0);
        (worst as f32, cfg.collision_reward.max(0.0) as f32)
    }

    fn detail_keys(&self) -> Vec<String> {
        vec!["is_success".into()]
    }

    fn capacity(&self) -> (usize, usize) {
        let scene = self.cfg.scene.as_ref();
        (
            self.cfg.vehicles_count + 1 + scene.map_or(0, |s| s.vehicles.len()),
            5 + scene.map_or(0, |s| s.objects.len()),
        )
    }

    fn populate(
        &mut self,
        world: &mut World,
        rng: &mut ChaCha8Rng,
        action: &ActionType,
    ) -> Result<(), EnvError> {
        let ego_kind = action.ego_kind();
        if let Some(scene) = &self.cfg.scene {
            // Objects in highway-env's order: the goal, the walls, then the scene's own.
            let vehicles_only = SceneSpec {
                vehicles: scene.vehicles.clone(),
                objects: Vec::new(),
                goal: None,
                road_steps: None,
                ego: None,
            };
            place_scene(world, &vehicles_only, ego_kind)?;
            let goal = scene
                .goal
                .as_ref()
                .ok_or_else(|| invalid("scene.goal", "parking-v0 scenes need a goal"))?;
            let lm = object_from_spec(world, "scene.goal", goal, false)?;
            world.objects.push(lm);
            if self.cfg.add_walls {
                walls(world);
            }
            for (i, o) in scene.objects.iter().enumerate() {
                let obj = object_from_spec(world, &format!("scene.objects[{i}]"), o, o.solid)?;
                world.objects.push(obj);
            }
            return Ok(());
        }
        let spots = &mut self.spots;
        spots.clear();
        spots.extend(world.network.all_lanes().map(|(i, _)| i));
        let heading = 2.0 * std::f64::consts::PI * rng.random::<f64>();
        let p = [0.0, 0.0];
        let g = world.network.closest_lane(p, heading);
        let ego = Vehicle::new(ego_kind, p, heading, 0.0, world.network.index_of(g), g);
        world.vehicles.push(ego);
        spots.retain(|&s| s != ego.lane_index);
        let k = rng.random_range(0..spots.len());
        let goal_lane = spots.remove(k);
        let lane = world.network.lane(goal_lane);
        let pos = lane.position(lane.length / 2.0, 0.0);
        let heading = lane.heading_at(0.0);
        let g = world.network.closest_lane(pos, heading);
        world.objects.push(Object {
            position: pos,
            heading,
            length: 2.0,
            width: 2.0,
            solid: false,
            crashed: false,
            hit: false,
            lane_index: world.network.index_of(g),
            lane: g,
        });
        for _ in 0..self.cfg.vehicles_count {
            if spots.is_empty() {
                break;
            }
            let k = rng.random_range(0..spots.len());
            let li = spots.remove(k);
            let lane = world.network.lane(li);
            let (p, h) = (lane.position(4.0, 0.0), lane.heading_at(4.0));
            let g = world.network.closest_lane(p, h);
            world.vehicles.push(Vehicle::new(
                Kind::Plain,
                p,
                h,
                0.0,
                world.network.index_of(g),
                g,
            ));
        }
        if self.cfg.add_walls {
            walls(world);
        }
        Ok(())
    }

    fn observe(&mut self, world: &World, _rng: &mut ChaCha8Rng, obs: &mut [f32]) {
        let n = self.features.len();
        let mut buf = [0.0f64; 13];
        // Dict parts in gymnasium's (sorted) order: achieved_goal, desired_goal, observation.
        goal_features(world, &self.features, &self.scales, &mut buf[..n], true);
        for k in 0..n {
            obs[k] = buf[k] as f32;
            obs[2 * n + k] = buf[k] as f32;
        }
        goal_features(world, &self.features, &self.scales, &mut buf[..n], false);
        for k in 0..n {
            obs[n + k] = buf[k] as f32;
        }
    }

    fn outcome(&self, world: &World, _action: &[f32]) -> Outcome<bool> {
        let cfg = &self.cfg;
        let (mut a, mut d) = ([0.0; 6], [0.0; 6]);
        goal_features(world, &GOAL_FEATURES, &GOAL_SCALES, &mut a, true);
        goal_features(world, &GOAL_FEATURES, &GOAL_SCALES, &mut d, false);
        let ego = &world.vehicles[0];
        let r = compute_reward(&cfg.reward_weights, &a, &d);
        let reward = r + cfg.collision_reward * ego.crashed as u8 as f64;
        let off_lot =
            ego.position[0].abs() > LOT_WIDTH / 2.0 || ego.position[1].abs() > LOT_HEIGHT / 2.0;
        let success = r > -cfg.success_goal_reward;
        let dt = 1.0 / cfg.simulation_frequency as f64;
        Outcome {
            reward,
            terminated: ego.crashed || success,
            crashed: ego.crashed,
            off_road: off_lot,
            min_ttc: min_ttc_swept(world, 0, cfg.ttc_margin, dt),
            speed: ego.speed,
            details: success,
        }
    }

    fn extras(&self) {}

    fn set_extras(&mut self, _: ()) {}

    fn check_restored(&self, world: &World, needs_reset: bool) -> Result<(), EnvError> {
        if !needs_reset
            && (world.vehicles.is_empty() || world.objects.first().is_none_or(|g| g.solid))
        {
            return Err(EnvError::InvalidSnapshot(
                "a running parking episode needs an ego and a goal".into(),
            ));
        }
        Ok(())
    }

    /// The lot is drawn around its own middle rather than following the ego.
    fn render_anchor(&self, _world: &World) -> [f64; 2] {
        [0.0, 0.0]
    }

    /// `compute_reward(achieved_goal, desired_goal, info)` for HER relabelling: each slice holds
    /// whole goals of the default 6 features (x/100, y/100, vx/5, vy/5, cos h, sin h), one
    /// reward per goal is written to `out`. An observation config with other features or
    /// scales refuses: its goals are not what the reward measures.
    fn compute_reward(
        &self,
        achieved: &[f32],
        desired: &[f32],
        out: &mut [f32],
    ) -> Result<(), EnvError> {
        if self.features != GOAL_FEATURES || self.scales != GOAL_SCALES {
            return Err(EnvError::InvalidArgument(
                "compute_reward needs the default KinematicsGoal observation (features x, y, vx, \
                 vy, cos_h, sin_h over scales 100, 100, 5, 5, 1, 1): the reward is measured on \
                 those, and this config observes others"
                    .into(),
            ));
        }
        crate::testbed::check_goal_rows(6, achieved, desired, out)?;
        for ((a, d), o) in achieved
            .chunks_exact(6)
            .zip(desired.chunks_exact(6))
            .zip(out.iter_mut())
        {
            let (mut a64, mut d64) = ([0.0; 6], [0.0; 6]);
            for k in 0..6 {
                a64[k] = a[k] as f64;
                d64[k] = d[k] as f64;
            }
            *o = compute_reward(&self.cfg.reward_weights, &a64, &d64) as f32;
        }
        Ok(())
    }
}
