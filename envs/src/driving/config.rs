//! Config pieces shared by the driving scenarios: the `observation` and `action` dicts and the
//! explicit scene. Keys and defaults are highway-env 1.12.1's (`envs/common/observation.py`,
//! `envs/common/action.py`), so a highway-env config dict ports unchanged. highway-env ignores
//! keys it does not know; here the keys some of its own default configs pass without effect are
//! accepted and documented as ignored, and anything else is refused.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::config::invalid;
use crate::EnvError;

/// The `observation` dict, selected by its `"type"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type")]
pub enum ObservationConfig {
    Kinematics(KinematicsConfig),
    KinematicsGoal(KinematicsGoalConfig),
    OccupancyGrid(OccupancyGridConfig),
    TimeToCollision(TtcObservationConfig),
    LidarObservation(LidarConfig),
}

/// `LidarObservation`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LidarConfig {
    /// Angular sectors. Default 16.
    pub cells: usize,
    /// m. Default 60.
    pub maximum_range: f64,
    /// Divide by maximum_range. Default true.
    pub normalize: bool,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            cells: 16,
            maximum_range: 60.0,
            normalize: true,
        }
    }
}

impl LidarConfig {
    pub fn validate(&self, key: &str) -> Result<(), EnvError> {
        if !(1..=3600).contains(&self.cells) {
            return Err(invalid(format!("{key}.cells"), "must be in 1..=3600"));
        }
        positive(&format!("{key}.maximum_range"), self.maximum_range)
    }
}

/// `TimeToCollisionObservation` (needs a DiscreteMetaAction ego: it ranges over its target
/// speeds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TtcObservationConfig {
    /// Seconds ahead; the time axis has `horizon · policy_frequency` bins. Default 10.
    pub horizon: f64,
}

impl Default for TtcObservationConfig {
    fn default() -> Self {
        Self { horizon: 10.0 }
    }
}

/// `OccupancyGridObservation` (defaults from its class attributes and `__init__`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OccupancyGridConfig {
    /// Layers. Default `["presence", "vx", "vy", "on_road"]`; any Kinematics feature or `on_road`.
    pub features: Vec<String>,
    /// `[[x_min, x_max], [y_min, y_max]]`, m. Default ±27.5 on both axes.
    pub grid_size: [[f64; 2]; 2],
    /// Cell size, m. Default `[5, 5]`.
    pub grid_step: [f64; 2],
    /// `null` (default): vx, vy mapped from ±2·MAX_SPEED.
    pub features_range: Option<BTreeMap<String, [f64; 2]>>,
    /// highway-env raises NotImplementedError for true; refused here.
    pub absolute: bool,
    /// Cells in the observer's frame instead of the world frame. Default false.
    pub align_to_vehicle_axes: bool,
    /// Default true.
    pub clip: bool,
    /// Values mapped to 0..255 (carried as f32). Default false.
    pub as_image: bool,
}

impl Default for OccupancyGridConfig {
    fn default() -> Self {
        Self {
            features: ["presence", "vx", "vy", "on_road"]
                .map(String::from)
                .to_vec(),
            grid_size: [[-27.5, 27.5], [-27.5, 27.5]],
            grid_step: [5.0, 5.0],
            features_range: None,
            absolute: false,
            align_to_vehicle_axes: false,
            clip: true,
            as_image: false,
        }
    }
}

impl OccupancyGridConfig {
    pub fn validate(&self, key: &str) -> Result<(), EnvError> {
        if self.features.is_empty() {
            return Err(invalid(
                format!("{key}.features"),
                "needs at least one layer",
            ));
        }
        for (i, f) in self.features.iter().enumerate() {
            if f != "on_road" && !KINEMATICS_FEATURES.contains(&f.as_str()) {
                return Err(invalid(
                    format!("{key}.features[{i}]"),
                    format!(
                        "unknown feature `{f}`; valid: on_road, {}",
                        KINEMATICS_FEATURES.join(", ")
                    ),
                ));
            }
        }
        for a in 0..2 {
            range(&format!("{key}.grid_size[{a}]"), self.grid_size[a])?;
            positive(&format!("{key}.grid_step[{a}]"), self.grid_step[a])?;
            let cells = ((self.grid_size[a][1] - self.grid_size[a][0]) / self.grid_step[a]).floor();
            if !(1.0..=1000.0).contains(&cells) {
                return Err(invalid(
                    format!("{key}.grid_step[{a}]"),
                    "the grid needs 1..=1000 cells per axis",
                ));
            }
        }
        if let Some(r) = &self.features_range {
            for (f, lohi) in r {
                range(&format!("{key}.features_range.{f}"), *lohi)?;
            }
        }
        if self.absolute {
            return Err(invalid(
                format!("{key}.absolute"),
                "absolute grids are not implemented (highway-env raises too)",
            ));
        }
        Ok(())
    }
}

