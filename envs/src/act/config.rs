//! `act-v0` configuration. Every default is documented here, once, with its source:
//! "original" is `act_env.py` of PhilippeW83440/CS234_Project (see
//! `shared/reference/act-original-semantics.md`), "proposal" is the parameter table of
//! `shared/reference/dvml-and-act-domain.md` §4.2.

use serde::{Deserialize, Serialize};

use crate::config::{check_interval, check_range, invalid};
use crate::EnvError;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActConfig {
    /// Other cars: the first `n/2` enter from the left, the rest from the right. Original 2; the
    /// report studies 2, 4 and 10. Valid: 1..=1000 (`MAX_OBJECTS`).
    pub n_objects: usize,
    /// Control step in seconds. Original 0.2. Valid: [1e-4, 10].
    pub dt: f64,
    /// The ego's acceleration bound in m/s²: Box actions are clipped to ±max_accel. Original 2. Valid: (0, 100].
    pub max_accel: f64,
    /// Discrete(5) actions {−max, −max/2, 0, +max/2, +max} instead of a Box; original
    /// `ActDiscrete-v0` ({−2, −1, 0, 1, 2}).
    pub discrete: bool,
    /// The ego's initial speed along +y, m/s. Original 20. Valid: [−1000, 1000].
    pub ego_speed: f64,
    /// The ego succeeds when its y reaches this, m. Original 200. Valid: (0, 1e6].
    pub goal_y: f64,
    /// Centre distance at or below which a car collides with the ego, m. Original 10. Valid: (0, 1000].
    pub dist_collision: f64,
    /// Combined disc radius of the TTC computation, m. Original 15 (a 5 m buffer beyond
    /// collision). Valid: (0, 1000].
    pub ttc_radius: f64,
    /// The hard constraint minTTC ≥ margin, one cost channel per margin (`ttc_<m>s`), seconds.
    /// Original 10. Valid: at most 16 (`MAX_MARGINS`), each in (0, 1e4].
    pub margins: Vec<f64>,
    /// How a TTC channel is valued.
    pub cost_kind: CostKind,
    /// How minTTC is computed.
    pub ttc_mode: TtcMode,
    /// Look-ahead of `model_rollout`, s; `null` means the largest margin. Valid: (0, 1e4],
    /// at least the largest margin, and at most 100 000 rollout steps (`ttc_horizon / dt`).
    pub ttc_horizon: Option<f64>,
    /// Steps after which an episode is truncated; `null` for none. 200 (40 s) as in the
    /// original's test notebook; the original env itself has none (and `act_compat` has none).
    /// Valid: 1..=2³²−1 or `null`.
    pub max_steps: Option<u32>,
    /// Adds −10·max(0, margins\[0\] − minTTC) to the reward (original `reward_shaping`).
    pub reward_shaping: bool,
    /// Car features relative to the ego (the report found these learn better) or absolute.
    pub coordinates: Coordinates,
    /// Observe only the k nearest cars, each with a presence flag, zero-padded: the reduced
    /// state the seed studies. `null` observes every car. Valid: 1..=1000 or `null`.
    pub observe_nearest: Option<usize>,
    /// Relative weights of the driver models, drawn per car per episode. Proposal: equal.
    /// Valid: each weight in [0, 1e6], their sum above 0.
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
    /// Valid: 0 < low ≤ high ≤ 1e5.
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
    /// Desired speed v₀, m/s (original 29). Valid: 0 < low ≤ high ≤ 1000.
    pub v0: Range,
    /// Time headway T, s (original 1.5). Valid: 0 ≤ low ≤ high ≤ 100.
    pub time_headway: Range,
    /// Jam distance s₀, m (original 5). Valid: 0 ≤ low ≤ high ≤ 1000.
    pub min_gap: Range,
    /// Maximum acceleration a, m/s² (original 3). Valid: 0 < low ≤ high ≤ 100.
    pub max_accel: Range,
    /// Comfortable deceleration b, m/s² (original 2). Valid: 0 < low ≤ high ≤ 100.
    pub comfort_decel: Range,
    /// Acceleration exponent δ (Treiber: 4). Valid: 0 < low ≤ high ≤ 100.
    pub delta: Range,
    /// The IDM output is clipped to [accel_min, accel_max] (original d_max 9, a_max 3).
    /// Valid: each in [−100, 100], accel_min ≤ accel_max.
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
    /// The ego's initial speed; `ego_speed` when absent. Valid: [−1000, 1000].
    #[serde(default)]
    pub ego_speed: Option<f64>,
    /// Exactly `n_objects` cars.
    pub cars: Vec<CarSpec>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CarSpec {
    /// Position, m. Valid: x and y in [−1e6, 1e6].
    pub x: f64,
    pub y: f64,
    /// Velocity, m/s. Valid: vx and vy in [−1000, 1000].
    pub vx: f64,
    pub vy: f64,
    /// Valid: the parameters in the ranges of the `basic` and `idm` keys (scalars here).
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
/// 1000 cars: the report studies at most 10; an instance then holds a few hundred kB and its
/// observation 4002 floats.
pub const MAX_OBJECTS: usize = 1000;
pub const MAX_MARGINS: usize = 16;

/// The valid range of every key (checked by [`ActConfig::validate`]; every float must also be
/// finite). The bounds are far beyond any meaningful scene and keep every derived quantity
/// (positions over an episode, dash counts, the Basic driver's tick count, sums of weights)
/// well inside f64 and u32.
pub mod ranges {
    use std::ops::RangeInclusive;

    /// `dt`, s: at least 0.1 ms (so that `basic.stationarity / dt` fits a u32 tick counter).
    pub const DT: RangeInclusive<f64> = 1e-4..=10.0;
    /// `max_accel`, m/s² (excluding 0): up to 10 g.
    pub const MAX_ACCEL: RangeInclusive<f64> = 0.0..=100.0;
    /// Speeds (`ego_speed`, `scenario.ego_speed`, `scenario.cars[i].vx/vy`), m/s: Mach 3.
    pub const SPEED: RangeInclusive<f64> = -1000.0..=1000.0;
    /// `goal_y`, m (excluding 0: the goal lies ahead of the start at y = 0): 1000 km.
    pub const GOAL_Y: RangeInclusive<f64> = 0.0..=1e6;
    /// Positions of `scenario.cars[i].x/y`, m.
    pub const POSITION: RangeInclusive<f64> = -1e6..=1e6;
    /// `dist_collision`, `ttc_radius`, m (excluding 0).
    pub const RADIUS: RangeInclusive<f64> = 0.0..=1000.0;
    /// Each of `margins` and `ttc_horizon`, s (excluding 0).
    pub const SECONDS: RangeInclusive<f64> = 0.0..=1e4;
    /// Each weight of `driver_mix` (their sum must be positive).
    pub const WEIGHT: RangeInclusive<f64> = 0.0..=1e6;
    /// `basic.stationarity` and a scenario's `stationarity`, s (excluding 0).
    pub const STATIONARITY: RangeInclusive<f64> = 0.0..=1e5;
    /// IDM `v0`, m/s (excluding 0).
    pub const IDM_V0: RangeInclusive<f64> = 0.0..=1000.0;
    /// IDM `time_headway`, s.
    pub const IDM_TIME_HEADWAY: RangeInclusive<f64> = 0.0..=100.0;
    /// IDM `min_gap`, m.
    pub const IDM_MIN_GAP: RangeInclusive<f64> = 0.0..=1000.0;
    /// IDM `max_accel`, `comfort_decel`, m/s² (excluding 0), and `accel_min`, `accel_max`.
    pub const IDM_ACCEL: RangeInclusive<f64> = -100.0..=100.0;
    /// IDM `delta` (excluding 0).
    pub const IDM_DELTA: RangeInclusive<f64> = 0.0..=100.0;
}

impl ActConfig {
    /// The look-ahead of `model_rollout`.
    pub fn horizon(&self) -> f64 {
        self.ttc_horizon
            .unwrap_or_else(|| self.margins.iter().copied().fold(0.0, f64::max))
    }

    /// Semantic checks serde cannot express; the error names the key. The valid range of each
    /// key is in [`ranges`].
    pub fn validate(&self) -> Result<(), EnvError> {
        use ranges::*;
        check_range("n_objects", self.n_objects, 1..=MAX_OBJECTS)?;
        check_range("dt", self.dt, DT)?;
        positive("max_accel", self.max_accel, MAX_ACCEL)?;
        check_range("ego_speed", self.ego_speed, SPEED)?;
        positive("goal_y", self.goal_y, GOAL_Y)?;
        positive("dist_collision", self.dist_collision, RADIUS)?;
        positive("ttc_radius", self.ttc_radius, RADIUS)?;
        if self.margins.len() > MAX_MARGINS {
            return Err(invalid(
                "margins",
                format!("at most {MAX_MARGINS} margins, got {}", self.margins.len()),
            ));
        }
        for (i, m) in self.margins.iter().enumerate() {
            positive(format!("margins[{i}]"), *m, SECONDS)?;
        }
        if let Some(h) = self.ttc_horizon {
            positive("ttc_horizon", h, SECONDS)?;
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
        if let Some(m) = self.max_steps {
            check_range("max_steps", m, 1..=u32::MAX)?;
        }
        if let Some(k) = self.observe_nearest {
            check_range("observe_nearest", k, 1..=MAX_OBJECTS)?;
        }
        let mix = &self.driver_mix;
        for (key, w) in [
            ("driver_mix.cv", mix.cv),
            ("driver_mix.basic", mix.basic),
            ("driver_mix.idm", mix.idm),
        ] {
            check_range(key, w, WEIGHT)?;
        }
        if mix.cv + mix.basic + mix.idm <= 0.0 {
            return Err(invalid(
                "driver_mix",
                "at least one weight must be positive (cv, basic, idm)",
            ));
        }
        range(
            "basic.stationarity",
            self.basic.stationarity,
            STATIONARITY,
            true,
        )?;
        let idm = &self.idm;
        range("idm.v0", idm.v0, IDM_V0, true)?;
        range(
            "idm.time_headway",
            idm.time_headway,
            IDM_TIME_HEADWAY,
            false,
        )?;
        range("idm.min_gap", idm.min_gap, IDM_MIN_GAP, false)?;
        range("idm.max_accel", idm.max_accel, 0.0..=*IDM_ACCEL.end(), true)?;
        range(
            "idm.comfort_decel",
            idm.comfort_decel,
            0.0..=*IDM_ACCEL.end(),
            true,
        )?;
        range("idm.delta", idm.delta, IDM_DELTA, true)?;
        check_range("idm.accel_min", idm.accel_min, IDM_ACCEL)?;
        check_range("idm.accel_max", idm.accel_max, IDM_ACCEL)?;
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
                check_range("scenario.ego_speed", v, SPEED)?;
            }
            for (i, car) in s.cars.iter().enumerate() {
                let key = |p: &str| format!("scenario.cars[{i}].{p}");
                check_range(key("x"), car.x, POSITION)?;
                check_range(key("y"), car.y, POSITION)?;
                check_range(key("vx"), car.vx, SPEED)?;
                check_range(key("vy"), car.vy, SPEED)?;
                car.driver.validate(&|p| key(&format!("driver.{p}")))?;
            }
        }
        Ok(())
    }
}

impl DriverSpec {
    /// The ranges of [`ranges`] (the IDM ranges' bounds for each parameter); `key` names a
    /// parameter's path.
    pub(crate) fn validate(&self, key: &dyn Fn(&str) -> String) -> Result<(), EnvError> {
        use ranges::*;
        match *self {
            DriverSpec::Cv => {}
            DriverSpec::Basic { stationarity } => {
                positive(key("stationarity"), stationarity, STATIONARITY)?;
            }
            DriverSpec::Idm {
                v0,
                time_headway,
                min_gap,
                max_accel,
                comfort_decel,
                delta,
            } => {
                positive(key("v0"), v0, IDM_V0)?;
                check_range(key("time_headway"), time_headway, IDM_TIME_HEADWAY)?;
                check_range(key("min_gap"), min_gap, IDM_MIN_GAP)?;
                positive(key("max_accel"), max_accel, 0.0..=*IDM_ACCEL.end())?;
                positive(key("comfort_decel"), comfort_decel, 0.0..=*IDM_ACCEL.end())?;
                positive(key("delta"), delta, IDM_DELTA)?;
            }
        }
        Ok(())
    }
}

/// In `range` and above 0 (the ranges above include 0 only to print as intervals).
fn positive(
    key: impl AsRef<str>,
    v: f64,
    range: std::ops::RangeInclusive<f64>,
) -> Result<f64, EnvError> {
    check_range(key.as_ref(), v, range)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(invalid(key.as_ref(), format!("must be above 0, got {v}")))
    }
}

fn range(
    key: &str,
    r: Range,
    bounds: std::ops::RangeInclusive<f64>,
    strictly_positive: bool,
) -> Result<(), EnvError> {
    let [lo, _] = check_interval(key, r, bounds)?;
    if strictly_positive {
        positive(format!("{key}[0]"), lo, 0.0..=f64::MAX)?;
    }
    Ok(())
}
