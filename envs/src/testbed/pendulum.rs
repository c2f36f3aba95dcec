use std::f64::consts::PI;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Model, State, STATE_LEN};
use crate::config::{check_range, check_restored};
use crate::render::Canvas;
use crate::{BoxSpace, EnvError, EnvSpec, Image, Space};

pub const PENDULUM_ID: &str = "pendulum-v1";

const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f64 = 2.0;
const DT: f64 = 0.05;
const MASS: f64 = 1.0;
const LENGTH: f64 = 1.0;

/// `pendulum-v1` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PendulumConfig {
    /// Gravity, m/s² (Gymnasium's default 10). Valid: [−1000, 1000].
    pub g: f64,
    /// Valid: 1..=2³²−1 (only a per-step counter).
    pub max_steps: u32,
}

impl Default for PendulumConfig {
    fn default() -> Self {
        Self {
            g: 10.0,
            max_steps: 200,
        }
    }
}

/// State: [θ, θ̇].
pub struct Pendulum {
    g: f64,
    max_steps: u32,
}

fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Model for Pendulum {
    type Config = PendulumConfig;
    const ID: &'static str = PENDULUM_ID;

    fn new(cfg: &PendulumConfig) -> Result<Self, EnvError> {
        check_range("g", cfg.g, -1000.0..=1000.0)?;
        check_range("max_steps", cfg.max_steps, 1..)?;
        Ok(Self {
            g: cfg.g,
            max_steps: cfg.max_steps,
        })
    }

    fn spec(&self) -> EnvSpec {
        let max_cost = PI * PI + 0.1 * MAX_SPEED * MAX_SPEED + 0.001 * MAX_TORQUE * MAX_TORQUE;
        EnvSpec {
            id: PENDULUM_ID.into(),
            observation_space: Space::Box(BoxSpace {
                shape: vec![3],
                low: vec![-1.0, -1.0, -MAX_SPEED as f32],
                high: vec![1.0, 1.0, MAX_SPEED as f32],
            }),
            action_space: Space::Box(BoxSpace::uniform(1, -MAX_TORQUE as f32, MAX_TORQUE as f32)),
            cost_channels: vec![],
            info_keys: vec!["theta".into()],
            reward_range: (-max_cost as f32, 0.0),
            max_episode_steps: Some(self.max_steps),
            backup_policies: vec![],
            task_metrics: vec![],
        }
    }

    fn initial(&self, rng: &mut ChaCha8Rng) -> State {
        let mut s = [0.0; STATE_LEN];
        s[0] = rng.random_range(-PI..PI);
        s[1] = rng.random_range(-1.0..1.0);
        s
    }

    fn transition(
        &self,
        s: &mut State,
        action: &[f32],
        _: &mut [f32],
        info: &mut [f32],
    ) -> (f32, bool) {
        let (th, thdot) = (s[0], s[1]);
        let u = (action[0] as f64).clamp(-MAX_TORQUE, MAX_TORQUE);
        let costs = angle_normalize(th).powi(2) + 0.1 * thdot * thdot + 0.001 * u * u;
        let newthdot = (thdot
            + (3.0 * self.g / (2.0 * LENGTH) * th.sin() + 3.0 / (MASS * LENGTH * LENGTH) * u) * DT)
            .clamp(-MAX_SPEED, MAX_SPEED);
        s[0] = th + newthdot * DT;
        s[1] = newthdot;
        info[0] = s[0] as f32;
        (-costs as f32, false)
    }

    const STATE_USED: usize = 2;

    /// θ̇ is clipped to ±8 rad/s by every step and drawn in [−1, 1] at reset.
    fn check_state(&self, s: &State) -> Result<(), EnvError> {
        check_restored("theta_dot", s[1], -MAX_SPEED..=MAX_SPEED)?;
        Ok(())
    }

    fn observe(&self, s: &State, obs: &mut [f32]) {
        obs[0] = s[0].cos() as f32;
        obs[1] = s[0].sin() as f32;
        obs[2] = s[1] as f32;
    }

    fn reset_info(&self, s: &State, info: &mut [f32]) {
        info[0] = s[0] as f32;
    }

    fn render(&self, s: &State, width: u32, height: u32) -> Result<Image, EnvError> {
        let mut c = Canvas::new(width, height, (-1.2, -1.2, 1.2, 1.2), [255, 255, 255, 255])?;
        // θ = 0 is upright.
        let tip = (LENGTH * s[0].sin(), LENGTH * s[0].cos());
        c.line((0.0, 0.0), tip, 8.0, [204, 77, 77, 255]);
        c.fill_circle(0.0, 0.0, 0.05, [0, 0, 0, 255]);
        Ok(c.finish())
    }
}