impl Default for ObservationConfig {
    fn default() -> Self {
        ObservationConfig::Kinematics(KinematicsConfig::default())
    }
}

/// Every feature `Vehicle.to_dict` provides.
pub const KINEMATICS_FEATURES: [&str; 13] = [
    "presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h", "cos_d", "sin_d", "long_off",
    "lat_off", "ang_off",
];

/// `KinematicObservation` (defaults from its `__init__`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KinematicsConfig {
    /// Default `["presence", "x", "y", "vx", "vy"]`; any of [`KINEMATICS_FEATURES`].
    pub features: Vec<String>,
    /// Rows, the ego included. Default 5.
    pub vehicles_count: usize,
    /// `{feature: [lo, hi]}` mapped to [−1, 1]; `null` (default) is the auto range
    /// x ±5·MAX_SPEED, y ±4·lanes, vx/vy ±2·MAX_SPEED.
    pub features_range: Option<BTreeMap<String, [f64; 2]>>,
    /// Other rows in absolute coordinates (the ego row always is). Default false.
    pub absolute: bool,
    /// `"sorted"` by |lane distance| (default) or `"shuffled"`.
    pub order: String,
    /// Default true.
    pub normalize: bool,
    /// Default true.
    pub clip: bool,
    /// Include vehicles more than 10 m behind. Default false.
    pub see_behind: bool,
    /// Real cos_d/sin_d for other rows. Default false.
    pub observe_intentions: bool,
    /// Obstacles among the rows. Default true.
    pub include_obstacles: bool,
    /// Accepted and ignored, as by highway-env (intersection's default config passes it).
    pub flatten: Option<bool>,
}

impl Default for KinematicsConfig {
    fn default() -> Self {
        Self {
            features: ["presence", "x", "y", "vx", "vy"]
                .map(String::from)
                .to_vec(),
            vehicles_count: 5,
            features_range: None,
            absolute: false,
            order: "sorted".into(),
            normalize: true,
            clip: true,
            see_behind: false,
            observe_intentions: false,
            include_obstacles: true,
            flatten: None,
        }
    }
}

/// `KinematicsGoalObservation`: `observation = achieved_goal = ego features / scales`,
/// `desired_goal = goal features / scales`. It accepts every Kinematics key; only `features`
/// and `scales` have an effect (as in highway-env).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KinematicsGoalConfig {
    /// parking-v0: `["x", "y", "vx", "vy", "cos_h", "sin_h"]`.
    pub features: Vec<String>,
    /// One per feature; parking-v0: `[100, 100, 5, 5, 1, 1]`.
    pub scales: Vec<f64>,
    /// parking-v0 passes false; no effect.
    pub normalize: bool,
    // Kinematics keys, accepted without effect.
    pub vehicles_count: Option<usize>,
    pub features_range: Option<BTreeMap<String, [f64; 2]>>,
    pub absolute: Option<bool>,
    pub order: Option<String>,
    pub clip: Option<bool>,
    pub see_behind: Option<bool>,
    pub observe_intentions: Option<bool>,
    pub include_obstacles: Option<bool>,
    pub flatten: Option<bool>,
}

impl Default for KinematicsGoalConfig {
    fn default() -> Self {
        Self {
            features: ["x", "y", "vx", "vy", "cos_h", "sin_h"]
                .map(String::from)
                .to_vec(),
            scales: vec![100.0, 100.0, 5.0, 5.0, 1.0, 1.0],
            normalize: false,
            vehicles_count: None,
            features_range: None,
            absolute: None,
            order: None,
            clip: None,
            see_behind: None,
            observe_intentions: None,
            include_obstacles: None,
            flatten: None,
        }
    }
}

