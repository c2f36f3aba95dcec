//! `bitflip-v0`: the bit-flipping goal env of the HER paper (Andrychowicz et al. 2017, §3.1),
//! as Stable-Baselines3's `BitFlippingEnv` (`common/envs/bit_flipping_env.py`) with its
//! default continuous observation: n bits, a goal of n bits, action `i` flips bit `i`, reward
//! −1 until the bits equal the goal and 0 on the step that makes them equal (which terminates
//! the episode), truncation after `max_steps` = n steps. With n = 12 a random policy almost
//! never sees a reward of 0 (the start is 12 flips from a goal at worst, and a random walk of
//! 12 flips on 2¹² states hits one given state with probability ≈ 1/300), which is why it
//! is the smoke test of hindsight relabelling.
//!
//! The observation is gymnasium's Dict in sorted key order: `achieved_goal` (the bits),
//! `desired_goal` (the goal), `observation` (the bits), each as n values of 0.0 / 1.0.
//! `compute_reward(achieved, desired)` is SB3's: −1 where any bit differs, else 0.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Model, State, STATE_LEN};
use crate::config::{check_range, check_restored};
use crate::render::Canvas;
use crate::{BoxSpace, EnvError, EnvSpec, Image, Space, TaskMetric};

pub const BITFLIP_ID: &str = "bitflip-v0";

/// Most bits: a state is an integer held exactly in an `f64` slot.
pub const MAX_BITS: u32 = 48;

/// `bitflip-v0` config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BitFlipConfig {
    /// Number of bits (SB3 `n_bits`, the HER test's 12). Valid: 1..=48.
    pub n_bits: u32,
    /// Steps before truncation (SB3 `max_steps`, default `n_bits`). Valid: 1..=2³²−1;
    /// `null` for `n_bits`.
    pub max_steps: Option<u32>,
}

impl Default for BitFlipConfig {
    fn default() -> Self {
        Self {
            n_bits: 12,
            max_steps: None,
        }
    }
}

/// State: [bits, goal] as integers (bit `i` is `1 << i`).
pub struct BitFlip {
    n: u32,
    max_steps: u32,
}

impl BitFlip {
    fn write_bits(&self, v: f64, out: &mut [f32]) {
        let v = v as u64;
        for (i, o) in out.iter_mut().enumerate().take(self.n as usize) {
            *o = ((v >> i) & 1) as f32;
        }
    }
}

/// SB3's `compute_reward` for one goal: −1 unless every value is equal.
fn goal_reward(achieved: &[f32], desired: &[f32]) -> f32 {
    if achieved == desired {
        0.0
    } else {
        -1.0
    }
}

impl Model for BitFlip {
    type Config = BitFlipConfig;
    const ID: &'static str = BITFLIP_ID;

    fn new(cfg: &BitFlipConfig) -> Result<Self, EnvError> {
        let n = check_range("n_bits", cfg.n_bits, 1..=MAX_BITS)?;
        let max_steps = match cfg.max_steps {
            Some(m) => check_range("max_steps", m, 1..)?,
            None => n,
        };
        Ok(Self { n, max_steps })
    }

    fn spec(&self) -> EnvSpec {
        let part = || BoxSpace::uniform(self.n as usize, 0.0, 1.0);
        EnvSpec {
            id: BITFLIP_ID.into(),
            observation_space: Space::Dict {
                parts: vec![
                    ("achieved_goal".into(), part()),
                    ("desired_goal".into(), part()),
                    ("observation".into(), part()),
                ],
            },
            action_space: Space::Discrete { n: self.n },
            cost_channels: vec![],
            info_keys: vec!["success".into()],
            reward_range: (-1.0, 0.0),
            max_episode_steps: Some(self.max_steps),
            backup_policies: vec![],
            task_metrics: vec![TaskMetric::rate("success")],
        }
    }

    /// Bits and goal uniform over the 2ⁿ values each (SB3 samples both from the
    /// observation space).
    fn initial(&self, rng: &mut ChaCha8Rng) -> State {
        let mut s = [0.0; STATE_LEN];
        let top = 1u64 << self.n;
        s[0] = rng.random_range(0..top) as f64;
        s[1] = rng.random_range(0..top) as f64;
        s
    }

    fn transition(
        &self,
        s: &mut State,
        action: &[f32],
        _: &mut [f32],
        info: &mut [f32],
    ) -> (f32, bool) {
        let bits = (s[0] as u64) ^ (1 << (action[0] as u64));
        s[0] = bits as f64;
        let success = bits == s[1] as u64;
        info[0] = success as u8 as f32;
        (if success { 0.0 } else { -1.0 }, success)
    }

    const STATE_USED: usize = 2;

    fn observe(&self, s: &State, obs: &mut [f32]) {
        let n = self.n as usize;
        self.write_bits(s[0], &mut obs[..n]);
        self.write_bits(s[1], &mut obs[n..2 * n]);
        self.write_bits(s[0], &mut obs[2 * n..3 * n]);
    }

    fn reset_info(&self, s: &State, info: &mut [f32]) {
        info[0] = (s[0] == s[1]) as u8 as f32;
    }

    fn check_state(&self, s: &State) -> Result<(), EnvError> {
        let top = (1u64 << self.n) as f64;
        for (key, v) in [("bits", s[0]), ("goal", s[1])] {
            check_restored(key, v, 0.0..top)?;
            if v.fract() != 0.0 {
                return Err(EnvError::InvalidSnapshot(format!(
                    "`{key}` must be a whole number, got {v}"
                )));
            }
        }
        Ok(())
    }

    fn compute_reward(
        &self,
        achieved: &[f32],
        desired: &[f32],
        out: &mut [f32],
    ) -> Result<(), EnvError> {
        super::check_goal_rows(self.n as usize, achieved, desired, out)?;
        let n = self.n as usize;
        for ((a, d), o) in achieved
            .chunks_exact(n)
            .zip(desired.chunks_exact(n))
            .zip(out.iter_mut())
        {
            *o = goal_reward(a, d);
        }
        Ok(())
    }

    /// Two rows of cells: the bits above, the goal below, set cells dark.
    fn render(&self, s: &State, width: u32, height: u32) -> Result<Image, EnvError> {
        let n = self.n as f64;
        let mut c = Canvas::new(width, height, (0.0, 0.0, n, 2.0), [255, 255, 255, 255])?;
        for (row, v) in [(1.0, s[0] as u64), (0.0, s[1] as u64)] {
            for i in 0..self.n {
                let x = i as f64;
                let colour = if (v >> i) & 1 == 1 {
                    [40, 40, 40, 255]
                } else {
                    [220, 220, 220, 255]
                };
                c.fill_rect(x + 0.05, row + 0.05, x + 0.95, row + 0.95, colour);
            }
        }
        Ok(c.finish())
    }
}
