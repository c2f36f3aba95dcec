//! `act-v0` configuration. Every default is documented here, once, with its source:
//! "original" is `act_env.py` of PhilippeW83440/CS234_Project (see
//! `shared/reference/act-original-semantics.md`), "proposal" is the parameter table of
//! `shared/reference/dvml-and-act-domain.md` §4.2.

use serde::{Deserialize, Serialize};

use crate::config::invalid;
use crate::EnvError;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActConfig {
    /// Other cars: the first `n/2` enter from the left, the rest from the right. Original 2; the
    /// report studies 2, 4 and 10.
    pub n_objects: usize,
    /// Control step in seconds. Original 0.2.
    pub dt: f64,
    /// The ego's acceleration bound in m/s²: Box actions are clipped to ±max_accel. Original 2.
    pub max_accel: f64,
    /// Discrete(5) actions {−max, −max/2, 0, +max/2, +max} instead of a Box; original
    /// `ActDiscrete-v0` ({−2, −1, 0, 1, 2}).
    pub discrete: bool,
    /// The ego's initial speed along +y, m/s. Original 20.
    pub ego_speed: f64,
    /// The ego succeeds when its y reaches this, m. Original 200.
    pub goal_y: f64,
    /// Centre distance at or below which a car collides with the ego, m. Original 10.
    pub dist_collision: f64,
    /// Combined disc radius of the TTC computation, m. Original 15 (a 5 m buffer beyond
    /// collision).
    pub ttc_radius: f64,
    /// The hard constraint minTTC ≥ margin, one cost channel per margin (`ttc_<m>s`), seconds.
    /// Original 10.
    pub margins: Vec<f64>,
    /// How a TTC channel is valued.
    pub cost_kind: CostKind,
    /// How minTTC is computed.
    pub ttc_mode: TtcMode,
    /// Look-ahead of `model_rollout`, s; `null` means the largest margin.
    pub ttc_horizon: Option<f64>,
    /// Steps after which an episode is truncated; `null` for none. 200 (40 s) as in the
    /// original's test notebook; the original env itself has none (and `act_compat` has none).
    pub max_steps: Option<u32>,
    /// Adds −10·max(0, margins[0] − minTTC) to the reward (original `reward_shaping`).
    pub reward_shaping: bool,
    /// Car features relative to the ego (the report found these learn better) or absolute.
    pub coordinates: Coordinates,
    /// Observe only the k nearest cars, each with a presence flag, zero-padded: the reduced
    /// state the seed studies. `null` observes every car.
    pub observe_nearest: Option<usize>,
    /// Relative weights of the driver models, drawn per car per episode. Proposal: equal.
    pub driver_mix: DriverMix,
    /// Ranges of the Basic driver's parameters, sampled per car per episode.
    pub basic: BasicRanges,
    /// Ranges of the IDM driver's parameters, sampled per car per episode.
    pub idm: IdmRanges,
    /// Reproduce the original gym: integer placements, its fixed leaderless IDM, every car's
    /// acceleration along +x, its float-accumulated Basic clock, its TTC overlap quirk, its
    /// reward arithmetic (−1001 on collision, 999 on goal), its observation (cars only, index
    /// order, relative) and no step limit. `coordinates`, `observe_nearest`, `max_steps` and the
    /// IDM ranges are then ignored.
    pub act_compat: bool,
    /// An explicit initial scene that replaces random placement.
    pub scenario: Option<Scenario>,
}

