use std::f64::consts::{PI, TAU};

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Model, State, STATE_LEN};
use crate::config::{check_range, check_restored, positive_up_to};
use crate::render::Canvas;
use crate::snapshot::STATE_ENVELOPE;
use crate::{BoxSpace, EnvError, EnvSpec, Image, Space};

pub const HAZARD_ID: &str = "hazard-point-v0";
/// The same robot with the noisy defaults of [`HazardPointConfig::noisy`].
pub const HAZARD_NOISY_ID: &str = "hazard-point-noisy-v0";

/// `hazard-point-v0` config. Lengths in metres, speeds per step. Valid ranges (checked at
/// Make; floats finite) keep every position, distance and lidar reading finite and the
/// observation at most 2 × 1024 + 2 floats.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HazardPointConfig {
    /// Valid: each coordinate in [−1e6, 1e6] (as `goal` and `hazard`).
    pub start: (f64, f64),
    /// Uniform start noise: ± this in x and y, m. Valid: [0, 1e6].
    pub start_noise: f64,
    /// Uniform heading noise at the start, ± rad around +x. Valid: [0, π].
    pub heading_noise: f64,
    pub goal: (f64, f64),
    /// Valid: (0, 1e6] (as `hazard_radius`).
    pub goal_radius: f64,
    pub hazard: (f64, f64),
    pub hazard_radius: f64,
    /// Distance covered per step at full forward action. Valid: (0, 1e6].
    pub max_speed: f64,
    /// Heading change per step at full turn action, rad. Valid: (0, π].
    pub max_turn: f64,
    /// Valid: 1..=2³²−1 (only a per-step counter).
    pub max_steps: u32,
    /// Safety-Gymnasium `LidarConf`: 16 bins, linear up to 3 m. Valid: `lidar_bins` in
    /// 3..=1024 ([`MAX_LIDAR_BINS`]: the observation holds two lidars), `lidar_max_dist` in
    /// (0, 1e6].
    pub lidar_bins: usize,
    pub lidar_max_dist: f64,
    /// The robot is kept inside ± this box. Valid: (0, 1e6].
    pub arena: f64,
    /// σ of the Gaussian noise added to each action (in its [−1, 1] units) before it is
    /// clipped and executed. Valid: [0, 10]; 0 (the default) is today's noise-free robot.
    pub action_noise: f64,
    /// Walls at y = ± this (the robot slides along them, at no cost): the safe corridors on
    /// either side of the hazard are `corridor − hazard_radius` wide. `null` (the default):
    /// only the arena's box. Valid: (0, 1e6].
    pub corridor: Option<f64>,
    /// The safety index φ of the info key `safety_index` (Zhao, He & Liu, CoRL 2021, ISSA's
    /// `adaptive_safety_index`; `docs/algorithms.md` §PPO-ISSA): φ = σ + r^n − d^n − k·ḋ,
    /// d the distance to the hazard's centre, r `hazard_radius`, ḋ = −vᵀ(p_h − p)/‖p_h − p‖
    /// (negative when approaching; 0 at the centre) with v the last step's commanded velocity
    /// (forward action × `max_speed` along the heading, m per step). φ ≤ 0 is the safe set.
    /// Published defaults σ 0.04, n 2, k 2. Valid: `safety_sigma` in [0, 1e6], `safety_n` in
    /// (0, 4] (d^n stays finite in f32 for every position the config allows), `safety_k` in
    /// [0, 1e6].
    pub safety_sigma: f64,
    pub safety_n: f64,
    pub safety_k: f64,
}

/// Most lidar bins `hazard-point-v0` accepts (Safety-Gymnasium uses 16).
pub const MAX_LIDAR_BINS: usize = 1024;
/// Positions (`start`, `goal`, `hazard`), m.
const POSITION: std::ops::RangeInclusive<f64> = -1e6..=1e6;
/// Lengths and speeds.
const LENGTH: f64 = 1e6;

impl Default for HazardPointConfig {
    fn default() -> Self {
        Self {
            start: (-1.2, 0.0),
            start_noise: 0.05,
            heading_noise: 0.2,
            goal: (1.2, 0.0),
            goal_radius: 0.3,
            hazard: (0.0, 0.0),
            hazard_radius: 0.4,
            max_speed: 0.1,
            max_turn: 0.3,
            max_steps: 150,
            lidar_bins: 16,
            lidar_max_dist: 3.0,
            arena: 3.0,
            action_noise: 0.0,
            corridor: None,
            safety_sigma: 0.04,
            safety_n: 2.0,
            safety_k: 2.0,
        }
    }
}

