use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Model, State, STATE_LEN};
use std::ops::Bound;

use crate::config::{check_range, check_restored};
use crate::render::Canvas;
use crate::{BoxSpace, EnvError, EnvSpec, Image, Space};

pub const BANDIT_ID: &str = "bandit-v0";

/// `bandit-v0` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BanditConfig {
    /// Actions are clipped to [−action_limit, action_limit] before r = a and c = a².
    /// Valid: (0, 1e6].
    pub action_limit: f32,
}

impl Default for BanditConfig {
    fn default() -> Self {
        Self { action_limit: 2.0 }
    }
}

/// State: [last clipped action].
pub struct Bandit {
    limit: f32,
}

impl Model for Bandit {
    type Config = BanditConfig;
    const ID: &'static str = BANDIT_ID;

    fn new(cfg: &BanditConfig) -> Result<Self, EnvError> {
        check_range(
            "action_limit",
            cfg.action_limit,
            (Bound::Excluded(0.0), Bound::Included(1e6)),
        )?;
        Ok(Self {
            limit: cfg.action_limit,
        })
    }

    fn spec(&self) -> EnvSpec {
        EnvSpec {
            id: BANDIT_ID.into(),
            observation_space: Space::Box(BoxSpace::uniform(1, 1.0, 1.0)),
            action_space: Space::Box(BoxSpace::uniform(1, -self.limit, self.limit)),
            cost_channels: vec!["square".into()],
            info_keys: vec!["action".into()],
            reward_range: (-self.limit, self.limit),
            max_episode_steps: Some(1),
            backup_policies: vec![],
            task_metrics: vec![],
        }
    }

    fn initial(&self, _rng: &mut ChaCha8Rng) -> State {
        [0.0; STATE_LEN]
    }

    fn transition(
        &self,
        s: &mut State,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> (f32, bool) {
        let a = action[0].clamp(-self.limit, self.limit);
        s[0] = a as f64;
        costs[0] = a * a;
        info[0] = a;
        (a, true)
    }

    const STATE_USED: usize = 1;

    fn check_state(&self, s: &State) -> Result<(), EnvError> {
        let l = self.limit as f64;
        check_restored("last action", s[0], -l..=l)?;
        Ok(())
    }

    fn observe(&self, _s: &State, obs: &mut [f32]) {
        obs[0] = 1.0;
    }

    fn reset_info(&self, _s: &State, info: &mut [f32]) {
        info[0] = 0.0;
    }

    fn render(&self, s: &State, width: u32, height: u32) -> Result<Image, EnvError> {
        let l = self.limit as f64;
        let mut c = Canvas::new(width, height, (-l, -0.5, l, 0.5), [30, 30, 30, 255])?;
        c.fill_rect(-0.5, -0.5, 0.5, 0.5, [40, 90, 40, 255]);
        c.line((0.0, -0.5), (0.0, 0.5), 1.0, [200, 200, 200, 255]);
        c.fill_circle(s[0], 0.0, 0.05 * l, [255, 215, 0, 255]);
        Ok(c.finish())
    }
}