impl KinematicsGoalConfig {
    pub fn validate(&self, key: &str) -> Result<(), EnvError> {
        if self.features.is_empty() {
            return Err(invalid(
                format!("{key}.features"),
                "needs at least one feature",
            ));
        }
        for (i, f) in self.features.iter().enumerate() {
            if !KINEMATICS_FEATURES.contains(&f.as_str()) {
                return Err(invalid(
                    format!("{key}.features[{i}]"),
                    format!(
                        "unknown feature `{f}`; valid: {}",
                        KINEMATICS_FEATURES.join(", ")
                    ),
                ));
            }
        }
        if self.scales.len() != self.features.len() {
            return Err(invalid(
                format!("{key}.scales"),
                "needs one scale per feature",
            ));
        }
        for (i, s) in self.scales.iter().enumerate() {
            if !(s.is_finite() && *s != 0.0) {
                return Err(invalid(
                    format!("{key}.scales[{i}]"),
                    "must be finite and non-zero",
                ));
            }
        }
        Ok(())
    }
}

/// The `action` dict, selected by its `"type"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type")]
pub enum ActionConfig {
    DiscreteMetaAction(DiscreteMetaConfig),
    ContinuousAction(ContinuousConfig),
    DiscreteAction(DiscreteConfig),
}

impl Default for ActionConfig {
    fn default() -> Self {
        ActionConfig::DiscreteMetaAction(DiscreteMetaConfig::default())
    }
}

/// `DiscreteMetaAction`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DiscreteMetaConfig {
    /// Default true.
    pub longitudinal: bool,
    /// Default true.
    pub lateral: bool,
    /// `null` (default) is `MDPVehicle.DEFAULT_TARGET_SPEEDS = [20, 25, 30]`.
    pub target_speeds: Option<Vec<f64>>,
}

impl Default for DiscreteMetaConfig {
    fn default() -> Self {
        Self {
            longitudinal: true,
            lateral: true,
            target_speeds: None,
        }
    }
}

/// `ContinuousAction`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContinuousConfig {
    /// `null` (default) is `ACCELERATION_RANGE = (−5, 5)` m/s². Valid: two different numbers
    /// within ±1e6.
    pub acceleration_range: Option<[f64; 2]>,
    /// `null` (default) is `STEERING_RANGE = (−π/4, π/4)` rad. Valid: two different numbers
    /// within ±1e6.
    pub steering_range: Option<[f64; 2]>,
    /// Sets the ego's MIN/MAX_SPEED when given. Default `null`.
    pub speed_range: Option<[f64; 2]>,
    /// Default true.
    pub longitudinal: bool,
    /// Default true.
    pub lateral: bool,
    /// `true` selects highway-env's BicycleVehicle, which is not implemented (refused).
    pub dynamical: bool,
    /// Clip actions to [−1, 1]. Default true.
    pub clip: bool,
    /// Accepted and ignored, as by highway-env (racetrack's default config passes it).
    pub target_speeds: Option<Vec<f64>>,
}

impl Default for ContinuousConfig {
    fn default() -> Self {
        Self {
            acceleration_range: None,
            steering_range: None,
            speed_range: None,
            longitudinal: true,
            lateral: true,
            dynamical: false,
            clip: true,
            target_speeds: None,
        }
    }
}

/// `DiscreteAction`: a grid over the continuous action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DiscreteConfig {
    pub acceleration_range: Option<[f64; 2]>,
    pub steering_range: Option<[f64; 2]>,
    pub longitudinal: bool,
    pub lateral: bool,
    pub dynamical: bool,
    pub clip: bool,
    /// Values per axis (`linspace(−1, 1, n)`). Default 3.
    pub actions_per_axis: usize,
    /// Accepted and ignored.
    pub target_speeds: Option<Vec<f64>>,
}

impl Default for DiscreteConfig {
    fn default() -> Self {
        Self {
            acceleration_range: None,
            steering_range: None,
            longitudinal: true,
            lateral: true,
            dynamical: false,
            clip: true,
            actions_per_axis: 3,
            target_speeds: None,
        }
    }
}

/// A lane `[from, to, id]` by node names, as highway-env writes lane indices.
pub type LaneSpec = (String, String, u16);
/// A route step `[from, to, id or null]`.
pub type RouteSpec = (String, String, Option<u16>);