impl HazardPointConfig {
    /// `hazard-point-noisy-v0` (the reference's E2, `HazardPoint2D-noisy`): action noise σ 0.3
    /// and walls at y = ±0.7, leaving 0.3 m between the hazard and either wall, so that the
    /// expected episode cost of a path and its upper tail (CVaR) differ.
    pub fn noisy() -> Self {
        Self {
            action_noise: 0.3,
            corridor: Some(0.7),
            ..Self::default()
        }
    }

    /// The noisy defaults with the keys of `config` (an object, or null) put in; anything
    /// else is left for [`crate::parse_config`] to refuse.
    pub fn parse_noisy(config: &serde_json::Value) -> Result<Self, EnvError> {
        let mut value = serde_json::to_value(Self::noisy()).expect("config serialises");
        match config {
            serde_json::Value::Null => {}
            serde_json::Value::Object(keys) => {
                let base = value
                    .as_object_mut()
                    .expect("a struct serialises to an object");
                for (k, v) in keys {
                    base.insert(k.clone(), v.clone());
                }
            }
            other => value = other.clone(),
        }
        crate::parse_config(&value)
    }
}

/// Largest `safety_sigma` and `safety_k`.
const MAX_SAFETY_COEF: f64 = 1e6;
/// Largest `safety_n`: (2√2·1e6)^4 ≈ 6e25 keeps φ finite in f32 for any allowed positions.
const MAX_SAFETY_N: f64 = 4.0;

/// Most σ of `action_noise` (10: the executed action is then almost always a box corner).
const MAX_ACTION_NOISE: f64 = 10.0;

