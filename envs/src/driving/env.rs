//! [`DrivingEnv`]: the one [`Env`] impl of every driving scenario.
//!
//! highway-env's scenarios share `AbstractEnv`: the same clock (`time += 1 / policy_frequency`,
//! truncation at `duration`), the same `_simulate` frame loop, the same step order (simulate →
//! observe → reward → terminal tests) and, here, the same cost channels, snapshot header and
//! what-if look-ahead for `cost`. That part lives here once; a [`Scenario`] supplies only what
//! differs: its road and traffic (`populate`), what a post-step world means (`outcome`), its
//! observation, the scenario-specific info columns, per-step spawning, snapshot extras and the
//! render anchor. Everything is generic (no `dyn`), so each scenario compiles to the code its
//! hand-written impl was.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::action::ActionType;
use super::common::{
    look_ahead, read_episode, read_last_world, simulate, write_episode, write_world,
};
use super::config::{ActionConfig, SceneSpec};
use super::world::World;
use crate::config::invalid;
use crate::snapshot::fingerprint;
use crate::{
    Env, EnvError, EnvOutput, EnvSpec, Episode, Image, SnapshotReader, SnapshotWriter, Space,
    StepResult,
};

/// Cost channels of every driving scenario: the ego crashed, left the road (parking: the lot),
/// or its time to collision is below the scenario's `ttc_margin`.
pub const COST_CHANNELS: [&str; 3] = ["collision", "off_road", "ttc"];

/// Longest episode a config may ask for, s (a day; highway-env's scenarios use 13–300 s).
pub const MAX_DURATION_S: f64 = 86_400.0;
/// Most decisions an episode may have (duration × policy_frequency), so that Make's count of
/// them and every per-episode counter stay small.
pub const MAX_EPISODE_STEPS: u32 = 1_000_000;

/// The `AbstractEnv` keys every scenario's config has, read by [`DrivingEnv`] (each config
/// keeps its own fields so that its JSON, defaults and docs stay highway-env's, key for key).
#[derive(Debug, Clone, Copy)]
pub struct BaseKeys<'a> {
    pub action: &'a ActionConfig,
    /// Frames per second.
    pub simulation_frequency: u32,
    /// Decisions per second; a step runs `simulation_frequency / policy_frequency` frames.
    pub policy_frequency: u32,
    /// Episode length, s: the episode is truncated once `time ≥ duration`. Valid: (0,
    /// `MAX_DURATION_S`] with duration × policy_frequency ≤ `MAX_EPISODE_STEPS`.
    pub duration: f64,
    /// Rendering: where the anchor sits in the picture, px/m, and the width `scaling` is for.
    pub centering_position: [f64; 2],
    pub scaling: f64,
    pub screen_width: u32,
    /// Only 1 is implemented.
    pub controlled_vehicles: usize,
    /// Only `false` is implemented.
    pub neighbour_vehicles_connected_lanes: bool,
    /// s: the `ttc` cost is 1 below it.
    pub ttc_margin: f64,
}

impl BaseKeys<'_> {
    /// The checks every scenario makes of these keys, in one order (run after the
    /// scenario's observation check, before its own keys).
    pub fn validate(&self) -> Result<(), EnvError> {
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
        // An episode of at most MAX_EPISODE_STEPS decisions: Make counts them (`steps_until`),
        // so an unbounded duration would make Make itself unbounded.
        crate::check_range(
            "duration",
            self.duration,
            crate::positive_up_to(MAX_DURATION_S),
        )?;
        let steps = self.duration * self.policy_frequency as f64;
        if steps > MAX_EPISODE_STEPS as f64 {
            return Err(invalid(
                "duration",
                format!(
                    "duration × policy_frequency must be at most {MAX_EPISODE_STEPS} decisions, got {steps:.3e}"
                ),
            ));
        }
        crate::check_range("scaling", self.scaling, crate::positive_up_to(1e6))?;
        crate::check_range("ttc_margin", self.ttc_margin, crate::positive_up_to(1e4))?;
        if self.controlled_vehicles != 1 {
            return Err(invalid(
                "controlled_vehicles",
                "only 1 controlled vehicle is implemented",
            ));
        }
        if self.neighbour_vehicles_connected_lanes {
            return Err(invalid(
                "neighbour_vehicles_connected_lanes",
                "only false is implemented",
            ));
        }
        Ok(())
    }
}

