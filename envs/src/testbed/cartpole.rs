use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Model, State, STATE_LEN};
use crate::config::check_range;
use crate::render::Canvas;
use crate::{BoxSpace, EnvError, EnvSpec, Image, Space};

pub const CARTPOLE_ID: &str = "cartpole-v1";

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASS_CART + MASS_POLE;
/// Half the pole's length.
const LENGTH: f64 = 0.5;
const POLE_MASS_LENGTH: f64 = MASS_POLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
const TAU: f64 = 0.02;
const THETA_THRESHOLD: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_THRESHOLD: f64 = 2.4;

/// `cartpole-v1` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CartPoleConfig {
    /// Valid: 1..=2³²−1 (only a per-step counter).
    pub max_steps: u32,
}

impl Default for CartPoleConfig {
    fn default() -> Self {
        Self { max_steps: 500 }
    }
}

/// State: [x, ẋ, θ, θ̇].
pub struct CartPole {
    max_steps: u32,
}

impl Model for CartPole {
    type Config = CartPoleConfig;
    const ID: &'static str = CARTPOLE_ID;

    fn new(cfg: &CartPoleConfig) -> Result<Self, EnvError> {
        check_range("max_steps", cfg.max_steps, 1..)?;
        Ok(Self {
            max_steps: cfg.max_steps,
        })
    }

    fn spec(&self) -> EnvSpec {
        let high = [
            X_THRESHOLD as f32 * 2.0,
            f32::INFINITY,
            THETA_THRESHOLD as f32 * 2.0,
            f32::INFINITY,
        ];
        EnvSpec {
            id: CARTPOLE_ID.into(),
            observation_space: Space::Box(BoxSpace {
                shape: vec![4],
                low: high.iter().map(|h| -h).collect(),
                high: high.to_vec(),
            }),
            action_space: Space::Discrete { n: 2 },
            cost_channels: vec![],
            info_keys: vec![],
            reward_range: (1.0, 1.0),
            max_episode_steps: Some(self.max_steps),
            backup_policies: vec![],
            task_metrics: vec![],
        }
    }

    fn initial(&self, rng: &mut ChaCha8Rng) -> State {
        let mut s = [0.0; STATE_LEN];
        for v in &mut s[..4] {
            *v = rng.random_range(-0.05..0.05);
        }
        s
    }

    fn transition(
        &self,
        s: &mut State,
        action: &[f32],
        _: &mut [f32],
        _: &mut [f32],
    ) -> (f32, bool) {
        let [x, x_dot, theta, theta_dot, ..] = *s;
        let force = if action[0] == 1.0 {
            FORCE_MAG
        } else {
            -FORCE_MAG
        };
        let (sin, cos) = theta.sin_cos();
        let temp = (force + POLE_MASS_LENGTH * theta_dot * theta_dot * sin) / TOTAL_MASS;
        let theta_acc = (GRAVITY * sin - cos * temp)
            / (LENGTH * (4.0 / 3.0 - MASS_POLE * cos * cos / TOTAL_MASS));
        let x_acc = temp - POLE_MASS_LENGTH * theta_acc * cos / TOTAL_MASS;
        // Euler, as Gymnasium's default `kinematics_integrator`.
        s[0] = x + TAU * x_dot;
        s[1] = x_dot + TAU * x_acc;
        s[2] = theta + TAU * theta_dot;
        s[3] = theta_dot + TAU * theta_acc;
        let terminated = s[0].abs() > X_THRESHOLD || s[2].abs() > THETA_THRESHOLD;
        (1.0, terminated)
    }

    const STATE_USED: usize = 4;

    fn observe(&self, s: &State, obs: &mut [f32]) {
        for (o, v) in obs.iter_mut().zip(s) {
            *o = *v as f32;
        }
    }

    fn reset_info(&self, _: &State, _: &mut [f32]) {}

    fn render(&self, s: &State, width: u32, height: u32) -> Result<Image, EnvError> {
        let mut c = Canvas::new(width, height, (-2.4, -0.5, 2.4, 1.5), [255, 255, 255, 255])?;
        c.line((-2.4, 0.0), (2.4, 0.0), 1.0, [0, 0, 0, 255]);
        let x = s[0];
        c.fill_rect(x - 0.25, -0.08, x + 0.25, 0.08, [0, 0, 0, 255]);
        let tip = (x + 2.0 * LENGTH * s[2].sin(), 2.0 * LENGTH * s[2].cos());
        c.line((x, 0.0), tip, 6.0, [202, 152, 101, 255]);
        c.fill_circle(x, 0.0, 0.03, [129, 132, 203, 255]);
        Ok(c.finish())
    }
}