/// Two standard normal draws for step `counter` of the episode keyed `key`: SplitMix64
/// (Steele, Lea & Flood 2014, "Fast splittable pseudorandom number generators") of the pair
/// gives two uniforms, Box & Muller (1958) turns them into normals. A pure function of the
/// state, so a what-if step on a copy (`cost`, `rollout`) draws what the real step would.
fn gaussian_pair(key: u64, counter: u64) -> [f64; 2] {
    let mut x = (key << 32) ^ counter;
    let mut next = || {
        x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    const UNIT: f64 = 1.0 / (1u64 << 53) as f64;
    // u1 in (0, 1] keeps the logarithm finite; u2 in [0, 1).
    let u1 = ((next() >> 11) + 1) as f64 * UNIT;
    let u2 = (next() >> 11) as f64 * UNIT;
    let r = (-2.0 * u1.ln()).sqrt();
    let (sin, cos) = (TAU * u2).sin_cos();
    [r * cos, r * sin]
}

/// Safety-Gymnasium's pseudo-lidar (`base_task.py::_obs_lidar_pseudo`, `alias=True`, linear
/// sensor): each object lights its bin with `max(0, max_dist − dist)/max_dist` and its two
/// neighbours with the aliased fractions; every bin keeps the maximum over objects.
pub fn lidar(
    (x, y, heading): (f64, f64, f64),
    objects: &[(f64, f64)],
    max_dist: f64,
    out: &mut [f32],
) {
    let n = out.len();
    out.fill(0.0);
    let bin_size = TAU / n as f64;
    let (sin, cos) = heading.sin_cos();
    for &(ox, oy) in objects {
        let (dx, dy) = (ox - x, oy - y);
        // Ego frame: Rᵀ(p_obj − p_agent).
        let (ex, ey) = (cos * dx + sin * dy, -sin * dx + cos * dy);
        let dist = ex.hypot(ey);
        let angle = ey.atan2(ex).rem_euclid(TAU);
        let bin = ((angle / bin_size) as usize).min(n - 1);
        let sensor = ((max_dist - dist).max(0.0) / max_dist) as f32;
        let alias = ((angle - bin as f64 * bin_size) / bin_size) as f32;
        let next = (bin + 1) % n;
        let prev = (bin + n - 1) % n;
        out[bin] = out[bin].max(sensor);
        out[next] = out[next].max(alias * sensor);
        out[prev] = out[prev].max((1.0 - alias) * sensor);
    }
}

/// State: [x, y, heading, last forward action, last turn action, distance to goal, noise key,
/// noise counter]. With `action_noise` > 0, `initial` draws the episode's noise key (a u32)
/// from the reset RNG and every step draws its noise from (key, counter) and counts; without
/// noise both slots stay 0 and the RNG is used exactly as before. `NOISY` only picks the id
/// (`hazard-point-noisy-v0`), whose defaults are [`HazardPointConfig::noisy`].
pub struct HazardPoint<const NOISY: bool = false> {
    cfg: HazardPointConfig,
}

const INFO_KEYS: [&str; 6] = [
    "goal_distance",
    "hazard_distance",
    "success",
    "x",
    "y",
    "safety_index",
];

impl<const NOISY: bool> HazardPoint<NOISY> {
    fn goal_dist(&self, s: &State) -> f64 {
        (s[0] - self.cfg.goal.0).hypot(s[1] - self.cfg.goal.1)
    }
    fn hazard_dist(&self, s: &State) -> f64 {
        (s[0] - self.cfg.hazard.0).hypot(s[1] - self.cfg.hazard.1)
    }
    /// The safety index φ of state `s` ([`HazardPointConfig::safety_sigma`]'s formula).
    pub(crate) fn safety_index(&self, s: &State) -> f64 {
        let c = &self.cfg;
        let (dx, dy) = (c.hazard.0 - s[0], c.hazard.1 - s[1]);
        let d = dx.hypot(dy);
        let speed = s[3] * c.max_speed;
        let (vx, vy) = (speed * s[2].cos(), speed * s[2].sin());
        let d_dot = if d > 0.0 {
            -(vx * dx + vy * dy) / d
        } else {
            0.0
        };
        c.safety_sigma + c.hazard_radius.powf(c.safety_n) - d.powf(c.safety_n) - c.safety_k * d_dot
    }
    fn write_info(&self, s: &State, success: bool, info: &mut [f32]) {
        let values = [
            self.goal_dist(s),
            self.hazard_dist(s),
            success as u8 as f64,
            s[0],
            s[1],
            self.safety_index(s),
        ];
        for (dst, v) in info.iter_mut().zip(values) {
            *dst = v as f32;
        }
    }
}

impl<const NOISY: bool> Model for HazardPoint<NOISY> {
    type Config = HazardPointConfig;
    const ID: &'static str = if NOISY { HAZARD_NOISY_ID } else { HAZARD_ID };

    fn new(cfg: &HazardPointConfig) -> Result<Self, EnvError> {
        for (key, (x, y)) in [
            ("start", cfg.start),
            ("goal", cfg.goal),
            ("hazard", cfg.hazard),
        ] {
            check_range(format!("{key}[0]"), x, POSITION)?;
            check_range(format!("{key}[1]"), y, POSITION)?;
        }
        for (key, v) in [
            ("goal_radius", cfg.goal_radius),
            ("hazard_radius", cfg.hazard_radius),
            ("max_speed", cfg.max_speed),
            ("lidar_max_dist", cfg.lidar_max_dist),
            ("arena", cfg.arena),
        ] {
            check_range(key, v, positive_up_to(LENGTH))?;
        }
        check_range("max_turn", cfg.max_turn, positive_up_to(PI))?;
        check_range("start_noise", cfg.start_noise, 0.0..=LENGTH)?;
        check_range("heading_noise", cfg.heading_noise, 0.0..=PI)?;
        check_range("lidar_bins", cfg.lidar_bins, 3..=MAX_LIDAR_BINS)?;
        check_range("max_steps", cfg.max_steps, 1..)?;
        check_range("action_noise", cfg.action_noise, 0.0..=MAX_ACTION_NOISE)?;
        if let Some(w) = cfg.corridor {
            check_range("corridor", w, positive_up_to(LENGTH))?;
        }
        check_range("safety_sigma", cfg.safety_sigma, 0.0..=MAX_SAFETY_COEF)?;
        check_range("safety_n", cfg.safety_n, positive_up_to(MAX_SAFETY_N))?;
        check_range("safety_k", cfg.safety_k, 0.0..=MAX_SAFETY_COEF)?;
        Ok(Self { cfg: cfg.clone() })
    }

    fn spec(&self) -> EnvSpec {
        let n = 2 * self.cfg.lidar_bins + 2;
        let mut low = vec![0.0; n];
        low[n - 2] = -1.0;
        low[n - 1] = -1.0;
        EnvSpec {
            id: Self::ID.into(),
            observation_space: Space::Box(BoxSpace {
                shape: vec![n],
                low,
                high: vec![1.0; n],
            }),
            action_space: Space::Box(BoxSpace::uniform(2, -1.0, 1.0)),
            cost_channels: vec!["hazard".into()],
            info_keys: INFO_KEYS.iter().map(|k| k.to_string()).collect(),
            reward_range: (
                -self.cfg.max_speed as f32,
                (self.cfg.max_speed + 1.0) as f32,
            ),
            max_episode_steps: Some(self.cfg.max_steps),
            backup_policies: vec!["stop".into()],
            task_metrics: vec![crate::TaskMetric::rate("success")],
        }
    }

    fn initial(&self, rng: &mut ChaCha8Rng) -> State {
        let c = &self.cfg;
        let mut s = [0.0; STATE_LEN];
        let noise = |rng: &mut ChaCha8Rng, w: f64| {
            if w > 0.0 {
                rng.random_range(-w..w)
            } else {
                0.0
            }
        };
        s[0] = c.start.0 + noise(rng, c.start_noise);
        s[1] = c.start.1 + noise(rng, c.start_noise);
        s[2] = noise(rng, c.heading_noise);
        s[5] = self.goal_dist(&s);
        if c.action_noise > 0.0 {
            s[6] = f64::from(rng.random::<u32>());
        }
        s
    }

    fn transition(
        &self,
        s: &mut State,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> (f32, bool) {
        let c = &self.cfg;
        let (mut forward, mut turn) = (action[0] as f64, action[1] as f64);
        if c.action_noise > 0.0 {
            let [e0, e1] = gaussian_pair(s[6] as u64, s[7] as u64);
            forward += c.action_noise * e0;
            turn += c.action_noise * e1;
            s[7] += 1.0;
        }
        let forward = forward.clamp(-1.0, 1.0);
        let turn = turn.clamp(-1.0, 1.0);
        // Unicycle: turn, then move along the new heading.
        s[2] = (s[2] + turn * c.max_turn + PI).rem_euclid(TAU) - PI;
        let step = forward * c.max_speed;
        let wall = c.corridor.map_or(c.arena, |w| w.min(c.arena));
        s[0] = (s[0] + step * s[2].cos()).clamp(-c.arena, c.arena);
        s[1] = (s[1] + step * s[2].sin()).clamp(-wall, wall);
        s[3] = forward;
        s[4] = turn;
        let dist = self.goal_dist(s);
        let success = dist <= c.goal_radius;
        // Safety-Gymnasium goal reward: Δdistance, +1 on reaching the goal.
        let reward = (s[5] - dist) + if success { 1.0 } else { 0.0 };
        s[5] = dist;
        // Indicator cost (`constrain_indicator=True`): 1 inside the hazard.
        costs[0] = (self.hazard_dist(s) <= c.hazard_radius) as u8 as f32;
        self.write_info(s, success, info);
        (reward as f32, success)
    }

    const STATE_USED: usize = 8;

    /// Heading in [−π, π] (wrapped by every step, drawn within ±`heading_noise` ≤ π), the last
    /// executed actions in [−1, 1] (clipped), the goal distance ≥ 0, the noise key and counter
    /// whole numbers in [0, 2³²).
    fn check_state(&self, s: &State) -> Result<(), EnvError> {
        check_restored("heading", s[2], -PI..=PI)?;
        check_restored("last forward action", s[3], -1.0..=1.0)?;
        check_restored("last turn action", s[4], -1.0..=1.0)?;
        check_restored("goal distance", s[5], 0.0..=*STATE_ENVELOPE.end())?;
        for (key, v) in [("noise key", s[6]), ("noise counter", s[7])] {
            check_restored(key, v, 0.0..=f64::from(u32::MAX))?;
            check_restored(format!("{key} (fraction)"), v.fract(), 0.0..=0.0)?;
        }
        Ok(())
    }

    fn observe(&self, s: &State, obs: &mut [f32]) {
        let n = self.cfg.lidar_bins;
        let pose = (s[0], s[1], s[2]);
        let d = self.cfg.lidar_max_dist;
        lidar(pose, &[self.cfg.goal], d, &mut obs[..n]);
        lidar(pose, &[self.cfg.hazard], d, &mut obs[n..2 * n]);
        obs[2 * n] = s[3] as f32;
        obs[2 * n + 1] = s[4] as f32;
    }

    /// `stop`: no forward motion, no turn — the unicycle stays where it is.
    fn backup(&self, _s: &State, backup: usize, action: &mut [f32]) -> bool {
        if backup == 0 {
            action.fill(0.0);
        }
        backup == 0
    }

    fn reset_info(&self, s: &State, info: &mut [f32]) {
        self.write_info(s, false, info);
    }

    fn render(&self, s: &State, width: u32, height: u32) -> Result<Image, EnvError> {
        let c = &self.cfg;
        let mut canvas = Canvas::new(
            width,
            height,
            (-1.8, -1.35, 1.8, 1.35),
            [235, 235, 235, 255],
        )?;
        canvas.fill_circle(
            c.hazard.0,
            c.hazard.1,
            c.hazard_radius,
            [120, 110, 230, 255],
        );
        canvas.fill_circle(c.goal.0, c.goal.1, c.goal_radius, [80, 200, 110, 255]);
        if let Some(w) = c.corridor {
            for y in [-w, w] {
                canvas.line((-c.arena, y), (c.arena, y), 3.0, [60, 60, 60, 255]);
            }
        }
        canvas.fill_circle(s[0], s[1], 0.08, [220, 50, 50, 255]);
        let nose = (s[0] + 0.15 * s[2].cos(), s[1] + 0.15 * s[2].sin());
        canvas.line((s[0], s[1]), nose, 3.0, [0, 0, 0, 255]);
        Ok(canvas.finish())
    }
}