/// A scenario's config: the [`BaseKeys`] [`DrivingEnv`] reads from it.
pub trait ScenarioConfig: Serialize {
    fn base(&self) -> BaseKeys<'_>;
}

/// Implements [`ScenarioConfig`] for a config struct whose `AbstractEnv` fields carry their
/// highway-env names (every scenario's does).
macro_rules! impl_scenario_config {
    ($config:ty) => {
        impl $crate::driving::env::ScenarioConfig for $config {
            fn base(&self) -> $crate::driving::env::BaseKeys<'_> {
                $crate::driving::env::BaseKeys {
                    action: &self.action,
                    simulation_frequency: self.simulation_frequency,
                    policy_frequency: self.policy_frequency,
                    duration: self.duration,
                    centering_position: self.centering_position,
                    scaling: self.scaling,
                    screen_width: self.screen_width,
                    controlled_vehicles: self.controlled_vehicles,
                    neighbour_vehicles_connected_lanes: self.neighbour_vehicles_connected_lanes,
                    ttc_margin: self.ttc_margin,
                }
            }
        }
    };
}
pub(crate) use impl_scenario_config;

/// Checks that an explicit scene can be placed on `world`'s road under `action` (building it
/// now, so that a bad lane is refused by the config rather than by the first reset).
pub fn validate_scene(
    mut world: World,
    scene: &SceneSpec,
    action: &ActionConfig,
) -> Result<(), EnvError> {
    let action = ActionType::new(action);
    if let ActionType::DiscreteMeta { target_speeds, .. } = &action {
        world.target_speeds = target_speeds.clone();
    }
    super::common::place_scene(&mut world, scene, action.ego_kind())
}

/// Refuses a scene whose ego is not vehicle 0 (every scenario but intersection-v0).
pub fn ego_is_first(scene: &SceneSpec) -> Result<(), EnvError> {
    if scene.ego.is_some_and(|e| e != 0) {
        return Err(invalid("scene.ego", "the ego is vehicle 0 in this env"));
    }
    Ok(())
}

/// What a scenario makes of a world after a step (or after a `cost` look-ahead): the reward,
/// whether the episode terminates, what the cost channels and info row need.
#[derive(Debug, Clone, Copy)]
pub struct Outcome<D> {
    pub reward: f64,
    /// A terminal state of the MDP (crash, arrival, success, off-road where it ends the run).
    pub terminated: bool,
    /// The ego crashed (the `collision` cost and the `crashed` info key).
    pub crashed: bool,
    /// The `off_road` cost: off every lane (parking-v0: outside the lot).
    pub off_road: bool,
    /// s, ∞ when nothing closes in.
    pub min_ttc: f64,
    /// The ego's speed, m/s.
    pub speed: f64,
    /// The scenario's own info columns.
    pub details: D,
}

/// A scenario's info columns between the action and `min_ttc`, in its
/// [`Scenario::detail_keys`] order.
pub trait InfoColumns: Copy {
    /// Writes the columns into `info`, which is exactly as long as the detail keys.
    fn write(&self, info: &mut [f32]);
}

/// The info keys of reward terms: `rewards.<term>`, as highway-env's `info["rewards"]` dict
/// flattens.
pub fn reward_keys(terms: &[&str]) -> Vec<String> {
    terms.iter().map(|k| format!("rewards.{k}")).collect()
}

/// Reward terms, one column each.
impl<const N: usize> InfoColumns for [f64; N] {
    #[inline]
    fn write(&self, info: &mut [f32]) {
        for (i, t) in info.iter_mut().zip(self) {
            *i = *t as f32;
        }
    }
}

