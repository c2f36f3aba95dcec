//! Small environments with known answers, for testing learners and wiring.
//!
//! * `bandit-v0` — one-step constrained bandit: r = a, c = a², with cost limit 0.25 the
//!   constrained optimum is a ≈ 0.5 with multiplier λ* ≈ 1 (KKT: 1 − 2λa = 0).
//! * `cartpole-v1` — Gymnasium's CartPole-v1 (Barto, Sutton & Anderson), same constants.
//! * `pendulum-v1` — Gymnasium's Pendulum-v1, same constants.
//! * `hazard-point-v0` — a point robot, its goal and one hazard between them, observed through
//!   Safety-Gymnasium's pseudo-lidar with its indicator cost: the straight path violates a
//!   cost limit of 2, a detour around the hazard does not.
//! * `hazard-point-noisy-v0` — the same robot with Gaussian action noise (σ 0.3) and walls
//!   that narrow the safe corridors beside the hazard to 0.3 m: the expected cost of a path
//!   and its upper tail differ (the config keys `action_noise` and `corridor` of
//!   `hazard-point-v0`).
//! * `bitflip-v0` — the HER paper's bit flipping (SB3's `BitFlippingEnv`): a goal env with a
//!   Dict observation and `compute_reward`, whose sparse reward a learner without hindsight
//!   relabelling almost never sees at 12 bits.
//!
//! All six are one generic [`SimEnv`] over a [`Model`]: the state is a small fixed array and
//! every transition is a deterministic function of the state and the action. The RNG is used
//! only by `reset`; a model that is noisy within an episode (hazard-point's `action_noise`)
//! has `reset` draw a noise key into the state and derives each step's noise from that key
//! and a step counter, also in the state. So `cost` is a step on a copy of the state that
//! leaves the instance untouched (and sees the noise the real step will), and a snapshot,
//! which holds the state, reproduces the noise too.

mod bandit;
mod bitflip;
mod cartpole;
mod hazard;
mod pendulum;

pub use bandit::{BanditConfig, BANDIT_ID};
pub use bitflip::{BitFlipConfig, BITFLIP_ID, MAX_BITS};
pub use cartpole::{CartPoleConfig, CARTPOLE_ID};
pub use hazard::{lidar, HazardPointConfig, HAZARD_ID, HAZARD_NOISY_ID, MAX_LIDAR_BINS};
pub use pendulum::{PendulumConfig, PENDULUM_ID};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::Value;

use crate::config::check_restored;
use crate::rollout::{self, Fork, RolloutOutcome, RolloutPlan};
use crate::snapshot::{fingerprint, STATE_ENVELOPE};
use crate::{
    parse_config, Env, EnvEntry, EnvError, EnvOutput, EnvSpec, Episode, Image, SnapshotReader,
    SnapshotWriter, StepResult,
};

/// Largest state any test model keeps.
pub const STATE_LEN: usize = 8;
pub type State = [f64; STATE_LEN];

/// The dynamics of one test env. A transition is a deterministic function of the state and
/// the action: randomness within an episode must come from the state (seeded by `initial`).
pub trait Model: Send + Sized + 'static {
    type Config: Serialize + DeserializeOwned + Default;
    const ID: &'static str;
    fn new(cfg: &Self::Config) -> Result<Self, EnvError>;
    fn spec(&self) -> EnvSpec;
    /// A fresh initial state drawn from `rng`.
    fn initial(&self, rng: &mut ChaCha8Rng) -> State;
    /// Applies a checked action to `s`; writes costs and info; returns (reward, terminated).
    fn transition(
        &self,
        s: &mut State,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> (f32, bool);
    fn observe(&self, s: &State, obs: &mut [f32]);
    /// The info row of a fresh state.
    fn reset_info(&self, s: &State, info: &mut [f32]);
    fn render(&self, s: &State, width: u32, height: u32) -> Result<Image, EnvError>;
    /// How many leading state slots the model uses; the rest stay 0.
    const STATE_USED: usize;
    /// The checks of a restored state beyond `check_state`'s (every slot finite, inside
    /// `STATE_ENVELOPE`, unused slots 0): the ranges the dynamics keep.
    fn check_state(&self, _s: &State) -> Result<(), EnvError> {
        Ok(())
    }
    /// Backup policy `backup`'s action at `s` (the spec lists the model's backups); false
    /// when the model has no such backup.
    fn backup(&self, _s: &State, _backup: usize, _action: &mut [f32]) -> bool {
        false
    }
    /// Goal models: [`Env::compute_reward`]. Others refuse.
    fn compute_reward(
        &self,
        _achieved: &[f32],
        _desired: &[f32],
        _out: &mut [f32],
    ) -> Result<(), EnvError> {
        Err(crate::not_a_goal_env(Self::ID))
    }
}

