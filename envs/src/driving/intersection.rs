//! `intersection-v0` (highway-env `envs/intersection_env.py`, `IntersectionEnv`): cross a
//! four-way intersection (turning left to `o1` by default) among IDM traffic that follows
//! routes and yields by road priority (`RegulatedRoad`), with vehicles spawned every step.
//!
//! highway-env sets `IDMVehicle.DISTANCE_WANTED = 7`, `COMFORT_ACC_MAX = 6`,
//! `COMFORT_ACC_MIN = −3` on the class, process-wide; here they are this env's own IDM
//! parameters and leave every other env alone.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::action::ActionType;
use super::common::{min_ttc_swept, place_scene};
use super::config::{
    finite, merge_top_level, range, ActionConfig, DiscreteMetaConfig, KinematicsConfig,
    ObservationConfig, SceneSpec,
};
use super::env::{
    impl_scenario_config, reward_keys, validate_scene, DrivingEnv, InfoColumns, Outcome, Scenario,
    ScenarioConfig,
};
use super::observation::RoadObserver;
use super::road::{
    lmap, py_mod, Lane, LaneIndex, LineType, RoadNetwork, Route, RouteStep, DEFAULT_WIDTH,
};
use super::vehicle::{speed_to_index, Kind, Vehicle, LENGTH};
use super::world::World;
use crate::config::invalid;
use crate::{parse_config, EnvEntry, EnvError, Space};

pub const ID: &str = "intersection-v0";

/// Room for spawned traffic; beyond it the vehicle list would have to grow.
const VEHICLE_CAPACITY: usize = 128;

/// intersection-v0's config: `IntersectionEnv.default_config()` over
/// `AbstractEnv.default_config()` (highway-env 1.12.1; `docs/highway-env.md`
/// §7.3), plus hardline keys at the end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IntersectionConfig {
    /// Kinematics, 15 rows × presence, x, y, vx, vy, cos_h, sin_h, ranges x/y ±100, vx/vy
    /// ±20, absolute, `flatten: false`, `observe_intentions: false`.
    pub observation: ObservationConfig,
    /// DiscreteMetaAction, longitudinal only (0 SLOWER, 1 IDLE, 2 FASTER), target speeds
    /// [0, 4.5, 9].
    pub action: ActionConfig,
    /// 15.
    pub simulation_frequency: u32,
    /// 1.
    pub policy_frequency: u32,
    /// s. 13.
    pub duration: f64,
    /// The ego's exit node; `null` draws one of o1..o3. "o1" (a left turn).
    pub destination: Option<String>,
    /// Only 1 is implemented.
    pub controlled_vehicles: usize,
    /// Spawn attempts at reset (minus one, at linspace(0, 80, n) m). 10.
    pub initial_vehicle_count: usize,
    /// Per-step spawn probability. 0.6.
    pub spawn_probability: f64,
    /// 600 × 600 px, ego at [0.5, 0.6], 7.15 px/m.
    pub screen_width: u32,
    pub screen_height: u32,
    pub centering_position: [f64; 2],
    pub scaling: f64,
    /// −5.
    pub collision_reward: f64,
    /// 1.
    pub high_speed_reward: f64,
    /// 1 (and the whole reward once arrived).
    pub arrived_reward: f64,
    /// [7, 9] m/s.
    pub reward_speed_range: [f64; 2],
    /// false.
    pub normalize_reward: bool,
    /// false.
    pub offroad_terminal: bool,
    /// Base keys accepted without effect (only the IDM type is implemented).
    pub other_vehicles_type: String,
    pub show_trajectories: bool,
    pub render_agent: bool,
    pub offscreen_rendering: bool,
    pub manual_control: bool,
    pub real_time_rendering: bool,
    pub neighbour_vehicles_connected_lanes: bool,
    /// hardline: the `ttc` cost is 1 when the ego would touch another vehicle within this many
    /// seconds at constant velocities. 2.
    pub ttc_margin: f64,
    /// hardline: an explicit initial scene (after highway-env's 3 s warm-up; `road_steps`
    /// sets the regulation phase, 45 after a random reset).
    pub scene: Option<SceneSpec>,
}

impl_scenario_config!(IntersectionConfig);