/// One 0/1 column.
impl InfoColumns for bool {
    #[inline]
    fn write(&self, info: &mut [f32]) {
        info[0] = *self as u8 as f32;
    }
}

/// Scenario state a snapshot carries between its header and the world.
pub trait SnapshotExtras: Copy {
    fn write(self, w: &mut SnapshotWriter);
    /// Reads what [`SnapshotExtras::write`] wrote; nothing is applied until the whole
    /// snapshot has been read.
    fn read(r: &mut SnapshotReader<'_>) -> Result<Self, EnvError>;
}

/// Nothing beyond the world.
impl SnapshotExtras for () {
    fn write(self, _: &mut SnapshotWriter) {}
    fn read(_: &mut SnapshotReader<'_>) -> Result<Self, EnvError> {
        Ok(())
    }
}

/// A count written as `u32` (the auto Kinematics range's lane count).
impl SnapshotExtras for usize {
    fn write(self, w: &mut SnapshotWriter) {
        w.u32(self as u32);
    }
    fn read(r: &mut SnapshotReader<'_>) -> Result<Self, EnvError> {
        Ok(r.u32()? as usize)
    }
}

/// What one driving scenario adds to [`DrivingEnv`]: the hooks where highway-env's
/// scenario classes override `AbstractEnv`. Hooks run in this order: `populate`, `after_reset`,
/// `observe` and `outcome` at reset; `observe`, `outcome`, `after_step` after each step's
/// frames; `outcome` on the what-if world in `cost`.
pub trait Scenario: Send + Sized + 'static {
    /// The scenario's config (highway-env's `default_config()` keys plus hardline's).
    type Config: ScenarioConfig;
    /// The scenario's info columns between `action` and `min_ttc`.
    type Details: InfoColumns;
    /// See [`SnapshotExtras`].
    type Extras: SnapshotExtras;

    /// The registry id (`highway-v0`, …).
    fn id(&self) -> &'static str;
    fn config(&self) -> &Self::Config;
    /// The config keys [`DrivingEnv`] reads.
    fn base(&self) -> BaseKeys<'_> {
        self.config().base()
    }
    fn observation_space(&self) -> Space;
    /// The smallest and largest reward of one step.
    fn reward_range(&self) -> (f32, f32);
    /// Info keys between the shared `speed`, `crashed`, `action…` and the final `min_ttc`.
    fn detail_keys(&self) -> Vec<String>;
    /// Most vehicles and objects an episode holds, reserved up front so stepping does not
    /// allocate.
    fn capacity(&self) -> (usize, usize);
    /// Most vehicles a snapshot may hold.
    fn max_vehicles(&self) -> usize {
        super::config::MAX_VEHICLES
    }

    /// Places the road's traffic for a new episode on `world`, which has the road and no
    /// vehicles or objects.
    fn populate(
        &mut self,
        world: &mut World,
        rng: &mut ChaCha8Rng,
        action: &ActionType,
    ) -> Result<(), EnvError>;
    /// Called once the new episode's world is placed and prepared.
    fn after_reset(&mut self, _world: &World) {}
    /// Writes the observation of `world` (the RNG is for shuffled Kinematics rows).
    fn observe(&mut self, world: &World, rng: &mut ChaCha8Rng, obs: &mut [f32]);
    /// What `world` (after a step under `action`) means.
    fn outcome(&self, world: &World, action: &[f32]) -> Outcome<Self::Details>;
    /// How many action samples highway-env's reset info draws (`action_space.sample()`).
    fn reset_samples(&self, action_dim: usize) -> usize {
        action_dim
    }
    /// Runs after a step's observation and reward (intersection-v0 spawns and clears traffic).
    fn after_step(&mut self, _world: &mut World, _rng: &mut ChaCha8Rng) {}

    /// The state a snapshot carries beyond the world (see [`SnapshotExtras`]).
    fn extras(&self) -> Self::Extras;
    /// Takes back what [`Scenario::extras`] gave, on a successful restore.
    fn set_extras(&mut self, extras: Self::Extras);
    /// Refuses a restored world this scenario cannot run.
    fn check_restored(&self, world: &World, needs_reset: bool) -> Result<(), EnvError> {
        if world.vehicles.is_empty() && !needs_reset {
            return Err(EnvError::InvalidSnapshot(
                "no ego in a running episode".into(),
            ));
        }
        Ok(())
    }
    /// The world point the picture centres on.
    fn render_anchor(&self, world: &World) -> [f64; 2];
    /// Goal scenarios (parking): [`Env::compute_reward`]. Others refuse.
    fn compute_reward(
        &self,
        _achieved: &[f32],
        _desired: &[f32],
        _out: &mut [f32],
    ) -> Result<(), EnvError> {
        Err(crate::not_a_goal_env(self.id()))
    }
}