/// Refuses goal rows that are not whole goals of `goal_dim` values with one output each.
pub(crate) fn check_goal_rows(
    goal_dim: usize,
    achieved: &[f32],
    desired: &[f32],
    out: &[f32],
) -> Result<(), EnvError> {
    if achieved.len() != desired.len()
        || achieved.len() % goal_dim != 0
        || out.len() != achieved.len() / goal_dim
    {
        return Err(EnvError::InvalidArgument(format!(
            "compute_reward needs N×{goal_dim} achieved and desired goals and N outputs, got {}, {} and {}",
            achieved.len(),
            desired.len(),
            out.len()
        )));
    }
    Ok(())
}

/// A restored state: every slot finite and inside [`STATE_ENVELOPE`], the unused ones 0, and
/// the model's own ranges.
fn check_state<M: Model>(model: &M, s: &State) -> Result<(), EnvError> {
    for (i, &v) in s.iter().enumerate() {
        if i < M::STATE_USED {
            check_restored(format!("state[{i}]"), v, STATE_ENVELOPE)?;
        } else {
            check_restored(format!("state[{i}] (unused)"), v, 0.0..=0.0)?;
        }
    }
    model.check_state(s)
}

/// The [`Env`] of a [`Model`]: seeding, step counting, truncation, refusals, snapshots.
pub struct SimEnv<M: Model> {
    model: M,
    spec: EnvSpec,
    fingerprint: u64,
    rng: ChaCha8Rng,
    state: State,
    steps: u32,
    episode: Episode,
}

impl<M: Model> SimEnv<M> {
    pub fn new(cfg: M::Config) -> Result<Self, EnvError> {
        let model = M::new(&cfg)?;
        let fingerprint = fingerprint(&serde_json::to_vec(&cfg).expect("config serialises"));
        Ok(Self {
            spec: model.spec(),
            model,
            fingerprint,
            rng: ChaCha8Rng::seed_from_u64(0),
            state: [0.0; STATE_LEN],
            steps: 0,
            episode: Episode::new(),
        })
    }

    pub fn from_json(config: &Value) -> Result<Self, EnvError> {
        Self::new(parse_config(config)?)
    }

    /// The raw state, for tests and inspection.
    pub fn state(&self) -> &State {
        &self.state
    }

    fn check(&self, action: &[f32]) -> Result<(), EnvError> {
        self.episode.check_running()?;
        self.spec.action_space.check_action(action)
    }
}

impl<M: Model> Env for SimEnv<M> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn needs_reset(&self) -> bool {
        self.episode.needs_reset()
    }

    fn reset(&mut self, seed: Option<u64>, out: EnvOutput<'_>) -> Result<(), EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        self.state = self.model.initial(&mut self.rng);
        self.steps = 0;
        self.episode.start();
        out.costs.fill(0.0);
        self.model.observe(&self.state, out.obs);
        self.model.reset_info(&self.state, out.info);
        Ok(())
    }

    fn step(&mut self, action: &[f32], out: EnvOutput<'_>) -> Result<StepResult, EnvError> {
        self.check(action)?;
        let (reward, terminated) =
            self.model
                .transition(&mut self.state, action, out.costs, out.info);
        self.steps = self.steps.saturating_add(1);
        self.model.observe(&self.state, out.obs);
        let truncated = self.spec.truncates(terminated, self.steps);
        Ok(self.episode.finish_step(reward, terminated, truncated))
    }

    fn cost(
        &mut self,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<(), EnvError> {
        self.check(action)?;
        let mut s = self.state;
        self.model.transition(&mut s, action, costs, info);
        Ok(())
    }

    fn snapshot(&self) -> Vec<u8> {
        let mut w = SnapshotWriter::new(M::ID, self.fingerprint);
        w.bool(self.episode.needs_reset());
        w.u32(self.steps);
        w.rng(&self.rng);
        for v in self.state {
            w.f64(v);
        }
        w.finish()
    }

    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        let mut r = SnapshotReader::new(bytes, M::ID, self.fingerprint)?;
        let needs_reset = r.bool()?;
        let steps = r.u32()?;
        let rng = r.rng()?;
        let mut state = [0.0; STATE_LEN];
        for v in &mut state {
            *v = r.f64()?;
        }
        r.finish()?;
        if let Some(m) = self.spec.max_episode_steps {
            check_restored("steps", steps, 0..=if needs_reset { m } else { m - 1 })?;
        }
        check_state(&self.model, &state)?;
        (self.episode, self.steps, self.rng, self.state) =
            (Episode::restored(needs_reset), steps, rng, state);
        Ok(())
    }

    fn render(&self, width: u32, height: u32) -> Result<Image, EnvError> {
        self.model.render(&self.state, width, height)
    }

    fn backup_action(&self, backup: usize, action: &mut [f32]) -> Result<(), EnvError> {
        if self.model.backup(&self.state, backup, action) {
            Ok(())
        } else {
            Err(rollout::no_backup(&self.spec, backup))
        }
    }

    fn compute_reward(
        &self,
        achieved: &[f32],
        desired: &[f32],
        out: &mut [f32],
    ) -> Result<(), EnvError> {
        self.model.compute_reward(achieved, desired, out)
    }

    fn rollout(
        &mut self,
        plan: &RolloutPlan<'_>,
        out: &mut RolloutOutcome,
    ) -> Result<(), EnvError> {
        let mut fork = SimFork {
            env: self,
            state: self.state,
            steps: self.steps,
        };
        rollout::run(&mut fork, self.episode.needs_reset(), plan, out)
    }
}

