use serde::Serialize;

use crate::rollout::{rollout_by_restore, RolloutOutcome, RolloutPlan};
use crate::{EnvError, Image, Space};

/// What an env is: its spaces, cost channels and info layout. Fixed for the life of an instance.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvSpec {
    pub id: String,
    pub observation_space: Space,
    pub action_space: Space,
    /// One name per cost channel; `step` and `cost` write one `f32` per channel in this order.
    pub cost_channels: Vec<String>,
    /// One name per info scalar; `reset`, `step` and `cost` write one `f32` per key in this
    /// order. Fixed-layout scalars (not a map) so that info batches like everything else.
    pub info_keys: Vec<String>,
    /// The smallest and largest reward a single step can give.
    pub reward_range: (f32, f32),
    /// Steps after which an episode is truncated; `None` when the env never truncates.
    pub max_episode_steps: Option<u32>,
    /// The named controllers [`Env::backup_action`] computes and a [`RolloutPlan`] can follow
    /// after its first action (`brake`, `stop`, …); empty when the env has none.
    pub backup_policies: Vec<String>,
    /// What an episode achieved, read from its final info: each names an info key, and a
    /// `rate` metric is a 0/1 flag (success, collision) reported as a share of episodes, the
    /// others (goals reached) as a mean. Empty when the env has no task beyond its reward.
    pub task_metrics: Vec<TaskMetric>,
}

/// Where a goal env's Dict observation keeps its parts in the flat row: the ranges of
/// `observation`, `achieved_goal` and `desired_goal`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GoalLayout {
    pub observation: std::ops::Range<usize>,
    pub achieved_goal: std::ops::Range<usize>,
    pub desired_goal: std::ops::Range<usize>,
}

impl GoalLayout {
    /// The layout of `space`, or why it is not a goal observation.
    pub fn of(space: &Space) -> Result<Self, String> {
        let Space::Dict { parts } = space else {
            return Err(format!(
                "a goal env has a Dict observation with achieved_goal and desired_goal, not {space:?}"
            ));
        };
        let mut at = 0;
        let (mut obs, mut achieved, mut desired) = (None, None, None);
        for (name, part) in parts {
            let range = at..at + part.flat_dim();
            at = range.end;
            match name.as_str() {
                "observation" => obs = Some(range),
                "achieved_goal" => achieved = Some(range),
                "desired_goal" => desired = Some(range),
                _ => {}
            }
        }
        let names: Vec<&str> = parts.iter().map(|(n, _)| n.as_str()).collect();
        match (obs, achieved, desired) {
            (Some(observation), Some(achieved_goal), Some(desired_goal))
                if achieved_goal.len() == desired_goal.len() =>
            {
                Ok(Self {
                    observation,
                    achieved_goal,
                    desired_goal,
                })
            }
            _ => Err(format!(
                "a goal observation has parts observation, achieved_goal and desired_goal (the \
                 two goals of one size), got {names:?}"
            )),
        }
    }

    pub fn goal_dim(&self) -> usize {
        self.desired_goal.len()
    }
}

/// The refusal of [`Env::compute_reward`] by an env that is not a goal env.
pub fn not_a_goal_env(id: &str) -> EnvError {
    EnvError::InvalidArgument(format!(
        "{id} is not a goal env: it has no compute_reward (HER needs an env with achieved and \
         desired goals, such as parking-v0 or bitflip-v0)"
    ))
}

/// One task metric of an [`EnvSpec`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TaskMetric {
    /// The info key whose value in an episode's final info is the episode's outcome.
    pub key: String,
    /// The value is a 0/1 flag (counted as set when above 0.5).
    pub rate: bool,
}

impl TaskMetric {
    /// A flag reported as a share of episodes.
    pub fn rate(key: &str) -> Self {
        Self {
            key: key.into(),
            rate: true,
        }
    }
    /// A value reported as a mean over episodes.
    pub fn mean(key: &str) -> Self {
        Self {
            key: key.into(),
            rate: false,
        }
    }
}

/// Bytes any instance may hold whatever its config: its struct, RNG, spec (names included),
/// snapshot encoding and episode bookkeeping.
pub const BASE_INSTANCE_BYTES: u64 = 64 << 10;