/// A driving scenario behind the [`Env`] trait: the world, the clock, the RNG, the frame
/// counter and the what-if scratch of `cost`, owned once for every scenario.
pub struct DrivingEnv<S: Scenario> {
    scenario: S,
    spec: EnvSpec,
    fingerprint: u64,
    action: ActionType,
    world: World,
    /// The post-step world of a `cost` query, so the live one is never touched.
    what_if: World,
    rng: ChaCha8Rng,
    /// Seconds simulated in this episode (`AbstractEnv.time`).
    time: f64,
    /// Frames since reset (`AbstractEnv.steps`).
    frames: u64,
    episode: Episode,
}

impl<S: Scenario> DrivingEnv<S> {
    /// Wraps a scenario built from a validated config; `world` holds its road (and its IDM
    /// parameters and regulation), without traffic.
    pub fn from_scenario(scenario: S, mut world: World) -> Self {
        let base = scenario.base();
        let action = ActionType::new(base.action);
        if let ActionType::DiscreteMeta { target_speeds, .. } = &action {
            world.target_speeds = target_speeds.clone();
        }
        let (vehicles, objects) = scenario.capacity();
        world.vehicles.reserve(vehicles);
        world.objects.reserve(objects);
        let mut what_if = world.clone();
        what_if.vehicles.reserve(vehicles);
        what_if.objects.reserve(objects);
        let mut info_keys = vec!["speed".to_string(), "crashed".to_string()];
        match action.space() {
            Space::Box(b) => info_keys.extend((0..b.flat_dim()).map(|i| format!("action[{i}]"))),
            _ => info_keys.push("action".into()),
        }
        info_keys.extend(scenario.detail_keys());
        info_keys.push("min_ttc".into());
        let mut task_metrics = vec![crate::TaskMetric::rate("crashed")];
        if info_keys.iter().any(|k| k == "is_success") {
            task_metrics.insert(0, crate::TaskMetric::rate("is_success"));
        }
        let spec = EnvSpec {
            id: scenario.id().into(),
            observation_space: scenario.observation_space(),
            action_space: action.space(),
            cost_channels: COST_CHANNELS.iter().map(|s| s.to_string()).collect(),
            info_keys,
            reward_range: scenario.reward_range(),
            max_episode_steps: Some(steps_until(base.duration, base.policy_frequency)),
            backup_policies: vec!["brake".into()],
            task_metrics,
        };
        let fingerprint =
            fingerprint(&serde_json::to_vec(scenario.config()).expect("config serialises"));
        Self {
            scenario,
            spec,
            fingerprint,
            action,
            world,
            what_if,
            rng: ChaCha8Rng::seed_from_u64(0),
            time: 0.0,
            frames: 0,
            episode: Episode::new(),
        }
    }

    /// The validated config this instance was built from.
    pub fn config(&self) -> &S::Config {
        self.scenario.config()
    }

    /// The scenario's own part (its observation state, scratch).
    pub fn scenario(&self) -> &S {
        &self.scenario
    }

    /// The live road and vehicles, for inspection and tests.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Seconds simulated in this episode (`AbstractEnv.time`).
    pub fn time(&self) -> f64 {
        self.time
    }

    fn check(&self, action: &[f32]) -> Result<(), EnvError> {
        self.episode.check_running()?;
        self.spec.action_space.check_action(action)
    }