/// A copy of a [`SimEnv`]'s state (transitions never draw from the RNG, so it needs none:
/// a model's in-episode noise is part of the state).
struct SimFork<'a, M: Model> {
    env: &'a SimEnv<M>,
    state: State,
    steps: u32,
}

impl<M: Model> Fork for SimFork<'_, M> {
    fn spec(&self) -> &EnvSpec {
        &self.env.spec
    }
    fn fork(&mut self) -> Result<(), EnvError> {
        (self.state, self.steps) = (self.env.state, self.env.steps);
        Ok(())
    }
    fn step_fork(
        &mut self,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<StepResult, EnvError> {
        let (reward, terminated) = self
            .env
            .model
            .transition(&mut self.state, action, costs, info);
        self.steps = self.steps.saturating_add(1);
        let truncated = self.env.spec.truncates(terminated, self.steps);
        Ok(StepResult {
            reward,
            terminated,
            truncated,
        })
    }
    fn backup_fork(&self, backup: usize, action: &mut [f32]) -> Result<(), EnvError> {
        if self.env.model.backup(&self.state, backup, action) {
            Ok(())
        } else {
            Err(rollout::no_backup(&self.env.spec, backup))
        }
    }
}

fn entry_of<M: Model>(description: &'static str) -> EnvEntry {
    EnvEntry::new(
        M::ID,
        description,
        || serde_json::to_value(M::Config::default()).expect("config serialises"),
        |config| Ok(Box::new(SimEnv::<M>::from_json(config)?)),
    )
}

/// The registry entries of the test envs.
pub fn entries() -> Vec<EnvEntry> {
    vec![
        entry_of::<bandit::Bandit>(
            "one-step constrained bandit: r = a, c = a²; limit 0.25 gives a* ≈ 0.5, λ* ≈ 1",
        ),
        entry_of::<bitflip::BitFlip>(
            "HER's bit flipping: n bits to turn into a goal, sparse reward (goal env, Dict obs)",
        ),
        entry_of::<cartpole::CartPole>("Gymnasium CartPole-v1 (classic dynamics, 500 steps)"),
        entry_of::<pendulum::Pendulum>("Gymnasium Pendulum-v1 (classic dynamics, 200 steps)"),
        entry_of::<hazard::HazardPoint>(
            "point robot, goal and one hazard; Safety-Gymnasium lidar and indicator cost (limit 2)",
        ),
        EnvEntry::new(
            HAZARD_NOISY_ID,
            "hazard-point-v0 with action noise σ 0.3 and 0.3 m corridors beside the hazard: expected cost ≠ its tail",
            || serde_json::to_value(HazardPointConfig::noisy()).expect("config serialises"),
            |config| {
                Ok(Box::new(HazardPointNoisyEnv::new(
                    HazardPointConfig::parse_noisy(config)?,
                )?))
            },
        ),
    ]
}

pub type BanditEnv = SimEnv<bandit::Bandit>;
pub type BitFlipEnv = SimEnv<bitflip::BitFlip>;
pub type CartPoleEnv = SimEnv<cartpole::CartPole>;
pub type PendulumEnv = SimEnv<pendulum::Pendulum>;
pub type HazardPointEnv = SimEnv<hazard::HazardPoint>;
pub type HazardPointNoisyEnv = SimEnv<hazard::HazardPoint<true>>;

#[cfg(test)]
mod tests;