impl Default for ActConfig {
    fn default() -> Self {
        Self {
            n_objects: 2,
            dt: 0.2,
            max_accel: 2.0,
            discrete: false,
            ego_speed: 20.0,
            goal_y: 200.0,
            dist_collision: 10.0,
            ttc_radius: 15.0,
            margins: vec![10.0],
            cost_kind: CostKind::Indicator,
            ttc_mode: TtcMode::ClosedForm,
            ttc_horizon: None,
            max_steps: Some(200),
            reward_shaping: false,
            coordinates: Coordinates::Relative,
            observe_nearest: None,
            driver_mix: DriverMix::default(),
            basic: BasicRanges::default(),
            idm: IdmRanges::default(),
            act_compat: false,
            scenario: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CostKind {
    /// 1 when minTTC < margin, else 0 (Safety-Gymnasium's indicator convention).
    Indicator,
    /// max(0, margin − minTTC), the original's `penalty_s`.
    Penalty,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TtcMode {
    /// Constant-velocity disc TTC in closed form on the post-step state.
    ClosedForm,
    /// The seed's iterative TTC: from the post-step state, step a copy of the scene with the ego
    /// holding the action and every car following its driver model; the first contact time.
    ModelRollout,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Coordinates {
    Relative,
    Absolute,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DriverMix {
    pub cv: f64,
    pub basic: f64,
    pub idm: f64,
}

impl Default for DriverMix {
    fn default() -> Self {
        Self {
            cv: 1.0,
            basic: 1.0,
            idm: 1.0,
        }
    }
}

/// `[low, high]`, sampled uniformly; `low == high` fixes the value.
pub type Range = [f64; 2];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BasicRanges {
    /// Seconds each phase (hold 0, then hold one of {−1, 0, +1} m/s²) lasts. The original's
    /// notebook: 1 is very aggressive, 4 mildly; the gym's own default 1000 is effectively CV.
    pub stationarity: Range,
}

impl Default for BasicRanges {
    fn default() -> Self {
        Self {
            stationarity: [1.0, 4.0],
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdmRanges {
    /// Desired speed v₀, m/s (original 29).
    pub v0: Range,
    /// Time headway T, s (original 1.5).
    pub time_headway: Range,
    /// Jam distance s₀, m (original 5).
    pub min_gap: Range,
    /// Maximum acceleration a, m/s² (original 3).
    pub max_accel: Range,
    /// Comfortable deceleration b, m/s² (original 2).
    pub comfort_decel: Range,
    /// Acceleration exponent δ (Treiber: 4).
    pub delta: Range,
    /// The IDM output is clipped to [accel_min, accel_max] (original d_max 9, a_max 3).
    pub accel_min: f64,
    pub accel_max: f64,
}

impl Default for IdmRanges {
    fn default() -> Self {
        // Proposal ranges bracketing Flow, Treiber, highway-env and AutomotiveDrivingModels.
        Self {
            v0: [20.0, 33.0],
            time_headway: [1.0, 2.0],
            min_gap: [2.0, 5.0],
            max_accel: [1.0, 3.0],
            comfort_decel: [1.5, 3.0],
            delta: [4.0, 4.0],
            accel_min: -9.0,
            accel_max: 3.0,
        }
    }
}

/// An explicit initial scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// The ego's initial speed; `ego_speed` when absent.
    #[serde(default)]
    pub ego_speed: Option<f64>,
    /// Exactly `n_objects` cars.
    pub cars: Vec<CarSpec>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CarSpec {
    pub x: f64,
    pub y: f64,
    pub vx: f64,
    pub vy: f64,
    #[serde(default)]
    pub driver: DriverSpec,
}

/// A driver model with its parameters (absent parameters take the original's values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
pub enum DriverSpec {
    #[default]
    Cv,
    Basic {
        #[serde(default = "default_stationarity")]
        stationarity: f64,
    },
    Idm {
        #[serde(default = "default_v0")]
        v0: f64,
        #[serde(default = "default_time_headway")]
        time_headway: f64,
        #[serde(default = "default_min_gap")]
        min_gap: f64,
        #[serde(default = "default_max_accel")]
        max_accel: f64,
        #[serde(default = "default_comfort_decel")]
        comfort_decel: f64,
        #[serde(default = "default_delta")]
        delta: f64,
    },
}

fn default_stationarity() -> f64 {
    4.0
}
fn default_v0() -> f64 {
    29.0
}
fn default_time_headway() -> f64 {
    1.5
}
fn default_min_gap() -> f64 {
    5.0
}
fn default_max_accel() -> f64 {
    3.0
}
fn default_comfort_decel() -> f64 {
    2.0
}
fn default_delta() -> f64 {
    4.0
}

/// Most cars and margins an instance accepts; beyond this a config is refused, not allocated.
pub const MAX_OBJECTS: usize = 1000;
pub const MAX_MARGINS: usize = 16;

impl ActConfig {
    /// The look-ahead of `model_rollout`.
    pub fn horizon(&self) -> f64 {
        self.ttc_horizon
            .unwrap_or_else(|| self.margins.iter().copied().fold(0.0, f64::max))
    }

    /// Semantic checks serde cannot express; the error names the key.
    pub fn validate(&self) -> Result<(), EnvError> {
        if self.n_objects == 0 || self.n_objects > MAX_OBJECTS {
            return Err(invalid(
                "n_objects",
                format!("must be in 1..={MAX_OBJECTS}, got {}", self.n_objects),
            ));
        }
        positive("dt", self.dt)?;
        positive("max_accel", self.max_accel)?;
        finite("ego_speed", self.ego_speed)?;
        finite("goal_y", self.goal_y)?;
        positive("dist_collision", self.dist_collision)?;
        positive("ttc_radius", self.ttc_radius)?;
        if self.margins.len() > MAX_MARGINS {
            return Err(invalid(
                "margins",
                format!("at most {MAX_MARGINS} margins, got {}", self.margins.len()),
            ));
        }
        for (i, m) in self.margins.iter().enumerate() {
            positive(&format!("margins[{i}]"), *m)?;
        }
        if let Some(h) = self.ttc_horizon {
            positive("ttc_horizon", h)?;
            if h < self.margins.iter().copied().fold(0.0, f64::max) {
                return Err(invalid(
                    "ttc_horizon",
                    "must be at least the largest margin",
                ));
            }
        }
        if self.ttc_mode == TtcMode::ModelRollout && self.horizon() / self.dt > 100_000.0 {
            return Err(invalid(
                "ttc_horizon",
                "more than 100000 rollout steps; raise dt or lower it",
            ));
        }
        if self.max_steps == Some(0) {
            return Err(invalid(
                "max_steps",
                "must be at least 1, or null for no limit",
            ));
        }
        if self.observe_nearest == Some(0) {
            return Err(invalid(
                "observe_nearest",
                "must be at least 1, or null to observe every car",
            ));
        }
        let mix = &self.driver_mix;
        for (key, w) in [
            ("driver_mix.cv", mix.cv),
            ("driver_mix.basic", mix.basic),
            ("driver_mix.idm", mix.idm),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return Err(invalid(
                    key,
                    format!("weights must be finite and ≥ 0, got {w}"),
                ));
            }
        }
        if mix.cv + mix.basic + mix.idm <= 0.0 {
            return Err(invalid(
                "driver_mix",
                "at least one weight must be positive (cv, basic, idm)",
            ));
        }
        range("basic.stationarity", self.basic.stationarity, true)?;
        let idm = &self.idm;
        range("idm.v0", idm.v0, true)?;
        range("idm.time_headway", idm.time_headway, false)?;
        range("idm.min_gap", idm.min_gap, false)?;
        range("idm.max_accel", idm.max_accel, true)?;
        range("idm.comfort_decel", idm.comfort_decel, true)?;
        range("idm.delta", idm.delta, true)?;
        finite("idm.accel_min", idm.accel_min)?;
        finite("idm.accel_max", idm.accel_max)?;
        if idm.accel_min > idm.accel_max {
            return Err(invalid("idm.accel_min", "must not exceed idm.accel_max"));
        }
        if let Some(s) = &self.scenario {
            if s.cars.len() != self.n_objects {
                return Err(invalid(
                    "scenario.cars",
                    format!(
                        "has {} cars but n_objects is {}; make them agree",
                        s.cars.len(),
                        self.n_objects
                    ),
                ));
            }
            if let Some(v) = s.ego_speed {
                finite("scenario.ego_speed", v)?;
            }
            for (i, car) in s.cars.iter().enumerate() {
                for (name, v) in [("x", car.x), ("y", car.y), ("vx", car.vx), ("vy", car.vy)] {
                    finite(&format!("scenario.cars[{i}].{name}"), v)?;
                }
                let key = |p: &str| format!("scenario.cars[{i}].driver.{p}");
                match car.driver {
                    DriverSpec::Cv => {}
                    DriverSpec::Basic { stationarity } => {
                        positive(&key("stationarity"), stationarity)?
                    }
                    DriverSpec::Idm {
                        v0,
                        time_headway,
                        min_gap,
                        max_accel,
                        comfort_decel,
                        delta,
                    } => {
                        positive(&key("v0"), v0)?;
                        non_negative(&key("time_headway"), time_headway)?;
                        non_negative(&key("min_gap"), min_gap)?;
                        positive(&key("max_accel"), max_accel)?;
                        positive(&key("comfort_decel"), comfort_decel)?;
                        positive(&key("delta"), delta)?;
                    }
                }
            }
        }
        Ok(())
    }
}

fn finite(key: &str, v: f64) -> Result<(), EnvError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(key, format!("must be finite, got {v}")))
    }
}

fn positive(key: &str, v: f64) -> Result<(), EnvError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, format!("must be a positive number, got {v}")))
    }
}

fn non_negative(key: &str, v: f64) -> Result<(), EnvError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(key, format!("must be a number ≥ 0, got {v}")))
    }
}

fn range(key: &str, [lo, hi]: Range, strictly_positive: bool) -> Result<(), EnvError> {
    if strictly_positive {
        positive(key, lo)?;
    } else {
        non_negative(key, lo)?;
    }
    finite(key, hi)?;
    if lo > hi {
        return Err(invalid(
            key,
            format!("[low, high] with low ≤ high, got [{lo}, {hi}]"),
        ));
    }
    Ok(())
}