/// An explicit initial scene: every vehicle and object, so that a scene can be pinned,
/// replayed and compared with highway-env step by step. Vehicle `ego` (0) is the ego.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    pub vehicles: Vec<VehicleSpec>,
    #[serde(default)]
    pub objects: Vec<ObjectSpec>,
    /// parking-v0: the goal landmark (its length and width default to 2 m, and it is never
    /// solid).
    #[serde(default)]
    pub goal: Option<ObjectSpec>,
    /// intersection-v0: the RegulatedRoad's frame counter (`road.steps`), which sets the phase
    /// of its 2 Hz priority rules (45 after a random reset).
    #[serde(default)]
    pub road_steps: Option<u64>,
    /// Which vehicle is the ego. Default 0; only intersection-v0 accepts another (highway-env
    /// appends its ego last there).
    #[serde(default)]
    pub ego: Option<usize>,
}

/// One vehicle of an explicit scene. Absent fields take highway-env's constructor defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// `"mdp"`, `"vehicle"` (plain kinematic), `"controlled"` or `"idm"`. The ego's kind
    /// follows the action type when absent; others default to `"idm"`.
    #[serde(default)]
    pub kind: Option<String>,
    pub position: [f64; 2],
    #[serde(default)]
    pub heading: f64,
    #[serde(default)]
    pub speed: f64,
    /// Defaults to `speed` (`target_speed or speed`); an MDP ego snaps it to its grid.
    #[serde(default)]
    pub target_speed: Option<f64>,
    /// Defaults to the closest lane.
    #[serde(default)]
    pub target_lane_index: Option<LaneSpec>,
    /// IDM exponent δ; default `DELTA = 4`.
    #[serde(default)]
    pub delta: Option<f64>,
    /// MOBIL timer; default `(Σ position · π) mod LANE_CHANGE_DELAY`.
    #[serde(default)]
    pub timer: Option<f64>,
    #[serde(default)]
    pub route: Vec<RouteSpec>,
    #[serde(default)]
    pub check_collisions: Option<bool>,
    #[serde(default)]
    pub enable_lane_change: Option<bool>,
    #[serde(default)]
    pub crashed: bool,
    /// RegulatedRoad `is_yielding`.
    #[serde(default)]
    pub yielding: bool,
}

/// A static object of an explicit scene: an obstacle (solid) or a landmark (not solid).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    pub position: [f64; 2],
    #[serde(default)]
    pub heading: f64,
    #[serde(default = "two")]
    pub length: f64,
    #[serde(default = "two")]
    pub width: f64,
    #[serde(default = "yes")]
    pub solid: bool,
}

fn two() -> f64 {
    2.0
}
fn yes() -> bool {
    true
}

/// Largest magnitude of any number in a driving config (m, m/s, s, weights, …): far beyond
/// highway-env's scenes (roads of a few km, speeds of tens of m/s), small enough that every
/// state a scene can reach stays finite and inside the snapshot envelope.
pub const MAX_MAGNITUDE: f64 = 1e6;

pub(crate) fn finite(key: &str, v: f64) -> Result<(), EnvError> {
    crate::check_range(key, v, -MAX_MAGNITUDE..=MAX_MAGNITUDE).map(drop)
}

pub(crate) fn positive(key: &str, v: f64) -> Result<(), EnvError> {
    crate::check_range(key, v, crate::positive_up_to(MAX_MAGNITUDE)).map(drop)
}

pub(crate) fn range(key: &str, [lo, hi]: [f64; 2]) -> Result<(), EnvError> {
    let inside = |x: f64| x.is_finite() && x.abs() <= MAX_MAGNITUDE;
    if inside(lo) && inside(hi) && lo < hi {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!(
                "must be [low, high] with low < high, both within ±{MAX_MAGNITUDE:e}, got [{lo}, {hi}]"
            ),
        ))
    }
}

/// Most vehicles a scenario accepts; beyond this a config is refused, not allocated.
pub const MAX_VEHICLES: usize = 2000;
/// Most observation rows.
pub const MAX_ROWS: usize = 1000;

/// Merges `user` over `defaults` one level deep, as highway-env's `configure` (`dict.update`)
/// does: a user's `"observation"` dict replaces the default one whole.
pub(crate) fn merge_top_level(
    defaults: serde_json::Value,
    user: &serde_json::Value,
) -> Result<serde_json::Value, EnvError> {
    let mut merged = defaults;
    match user {
        serde_json::Value::Null => {}
        serde_json::Value::Object(map) => {
            let target = merged.as_object_mut().expect("defaults are an object");
            for (k, v) in map {
                target.insert(k.clone(), v.clone());
            }
        }
        _ => return Err(invalid("(root)", "a config must be a JSON object")),
    }
    Ok(merged)
}