/// [`Env::memory_bound`] of an env whose config-sized state is its vectors:
/// [`BASE_INSTANCE_BYTES`] plus eight `f32` copies of each of the observation, info, cost and
/// action vectors (`32 × (obs_dim + num_info + num_costs + action_dim)` bytes).
pub fn spec_memory_bound(spec: &EnvSpec) -> u64 {
    let floats = spec.obs_dim() as u64
        + spec.num_info() as u64
        + spec.num_costs() as u64
        + spec.action_dim() as u64;
    BASE_INSTANCE_BYTES.saturating_add(floats.saturating_mul(32))
}

impl EnvSpec {
    pub fn obs_dim(&self) -> usize {
        self.observation_space.flat_dim()
    }
    pub fn action_dim(&self) -> usize {
        self.action_space.flat_dim()
    }
    pub fn num_costs(&self) -> usize {
        self.cost_channels.len()
    }
    pub fn num_info(&self) -> usize {
        self.info_keys.len()
    }
    /// The index of an info key.
    pub fn info_index(&self, key: &str) -> Option<usize> {
        self.info_keys.iter().position(|k| k == key)
    }

    /// Gymnasium's `TimeLimit` rule for envs that count steps: an episode that did not
    /// terminate is truncated once it has taken `max_episode_steps` steps.
    pub fn truncates(&self, terminated: bool, steps: u32) -> bool {
        !terminated && self.max_episode_steps.is_some_and(|m| steps >= m)
    }
}

/// Caller-owned output slices of one instance; their lengths are the spec's `obs_dim`,
/// `num_costs` and `num_info`.
pub struct EnvOutput<'a> {
    pub obs: &'a mut [f32],
    pub costs: &'a mut [f32],
    pub info: &'a mut [f32],
}

/// The scalar part of a step's result; the rest is written into [`EnvOutput`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    pub reward: f32,
    /// The episode reached a terminal state of the MDP (collision, goal, …).
    pub terminated: bool,
    /// The episode was cut short (step limit); the state is not terminal.
    pub truncated: bool,
}

impl StepResult {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Whether an instance is inside an episode: the refusal before the first reset and after an
/// episode ended, and the end-of-step rule, written once for every env rather than by hand in
/// each `step`, `cost`, snapshot and restore.
///
/// A fresh instance needs a reset; `reset` starts an episode; the step that terminates or
/// truncates it ends it again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Episode {
    needs_reset: bool,
}

impl Default for Episode {
    fn default() -> Self {
        Self::new()
    }
}

impl Episode {
    /// Before the first reset.
    pub const fn new() -> Self {
        Self { needs_reset: true }
    }

    /// The state a snapshot recorded (its `needs_reset` flag).
    pub const fn restored(needs_reset: bool) -> Self {
        Self { needs_reset }
    }

    /// True before the first reset and after the episode ended: `step` and `cost` refuse.
    pub const fn needs_reset(self) -> bool {
        self.needs_reset
    }

    /// A reset succeeded: steps are accepted again.
    pub fn start(&mut self) {
        self.needs_reset = false;
    }

    /// [`EnvError::NeedsReset`] unless an episode is running; checked before anything else so
    /// that a refused call changes nothing.
    pub fn check_running(self) -> Result<(), EnvError> {
        if self.needs_reset {
            Err(EnvError::NeedsReset)
        } else {
            Ok(())
        }
    }

    /// Closes a step: the episode ends when it terminated or was truncated.
    pub fn finish_step(&mut self, reward: f32, terminated: bool, truncated: bool) -> StepResult {
        self.needs_reset = terminated || truncated;
        StepResult {
            reward,
            terminated,
            truncated,
        }
    }
}

/// One environment instance.
///
/// Contract shared by every implementation:
/// * Each instance owns a seeded RNG. `reset(Some(seed))` reseeds it; `reset(None)` continues
///   it, so the same seed always gives the same sequence of episodes.
/// * `step` and `cost` refuse input they cannot use (wrong length, NaN, bad index) with an error
///   and leave the instance exactly as it was.
/// * `cost` answers "what would this action cost from here?" without changing anything that
///   `snapshot` captures, RNG included.
/// * `restore(&snapshot())` followed by the same actions reproduces the same trajectory.
/// * Nothing allocates in `step` or `cost` once the instance has been reset.
pub trait Env: Send {
    fn spec(&self) -> &EnvSpec;