    /// Writes the info row: `speed`, `crashed`, the action, the scenario's details, `min_ttc`.
    #[inline]
    fn write_info(&self, o: &Outcome<S::Details>, action: &[f32], info: &mut [f32]) {
        info[0] = o.speed as f32;
        info[1] = o.crashed as u8 as f32;
        let na = self.spec.action_dim();
        info[2..2 + na].copy_from_slice(&action[..na]);
        let last = info.len() - 1;
        o.details.write(&mut info[2 + na..last]);
        info[last] = o.min_ttc as f32;
    }

    #[inline]
    fn write_costs(&self, o: &Outcome<S::Details>, costs: &mut [f32]) {
        costs[0] = o.crashed as u8 as f32;
        costs[1] = o.off_road as u8 as f32;
        costs[2] = (o.min_ttc < self.scenario.base().ttc_margin) as u8 as f32;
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

/// [`Env::memory_bound`] terms of the driving envs, bytes: per vehicle and per object the
/// scenario's `capacity()` reserves (its state, its route, its share of the frame caches and
/// of a snapshot, for the live world and the `cost` world each), per lane of the road network
/// (geometry, indices, edges), and once for the frame caches and the network's tables. The
/// frame caches of both worlds add, per lane and vehicle, `LANE_VEHICLE_BYTES` (a lane's row
/// may come to hold every vehicle) and, per pair of vehicles, `PAIR_BYTES` (the collision
/// sweep's candidate pairs may be all of them); both include a `Vec`'s doubling.
pub const VEHICLE_BYTES: u64 = 4 << 10;
pub const LANE_VEHICLE_BYTES: u64 = 2 * 2 * 16;
pub const PAIR_BYTES: u64 = 2 * 2 * 8;
pub const OBJECT_BYTES: u64 = 1 << 10;
pub const LANE_BYTES: u64 = 4 << 10;
pub const WORLD_BYTES: u64 = 256 << 10;

impl<S: Scenario> Env for DrivingEnv<S> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn compute_reward(
        &self,
        achieved: &[f32],
        desired: &[f32],
        out: &mut [f32],
    ) -> Result<(), EnvError> {
        self.scenario.compute_reward(achieved, desired, out)
    }

    /// [`spec_memory_bound`](crate::spec_memory_bound) + `WORLD_BYTES` + `LANE_BYTES` ×
    /// lanes + `VEHICLE_BYTES` × vehicles + `OBJECT_BYTES` × objects +
    /// `LANE_VEHICLE_BYTES` × lanes × vehicles + `PAIR_BYTES` × vehicles² / 2, with the
    /// vehicles and objects of the scenario's capacity (a function of the config's counts) and
    /// the lanes of its road (a function of the config).
    fn memory_bound(&self) -> u64 {
        let (vehicles, objects) = self.scenario.capacity();
        let lanes = self.world.network.lanes().len() as u64;
        crate::spec_memory_bound(&self.spec)
            .saturating_add(WORLD_BYTES)
            .saturating_add(LANE_BYTES.saturating_mul(lanes))
            .saturating_add(VEHICLE_BYTES.saturating_mul(vehicles as u64))
            .saturating_add(OBJECT_BYTES.saturating_mul(objects as u64))
            .saturating_add(
                LANE_VEHICLE_BYTES.saturating_mul(lanes.saturating_mul(vehicles as u64)),
            )
            .saturating_add(PAIR_BYTES.saturating_mul((vehicles as u64).pow(2) / 2))
    }

    fn needs_reset(&self) -> bool {
        self.episode.needs_reset()
    }

    fn reset(&mut self, seed: Option<u64>, out: EnvOutput<'_>) -> Result<(), EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let world = &mut self.world;
        world.vehicles.clear();
        world.objects.clear();
        world.frames = 0;
        self.scenario.populate(world, &mut self.rng, &self.action)?;
        self.world.prepare();
        self.time = 0.0;
        self.frames = 0;
        self.scenario.after_reset(&self.world);
        self.scenario.observe(&self.world, &mut self.rng, out.obs);
        // highway-env's reset info carries `action_space.sample()`.
        let na = self.spec.action_dim();
        let mut sample = [0.0f32; 2];
        for s in sample.iter_mut().take(self.scenario.reset_samples(na)) {
            *s = self.action.sample(&mut self.rng);
        }
        let o = self.scenario.outcome(&self.world, &sample[..na]);
        self.write_info(&o, &sample[..na], out.info);
        out.costs.fill(0.0);
        self.episode.start();
        Ok(())
    }

    fn step(&mut self, action: &[f32], out: EnvOutput<'_>) -> Result<StepResult, EnvError> {
        self.check(action)?;
        let base = self.scenario.base();
        let (sim_hz, policy_hz, duration) = (
            base.simulation_frequency,
            base.policy_frequency,
            base.duration,
        );
        self.time += 1.0 / policy_hz as f64;
        simulate(
            &self.action,
            sim_hz,
            policy_hz,
            &mut self.world,
            &mut self.frames,
            action,
        );
        self.scenario.observe(&self.world, &mut self.rng, out.obs);
        let o = self.scenario.outcome(&self.world, action);
        self.write_costs(&o, out.costs);
        self.write_info(&o, action, out.info);
        // highway-env reports truncation beside termination (it does not mask one by the other).
        let truncated = self.time >= duration;
        self.scenario.after_step(&mut self.world, &mut self.rng);
        Ok(self
            .episode
            .finish_step(o.reward as f32, o.terminated, truncated))
    }

    fn cost(
        &mut self,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<(), EnvError> {
        self.check(action)?;
        let base = self.scenario.base();
        look_ahead(
            &self.action,
            base.simulation_frequency,
            base.policy_frequency,
            &self.world,
            &mut self.what_if,
            self.frames,
            action,
        );
        let o = self.scenario.outcome(&self.what_if, action);
        self.write_costs(&o, costs);
        self.write_info(&o, action, info);
        Ok(())
    }

    fn snapshot(&self) -> Vec<u8> {
        let mut w = SnapshotWriter::new(self.spec.id.as_str(), self.fingerprint);
        write_episode(
            &mut w,
            self.episode.needs_reset(),
            self.time,
            self.frames,
            &self.rng,
        );
        self.scenario.extras().write(&mut w);
        write_world(&mut w, &self.world);
        w.finish()
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        let mut r = SnapshotReader::new(bytes, self.spec.id.as_str(), self.fingerprint)?;
        let header = read_episode(&mut r)?;
        let extras = S::Extras::read(&mut r)?;
        let mut world = read_last_world(r, &self.world, self.scenario.max_vehicles())?;
        self.scenario.check_restored(&world, header.needs_reset)?;
        // Keep the room `capacity` promised (intersection-v0 spawns into it).
        let (vehicles, _) = self.scenario.capacity();
        if world.vehicles.capacity() < vehicles {
            world.vehicles.reserve(vehicles - world.vehicles.len());
        }
        self.episode = Episode::restored(header.needs_reset);
        self.time = header.time;
        self.frames = header.frames;
        self.rng = header.rng;
        self.scenario.set_extras(extras);
        self.world = world;
        self.world.prepare();
        Ok(())
    }

    /// `brake`: [`ActionType::brake`] for the ego. Rollouts run through snapshots (the
    /// default), so the backup sees exactly the world a step would.
    fn backup_action(&self, backup: usize, action: &mut [f32]) -> Result<(), EnvError> {
        if backup != 0 {
            return Err(crate::rollout::no_backup(&self.spec, backup));
        }
        let hz = self.scenario.base().policy_frequency;
        self.action.brake(&self.world, self.world.ego, hz, action);
        Ok(())
    }

    fn render(&self, width: u32, height: u32) -> Result<Image, EnvError> {
        let base = self.scenario.base();
        super::render::draw(
            &self.world,
            self.scenario.render_anchor(&self.world),
            base.centering_position,
            base.scaling,
            width,
            height,
            base.screen_width,
        )
    }
}
