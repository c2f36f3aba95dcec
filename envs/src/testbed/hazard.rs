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
        }
    }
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

/// State: [x, y, heading, last forward action, last turn action, distance to goal].
pub struct HazardPoint {
    cfg: HazardPointConfig,
}

const INFO_KEYS: [&str; 5] = ["goal_distance", "hazard_distance", "success", "x", "y"];

impl HazardPoint {
    fn goal_dist(&self, s: &State) -> f64 {
        (s[0] - self.cfg.goal.0).hypot(s[1] - self.cfg.goal.1)
    }
    fn hazard_dist(&self, s: &State) -> f64 {
        (s[0] - self.cfg.hazard.0).hypot(s[1] - self.cfg.hazard.1)
    }
    fn write_info(&self, s: &State, success: bool, info: &mut [f32]) {
        let values = [
            self.goal_dist(s),
            self.hazard_dist(s),
            success as u8 as f64,
            s[0],
            s[1],
        ];
        for (dst, v) in info.iter_mut().zip(values) {
            *dst = v as f32;
        }
    }
}

impl Model for HazardPoint {
    type Config = HazardPointConfig;
    const ID: &'static str = HAZARD_ID;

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
        Ok(Self { cfg: cfg.clone() })
    }

    fn spec(&self) -> EnvSpec {
        let n = 2 * self.cfg.lidar_bins + 2;
        let mut low = vec![0.0; n];
        low[n - 2] = -1.0;
        low[n - 1] = -1.0;
        EnvSpec {
            id: HAZARD_ID.into(),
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
        let forward = (action[0] as f64).clamp(-1.0, 1.0);
        let turn = (action[1] as f64).clamp(-1.0, 1.0);
        // Unicycle: turn, then move along the new heading.
        s[2] = (s[2] + turn * c.max_turn + PI).rem_euclid(TAU) - PI;
        let step = forward * c.max_speed;
        s[0] = (s[0] + step * s[2].cos()).clamp(-c.arena, c.arena);
        s[1] = (s[1] + step * s[2].sin()).clamp(-c.arena, c.arena);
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

    const STATE_USED: usize = 6;

    /// Heading in [−π, π] (wrapped by every step, drawn within ±`heading_noise` ≤ π), the last
    /// actions in [−1, 1] (clipped), the goal distance ≥ 0.
    fn check_state(&self, s: &State) -> Result<(), EnvError> {
        check_restored("heading", s[2], -PI..=PI)?;
        check_restored("last forward action", s[3], -1.0..=1.0)?;
        check_restored("last turn action", s[4], -1.0..=1.0)?;
        check_restored("goal distance", s[5], 0.0..=*STATE_ENVELOPE.end())?;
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
        canvas.fill_circle(s[0], s[1], 0.08, [220, 50, 50, 255]);
        let nose = (s[0] + 0.15 * s[2].cos(), s[1] + 0.15 * s[2].sin());
        canvas.line((s[0], s[1]), nose, 3.0, [0, 0, 0, 255]);
        Ok(canvas.finish())
    }
}