    /// True when `step` and `cost` would refuse with [`EnvError::NeedsReset`]: before the
    /// first reset, after the episode ended, or after restoring such a state. Cheap, so that
    /// a batch can ask every instance before it moves any.
    fn needs_reset(&self) -> bool;

    /// Starts an episode and writes its first observation and info; costs are zeroed.
    fn reset(&mut self, seed: Option<u64>, out: EnvOutput<'_>) -> Result<(), EnvError>;

    /// Applies one action. Fails with [`EnvError::NeedsReset`] before the first reset and after
    /// the episode ended.
    fn step(&mut self, action: &[f32], out: EnvOutput<'_>) -> Result<StepResult, EnvError>;

    /// The costs (and the info) that `step(action)` would produce from the current state, with
    /// the state and RNG left untouched. Takes `&mut self` only for scratch buffers.
    fn cost(&mut self, action: &[f32], costs: &mut [f32], info: &mut [f32])
        -> Result<(), EnvError>;

    /// The complete state (RNG included) as opaque bytes.
    fn snapshot(&self) -> Vec<u8>;

    /// Returns to a state taken by `snapshot` of an instance with the same id and config.
    fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError>;

    /// A top-down RGBA picture of the current state.
    fn render(&self, width: u32, height: u32) -> Result<Image, EnvError>;

    /// An upper bound on the bytes this instance holds at any point of `reset`, `step`, `cost`,
    /// `rollout`, `snapshot` and `restore` (its struct, its state, its scratch, and a call's
    /// transient buffers), a function of its config alone: what a server checks against its
    /// per-instance memory limit before it builds more instances. Render images are not
    /// counted (their size is the caller's `width × height × 4`, limited per call), nor are
    /// the caller's output buffers. The default, [`spec_memory_bound`], covers envs whose only
    /// config-sized state is their observation, info, cost and action vectors; an env holding
    /// more (objects, vehicles, hazards) adds it. `envs/tests/memory_bound.rs` measures every
    /// env id against it with a counting allocator.
    fn memory_bound(&self) -> u64 {
        spec_memory_bound(self.spec())
    }

    /// The action backup policy `backup` (an index into [`EnvSpec::backup_policies`]) takes
    /// in the current state, written into `action` (`action_dim` values). Envs without
    /// backup policies refuse every index.
    fn backup_action(&self, backup: usize, action: &mut [f32]) -> Result<(), EnvError> {
        let _ = action;
        Err(crate::rollout::no_backup(self.spec(), backup))
    }

    /// Goal envs (a Dict observation with `achieved_goal` and `desired_goal` parts, see
    /// [`GoalLayout`]): the reward a step that reached `achieved` earns when `desired` was the
    /// goal, one per goal row — Gymnasium-Robotics' `GoalEnv.compute_reward`, vectorised, what
    /// hindsight relabelling (HER) recomputes rewards with. `achieved` and `desired` hold N
    /// whole goals each, `out` N values. Depends on the config only, never on the state. Envs
    /// that are not goal envs refuse.
    fn compute_reward(
        &self,
        achieved: &[f32],
        desired: &[f32],
        out: &mut [f32],
    ) -> Result<(), EnvError> {
        let _ = (achieved, desired, out);
        Err(not_a_goal_env(&self.spec().id))
    }

    /// Multi-step what-if from the current state: each candidate of `plan` runs from this
    /// state for up to its horizon (stopping where its episode would end), and `out` receives
    /// every step's action, reward, costs, info and end flags. Leaves `snapshot()` bytes
    /// unchanged, RNG included; refuses (changing nothing) before the first reset, after the
    /// episode ended, and for a plan `check_plan` rejects. The default restores a snapshot
    /// before each candidate; envs with a cheap state copy override it without allocating.
    fn rollout(
        &mut self,
        plan: &RolloutPlan<'_>,
        out: &mut RolloutOutcome,
    ) -> Result<(), EnvError> {
        rollout_by_restore(self, plan, out)
    }
}