impl Default for IntersectionConfig {
    fn default() -> Self {
        let range = |lo: f64, hi: f64| [lo, hi];
        let features_range = [
            ("x", range(-100.0, 100.0)),
            ("y", range(-100.0, 100.0)),
            ("vx", range(-20.0, 20.0)),
            ("vy", range(-20.0, 20.0)),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        Self {
            observation: ObservationConfig::Kinematics(KinematicsConfig {
                vehicles_count: 15,
                features: ["presence", "x", "y", "vx", "vy", "cos_h", "sin_h"]
                    .map(String::from)
                    .to_vec(),
                features_range: Some(features_range),
                absolute: true,
                flatten: Some(false),
                observe_intentions: false,
                ..KinematicsConfig::default()
            }),
            action: ActionConfig::DiscreteMetaAction(DiscreteMetaConfig {
                longitudinal: true,
                lateral: false,
                target_speeds: Some(vec![0.0, 4.5, 9.0]),
            }),
            simulation_frequency: 15,
            policy_frequency: 1,
            duration: 13.0,
            destination: Some("o1".into()),
            controlled_vehicles: 1,
            initial_vehicle_count: 10,
            spawn_probability: 0.6,
            screen_width: 600,
            screen_height: 600,
            centering_position: [0.5, 0.6],
            scaling: 5.5 * 1.3,
            collision_reward: -5.0,
            high_speed_reward: 1.0,
            arrived_reward: 1.0,
            reward_speed_range: [7.0, 9.0],
            normalize_reward: false,
            offroad_terminal: false,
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

/// `IntersectionEnv._make_road`: per corner k (rotated by 90°·k), the access lane
/// o{k} → ir{k}, the right turn ir{k} → il{k−1}, the left turn ir{k} → il{k+1}, the straight
/// ir{k} → il{k+2} and the exit il{k−1} → o{k−1}; priorities 3 (horizontal) / 1 (vertical),
/// left turns one less; all 10 m/s.
pub fn intersection_network() -> RoadNetwork {
    use LineType::{Continuous as C, None as N, Striped as S};
    let w = DEFAULT_WIDTH;
    let right_turn_radius = w + 5.0;
    let left_turn_radius = right_turn_radius + w;
    let outer_distance = right_turn_radius + w / 2.0;
    let access_length = 50.0 + 50.0;
    let mut net = RoadNetwork::new();
    for corner in 0..4i32 {
        let angle = (90.0 * corner as f64).to_radians();
        let priority = if corner % 2 == 1 { 3 } else { 1 };
        let (c, s) = (angle.cos(), angle.sin());
        let rot = |p: [f64; 2]| [c * p[0] + -s * p[1], s * p[0] + c * p[1]];
        let name = |prefix: &str, k: i32| format!("{prefix}{}", k.rem_euclid(4));
        let start = rot([w / 2.0, access_length + outer_distance]);
        let end = rot([w / 2.0, outer_distance]);
        net.add_lane(
            &name("o", corner),
            &name("ir", corner),
            Lane::straight(start, end, w, [S, C], 10.0).with_priority(priority),
        );
        let r_center = rot([outer_distance, outer_distance]);
        let right = Lane::circular(
            r_center,
            right_turn_radius,
            angle + 180f64.to_radians(),
            angle + 270f64.to_radians(),
            true,
            w,
            [N, C],
            10.0,
        );
        net.add_lane(
            &name("ir", corner),
            &name("il", corner - 1),
            right.with_priority(priority),
        );
        let l_center = rot([-left_turn_radius + w / 2.0, left_turn_radius - w / 2.0]);
        let left = Lane::circular(
            l_center,
            left_turn_radius,
            angle + 0f64.to_radians(),
            angle + (-90f64).to_radians(),
            false,
            w,
            [N, N],
            10.0,
        );
        net.add_lane(
            &name("ir", corner),
            &name("il", corner + 1),
            left.with_priority(priority - 1),
        );
        let start = rot([w / 2.0, outer_distance]);
        let end = rot([w / 2.0, -outer_distance]);
        net.add_lane(
            &name("ir", corner),
            &name("il", corner + 2),
            Lane::straight(start, end, w, [S, N], 10.0).with_priority(priority),
        );
        let start = rot([access_length + outer_distance, w / 2.0]);
        let end = rot([outer_distance, w / 2.0]);
        net.add_lane(
            &name("il", corner - 1),
            &name("o", corner - 1),
            Lane::straight(end, start, w, [N, C], 10.0).with_priority(priority),
        );
    }
    net
}

impl IntersectionConfig {
    pub fn validate(&self) -> Result<(), EnvError> {
        match &self.observation {
            ObservationConfig::Kinematics(k) => k.validate("observation")?,
            _ => {
                return Err(invalid(
                    "observation.type",
                    "intersection-v0 implements Kinematics observations",
                ))
            }
        }
        self.base().validate()?;
        if let Some(d) = &self.destination {
            if !["o0", "o1", "o2", "o3"].contains(&d.as_str()) {
                return Err(invalid(
                    "destination",
                    "must be one of o0, o1, o2, o3 or null",
                ));
            }
        }
        if self.initial_vehicle_count > 60 {
            return Err(invalid("initial_vehicle_count", "at most 60"));
        }
        if !(0.0..=1.0).contains(&self.spawn_probability) {
            return Err(invalid("spawn_probability", "must be in [0, 1]"));
        }
        for (k, v) in [
            ("collision_reward", self.collision_reward),
            ("high_speed_reward", self.high_speed_reward),
            ("arrived_reward", self.arrived_reward),
        ] {
            finite(k, v)?;
        }
        range("reward_speed_range", self.reward_speed_range)?;
        if self.normalize_reward && self.collision_reward == self.arrived_reward {
            return Err(invalid(
                "collision_reward",
                "normalize_reward needs collision_reward ≠ arrived_reward",
            ));
        }
        if let Some(s) = &self.scene {
            if s.vehicles.len() > VEHICLE_CAPACITY / 2 {
                return Err(invalid(
                    "scene.vehicles",
                    format!("at most {}", VEHICLE_CAPACITY / 2),
                ));
            }
            validate_scene(World::new(intersection_network()), s, &self.action)?;
        }
        Ok(())
    }
}

/// The registry entry of `intersection-v0`.
pub fn entry() -> EnvEntry {
    EnvEntry::new(
        ID,
        "highway-env intersection-v0: turn left across a 4-way junction with priority-yielding IDM traffic, 13 s",
        || serde_json::to_value(IntersectionConfig::default()).expect("config serialises"),
        |config| Ok(Box::new(IntersectionEnv::from_json(config)?)),
    )
}

/// Reward terms, in highway-env's `_agent_rewards` order.
pub const REWARD_KEYS: [&str; 4] = [
    "collision_reward",
    "high_speed_reward",
    "arrived_reward",
    "on_road_reward",
];

/// What intersection-v0's info row adds: the reward terms, then highway-env's multi-agent
/// `agents_rewards` and `agents_terminated` of its one agent.
#[derive(Debug, Clone, Copy)]
pub struct Details {
    terms: [f64; 4],
    agents_reward: f64,
    /// Crashed or arrived.
    agents_terminated: bool,
}

impl InfoColumns for Details {
    fn write(&self, info: &mut [f32]) {
        self.terms.write(&mut info[..4]);
        info[4] = self.agents_reward as f32;
        info[5] = self.agents_terminated as u8 as f32;
    }
}

/// intersection-v0's part of [`DrivingEnv`].
pub struct Intersection {
    cfg: IntersectionConfig,
    /// Kinematics only; its auto range keeps 1 lane (the value highway-env's first
    /// observation finds on the ego's one-lane access road).
    observer: RoadObserver,
}

/// `intersection-v0`.
pub type IntersectionEnv = DrivingEnv<Intersection>;

impl DrivingEnv<Intersection> {
    /// Builds from a user config merged one level deep over the defaults.
    pub fn from_json(config: &Value) -> Result<Self, EnvError> {
        let merged = merge_top_level(
            serde_json::to_value(IntersectionConfig::default()).expect("config serialises"),
            config,
        )?;
        Self::new(parse_config(&merged)?)
    }

    /// Builds from a config (validated here).
    pub fn new(cfg: IntersectionConfig) -> Result<Self, EnvError> {
        cfg.validate()?;
        let observer = RoadObserver::new(
            &cfg.observation,
            cfg.policy_frequency,
            (0, 0),
            1,
            VEHICLE_CAPACITY,
        )
        .expect("validate admits Kinematics only");
        let mut world = World::new(intersection_network());
        world.regulated = true;
        world.idm.distance_wanted = 7.0;
        world.idm.comfort_acc_max = 6.0;
        world.idm.comfort_acc_min = -3.0;
        Ok(Self::from_scenario(Intersection { cfg, observer }, world))
    }
}

/// A standard normal draw (Box–Muller on the env's RNG; highway-env uses numpy's).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `plan_route_to(destination)`: the current lane, then the shortest path's roads.
fn plan_route(world: &World, v: &mut Vehicle, destination: &str) {
    let mut steps = vec![RouteStep {
        from: v.lane_index.from,
        to: v.lane_index.to,
        id: Some(v.lane_index.id),
    }];
    if let Some(goal) = world.network.node_id(destination) {
        let path = world.network.shortest_path(v.lane_index.to, goal);
        for w in path.windows(2) {
            steps.push(RouteStep {
                from: w[0],
                to: w[1],
                id: None,
            });
        }
    }
    steps.truncate(super::road::MAX_ROUTE);
    v.route = Route::from_steps(&steps).expect("truncated to the capacity");
    v.routed = true;
}

/// `_spawn_vehicle(longitudinal, position_deviation, speed_deviation, spawn_probability,
/// go_straight)`.
fn spawn(
    world: &mut World,
    rng: &mut ChaCha8Rng,
    longitudinal: f64,
    pos_dev: f64,
    speed_dev: f64,
    p: f64,
    go_straight: bool,
) {
    if rng.random::<f64>() > p {
        return;
    }
    let r0 = rng.random_range(0..4usize);
    let mut r1 = rng.random_range(0..3usize);
    if r1 >= r0 {
        r1 += 1;
    }
    if go_straight {
        r1 = (r0 + 2) % 4;
    }
    let s = longitudinal + 5.0 + normal(rng) * pos_dev;
    let speed = 8.0 + normal(rng) * speed_dev;
    let (Some(o), Some(ir)) = (
        world.network.node_id(&format!("o{r0}")),
        world.network.node_id(&format!("ir{r0}")),
    ) else {
        return;
    };
    let lane = world.network.lane(LaneIndex::new(o, ir, 0));
    let (pos, h) = (lane.position(s, 0.0), lane.heading_at(s));
    if world.vehicles.iter().any(|v| {
        let (dx, dy) = (v.position[0] - pos[0], v.position[1] - pos[1]);
        (dx * dx + dy * dy).sqrt() < 15.0
    }) {
        return;
    }
    if world.vehicles.len() == world.vehicles.capacity() {
        return; // full: never grow the list mid-episode
    }
    let g = world.network.closest_lane(pos, h);
    let mut v = Vehicle::new(Kind::Idm, pos, h, speed, world.network.index_of(g), g);
    v.timer = py_mod(
        (pos[0] + pos[1]) * std::f64::consts::PI,
        world.idm.lane_change_delay,
    );
    plan_route(world, &mut v, &format!("o{r1}"));
    let [lo, hi] = world.idm.delta_range;
    v.delta = lo + (hi - lo) * rng.random::<f64>();
    world.vehicles.push(v);
}

fn has_arrived(world: &World, v: &Vehicle, exit_distance: f64) -> bool {
    let from = world.network.node_name(v.lane_index.from);
    let to = world.network.node_name(v.lane_index.to);
    from.contains("il")
        && to.contains('o')
        && world.network.lanes()[v.lane]
            .local_coordinates(v.position)
            .0
            >= exit_distance
}

/// `_clear_vehicles`: drop non-ego vehicles about to leave (on an il → o lane within
/// 4·LENGTH of its end) or without a route.
fn clear_vehicles(world: &mut World) {
    let net = &world.network;
    let ego = world.ego;
    let (mut k, mut new_ego) = (0, 0);
    world.vehicles.retain(|v| {
        k += 1;
        if k - 1 == ego {
            return true;
        }
        let from = net.node_name(v.lane_index.from);
        let to = net.node_name(v.lane_index.to);
        let lane = &net.lanes()[v.lane];
        let leaving = from.contains("il")
            && to.contains('o')
            && lane.local_coordinates(v.position).0 >= lane.length - 4.0 * LENGTH;
        let keep = !leaving && v.routed;
        if keep && k - 1 < ego {
            new_ego += 1;
        }
        keep
    });
    world.ego = new_ego;
}

impl Scenario for Intersection {
    type Config = IntersectionConfig;
    type Details = Details;
    type Extras = ();

    fn id(&self) -> &'static str {
        ID
    }

    fn config(&self) -> &IntersectionConfig {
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
        let lo = (cfg.collision_reward.min(0.0) + cfg.arrived_reward.min(0.0)).min(0.0);
        let hi =
            (cfg.high_speed_reward.max(0.0) + cfg.arrived_reward.max(0.0)).max(cfg.arrived_reward);
        (lo as f32, hi as f32)
    }

    fn detail_keys(&self) -> Vec<String> {
        let mut keys = reward_keys(&REWARD_KEYS);
        keys.extend(["agents_rewards", "agents_terminated"].map(String::from));
        keys
    }

    fn capacity(&self) -> (usize, usize) {
        (VEHICLE_CAPACITY, 0)
    }

    fn max_vehicles(&self) -> usize {
        VEHICLE_CAPACITY
    }

    fn populate(
        &mut self,
        world: &mut World,
        rng: &mut ChaCha8Rng,
        action: &ActionType,
    ) -> Result<(), EnvError> {
        let cfg = &self.cfg;
        if let Some(scene) = &cfg.scene {
            return place_scene(world, scene, action.ego_kind());
        }
        let n = cfg.initial_vehicle_count;
        for t in 0..n.saturating_sub(1) {
            let s = if n > 1 {
                t as f64 * (80.0 / (n - 1) as f64)
            } else {
                0.0
            };
            spawn(world, rng, s, 1.0, 1.0, 0.6, false);
        }
        let dt = 1.0 / cfg.simulation_frequency as f64;
        world.prepare();
        for _ in 0..3 * cfg.simulation_frequency {
            world.act();
            world.step(dt);
        }
        spawn(world, rng, 60.0, 0.1, 0.0, 1.0, true);
        // The ego: an MDP vehicle on (o0, ir0, 0) at s = 60 + 5·N(1, 1), 10 m/s, heading at 60 m.
        let (o0, ir0) = (
            world.network.node_id("o0").expect("node"),
            world.network.node_id("ir0").expect("node"),
        );
        let lane = world.network.lane(LaneIndex::new(o0, ir0, 0));
        let s = 60.0 + 5.0 * (1.0 + normal(rng));
        let (pos, h, speed) = (
            lane.position(s, 0.0),
            lane.heading_at(60.0),
            lane.speed_limit.unwrap_or(10.0),
        );
        let g = world.network.closest_lane(pos, h);
        let mut ego = Vehicle::new(
            action.ego_kind(),
            pos,
            h,
            speed,
            world.network.index_of(g),
            g,
        );
        let destination = match &cfg.destination {
            Some(d) => d.clone(),
            None => format!("o{}", rng.random_range(1..4)),
        };
        if ego.kind.is_controlled() {
            plan_route(world, &mut ego, &destination);
            ego.speed_index = speed_to_index(speed, &world.target_speeds);
            ego.target_speed = world.target_speeds[ego.speed_index];
        }
        // Appended last, as highway-env does; then vehicles within 20 m of it are removed.
        world.vehicles.retain(|v| {
            let (dx, dy) = (v.position[0] - pos[0], v.position[1] - pos[1]);
            (dx * dx + dy * dy).sqrt() >= 20.0
        });
        world.vehicles.push(ego);
        world.ego = world.vehicles.len() - 1;
        Ok(())
    }

    fn observe(&mut self, world: &World, rng: &mut ChaCha8Rng, obs: &mut [f32]) {
        self.observer.observe(world, world.ego, rng, obs);
    }

    fn outcome(&self, world: &World, _action: &[f32]) -> Outcome<Details> {
        let c = &self.cfg;
        let ego = &world.vehicles[world.ego];
        let scaled = lmap(ego.speed, c.reward_speed_range, [0.0, 1.0]);
        let arrived = has_arrived(world, ego, 25.0);
        let on_road = world.network.lanes()[ego.lane].on_lane(ego.position);
        let terms = [
            ego.crashed as u8 as f64,
            scaled.clamp(0.0, 1.0),
            arrived as u8 as f64,
            on_road as u8 as f64,
        ];
        let mut r = 0.0;
        r += c.collision_reward * terms[0];
        r += c.high_speed_reward * terms[1];
        r += c.arrived_reward * terms[2];
        r += 0.0 * terms[3];
        if arrived {
            r = c.arrived_reward;
        }
        r *= terms[3];
        if c.normalize_reward {
            r = lmap(r, [c.collision_reward, c.arrived_reward], [0.0, 1.0]);
        }
        let dt = 1.0 / c.simulation_frequency as f64;
        Outcome {
            reward: r,
            terminated: ego.crashed || arrived || (c.offroad_terminal && !on_road),
            crashed: ego.crashed,
            off_road: !on_road,
            min_ttc: min_ttc_swept(world, world.ego, c.ttc_margin, dt),
            speed: ego.speed,
            details: Details {
                terms,
                agents_reward: r,
                agents_terminated: ego.crashed || arrived,
            },
        }
    }

    /// One draw whatever the action's size (highway-env samples the ego's action once).
    fn reset_samples(&self, _action_dim: usize) -> usize {
        1
    }

    /// After the observation and reward: clear leaving vehicles, maybe spawn one.
    fn after_step(&mut self, world: &mut World, rng: &mut ChaCha8Rng) {
        clear_vehicles(world);
        spawn(world, rng, 0.0, 1.0, 1.0, self.cfg.spawn_probability, false);
    }

    fn extras(&self) {}

    fn set_extras(&mut self, _: ()) {}

    fn render_anchor(&self, world: &World) -> [f64; 2] {
        world
            .vehicles
            .get(world.ego)
            .map_or([0.0; 2], |v| v.position)
    }
}