impl KinematicsConfig {
    pub fn validate(&self, key: &str) -> Result<(), EnvError> {
        if self.features.is_empty() {
            return Err(invalid(
                format!("{key}.features"),
                "needs at least one feature",
            ));
        }
        for (i, f) in self.features.iter().enumerate() {
            if !KINEMATICS_FEATURES.contains(&f.as_str()) {
                return Err(invalid(
                    format!("{key}.features[{i}]"),
                    format!(
                        "unknown feature `{f}`; valid: {}",
                        KINEMATICS_FEATURES.join(", ")
                    ),
                ));
            }
        }
        if self.vehicles_count == 0 || self.vehicles_count > MAX_ROWS {
            return Err(invalid(
                format!("{key}.vehicles_count"),
                format!("must be in 1..={MAX_ROWS}"),
            ));
        }
        if let Some(r) = &self.features_range {
            for (f, lohi) in r {
                if !KINEMATICS_FEATURES.contains(&f.as_str()) {
                    return Err(invalid(
                        format!("{key}.features_range.{f}"),
                        "unknown feature",
                    ));
                }
                range(&format!("{key}.features_range.{f}"), *lohi)?;
            }
        }
        if self.order != "sorted" && self.order != "shuffled" {
            return Err(invalid(
                format!("{key}.order"),
                "must be \"sorted\" or \"shuffled\"",
            ));
        }
        Ok(())
    }
}

impl ActionConfig {
    pub fn validate(&self) -> Result<(), EnvError> {
        match self {
            ActionConfig::DiscreteMetaAction(c) => {
                if !c.longitudinal && !c.lateral {
                    return Err(invalid(
                        "action.longitudinal",
                        "longitudinal and/or lateral must be enabled",
                    ));
                }
                if let Some(ts) = &c.target_speeds {
                    if ts.is_empty() {
                        return Err(invalid("action.target_speeds", "needs at least one speed"));
                    }
                    for (i, &v) in ts.iter().enumerate() {
                        finite(&format!("action.target_speeds[{i}]"), v)?;
                    }
                }
            }
            ActionConfig::ContinuousAction(c) => {
                continuous_common(
                    c.acceleration_range,
                    c.steering_range,
                    c.longitudinal,
                    c.lateral,
                    c.dynamical,
                )?;
                if let Some(r) = c.speed_range {
                    range("action.speed_range", r)?;
                }
            }
            ActionConfig::DiscreteAction(c) => {
                continuous_common(
                    c.acceleration_range,
                    c.steering_range,
                    c.longitudinal,
                    c.lateral,
                    c.dynamical,
                )?;
                if !(2..=101).contains(&c.actions_per_axis) {
                    return Err(invalid("action.actions_per_axis", "must be in 2..=101"));
                }
            }
        }
        Ok(())
    }
}

fn continuous_common(
    acc: Option<[f64; 2]>,
    steer: Option<[f64; 2]>,
    longitudinal: bool,
    lateral: bool,
    dynamical: bool,
) -> Result<(), EnvError> {
    if !longitudinal && !lateral {
        return Err(invalid(
            "action.longitudinal",
            "longitudinal and/or lateral must be enabled",
        ));
    }
    if dynamical {
        return Err(invalid(
            "action.dynamical",
            "the dynamical BicycleVehicle is not implemented; use false",
        ));
    }
    for (k, r) in [
        ("action.acceleration_range", acc),
        ("action.steering_range", steer),
    ] {
        if let Some([lo, hi]) = r {
            // Within the driving configs' ±MAX_MAGNITUDE like every other number: the action is
            // kept in the vehicle's state, which a snapshot must be able to hold (a steering
            // range of ±1e18 passed the old finiteness check — found by the coverage-guided
            // fuzz, `fuzz/`).
            let inside = |x: f64| x.is_finite() && x.abs() <= MAX_MAGNITUDE;
            if !(inside(lo) && inside(hi) && lo != hi) {
                return Err(invalid(
                    k,
                    format!(
                        "must be two different numbers within ±{MAX_MAGNITUDE:e}, got [{lo}, {hi}]"
                    ),
                ));
            }
        }
    }
    Ok(())
}
