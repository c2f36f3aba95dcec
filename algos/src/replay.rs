//! Off-policy experience: the replay buffer, and the collector step that fills it.
//!
//! [`ReplayBuffer`] is a struct of arrays of `f32` with a fixed capacity, written as a ring
//! (the oldest transition is overwritten once it is full). Termination and truncation are kept
//! apart: a truncated transition bootstraps from its next observation, a terminated one does
//! not, and only `terminated` enters the TD target's (1 − done). With Gymnasium's same-step
//! autoreset the next observation of an ended episode is the step's `final_obs`, not the
//! `obs` row (which already belongs to the next episode).
//!
//! Episodes are kept for hindsight relabelling ([`Her`]): each transition knows its step in
//! its episode and, once the episode has ended, the episode's length. [`ReplayBuffer::push_step`]
//! stores a batched step's instances in order, so instance `i`'s next transition is always
//! `num_envs` slots later and an episode's future is found by stride, without an index.
//!
//! Memory: each transition takes `4·(2·obs_dim + act_dim + 1 + num_costs) + 10` bytes
//! ([`ReplayBuffer::bytes_per_transition`]): observation, action, reward, every cost channel and
//! next observation as `f32`, the two end flags as one byte each, the step in the episode and
//! the episode's length as `u32`. `hazard-point-v0` (obs 34, action 2, 1 cost) takes 298
//! bytes, so OmniSafe's 10⁶-transition buffer is 298 MB; `pendulum-v1` (obs 3, action 1, no
//! cost) 42 bytes; `bitflip-v0` at 12 bits (obs 36, one action index) 306. The arrays grow to
//! the capacity as transitions arrive rather than being allocated whole up front.

use hardline_envs::{Batch, EnvSpec, GoalLayout, QueryVecEnv, Space};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::nets::{matrix, Act};
use crate::rollout::{Collector, EpisodeStats};
use crate::Result;

/// A fixed-capacity ring of transitions, one array per field.
pub struct ReplayBuffer {
    capacity: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub num_costs: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    /// `num_costs` per transition.
    costs: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    /// The transition's step in its episode (0 for the first).
    episode_t: Vec<u32>,
    /// Its episode's length once the episode has ended, 0 while it runs.
    episode_len: Vec<u32>,
    /// The steps so far of each instance's running episode (`push_step`'s instances).
    open: Vec<u32>,
    /// Slots that hold no transition: the step of an instance lost with its server
    /// (`Batch::lost`), which never ran. Kept so every `push_step` fills one slot per
    /// instance (episodes are walked by that stride); never sampled.
    dead: Vec<bool>,
    dead_count: usize,
    /// Multiplies every stored reward (`off_policy.reward_scale`; 1 by default).
    pub reward_scale: f32,
    /// n-step returns: how many steps a sampled transition sums (1 by default).
    pub returns: NStep,
    /// Where the next transition goes once the buffer is full.
    head: usize,
    len: usize,
}

/// A sampled minibatch, in buffers the caller owns and reuses (row-major `f32`).
#[derive(Debug, Clone, Default)]
pub struct Minibatch {
    pub len: usize,
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    /// `len × num_costs`.
    pub costs: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1 where the transition terminated (no bootstrap), else 0; truncation is not termination.
    /// With n-step returns: the flag of the row's last step.
    pub terminated: Vec<f32>,
    /// The steps m the row sums (1 without n-step returns): its reward is
    /// Σ_{j<m} γ^j·r_{t+j}, its costs likewise with γ_c, its next observation s_{t+m}, and the
    /// TD target bootstraps with γ^m ([`Minibatch::bootstrap`]).
    pub steps: Vec<u32>,
    /// How many of the rows [`Her`] relabelled.
    pub relabelled: usize,
    /// HER's scratch: each row's slot, the relabelled rows, their achieved goals and new goals,
    /// their rewards.
    her_rows: Vec<usize>,
    her_chosen: Vec<usize>,
    her_achieved: Vec<f32>,
    her_goals: Vec<f32>,
    her_rewards: Vec<f32>,
}

/// n-step returns (`off_policy.n_step`; Sutton & Barto §7.1, as Tianshou's
/// `compute_nstep_return` that FSRL's CVPO trains on, `docs/algorithms.md` §CVPO): a sampled
/// transition at t sums the rewards of the next m ≤ n steps of its episode,
/// Σ_{j<m} γ^j·r_{t+j}, and bootstraps from s_{t+m} with γ^m. The window stops early at the
/// episode's end (terminated: no bootstrap; truncated: bootstrap from the final observation)
/// and at the newest stored step of a running episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NStep {
    /// Valid: 1..=[`NStep::MAX`]; 1 is the one-step TD target.
    pub n: usize,
    /// The discounts inside the window (the algorithm's γ and γ_c).
    pub gamma: f64,
    pub cost_gamma: f64,
}

impl NStep {
    pub const MAX: usize = 64;
}

impl Default for NStep {
    fn default() -> Self {
        Self {
            n: 1,
            gamma: 0.99,
            cost_gamma: 0.99,
        }
    }
}

impl Minibatch {
    /// γ^m·(1 − terminated) per row: the weight of the bootstrap value in the row's TD target
    /// r + γ^m·(1 − terminated)·V(s_{t+m}) (γ^1 = γ without n-step returns).
    pub fn bootstrap(&self, gamma: f64) -> Vec<f32> {
        bootstrap_weights(&self.terminated, &self.steps, gamma)
    }
}

/// γ^m·(1 − terminated) for each row's end flag and steps m.
pub fn bootstrap_weights(terminated: &[f32], steps: &[u32], gamma: f64) -> Vec<f32> {
    terminated
        .iter()
        .zip(steps)
        .map(|(&t, &m)| gamma.powi(m as i32) as f32 * (1.0 - t))
        .collect()
}

impl ReplayBuffer {
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize, num_costs: usize) -> Self {
        assert!(
            capacity >= 1,
            "a replay buffer needs room for one transition"
        );
        Self {
            capacity,
            obs_dim,
            act_dim,
            num_costs,
            obs: vec![],
            actions: vec![],
            rewards: vec![],
            costs: vec![],
            next_obs: vec![],
            terminated: vec![],
            truncated: vec![],
            episode_t: vec![],
            episode_len: vec![],
            open: vec![],
            dead: vec![],
            dead_count: 0,
            reward_scale: 1.0,
            returns: NStep::default(),
            head: 0,
            len: 0,
        }
    }

    /// A buffer for transitions of `spec`.
    pub fn for_spec(capacity: usize, spec: &EnvSpec) -> Self {
        Self::new(
            capacity,
            spec.obs_dim(),
            spec.action_dim(),
            spec.num_costs(),
        )
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Bytes one stored transition takes (see the module docs).
    pub fn bytes_per_transition(&self) -> usize {
        4 * (2 * self.obs_dim + self.act_dim + 1 + self.num_costs) + 2 + 8
    }

    /// Stores one transition, overwriting the oldest once full, as a one-step episode of its
    /// own (transitions that belong to episodes go through [`push_step`](Self::push_step)).
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        costs: &[f32],
        next_obs: &[f32],
        terminated: bool,
        truncated: bool,
    ) {
        let k = self.store(obs, action, reward, costs, next_obs, terminated, truncated);
        (self.episode_t[k], self.episode_len[k]) = (0, 1);
    }

    /// Writes one transition into the next slot and returns the slot.
    #[allow(clippy::too_many_arguments)]
    fn store(
        &mut self,
        obs: &[f32],
        action: &[f32],
        reward: f32,
        costs: &[f32],
        next_obs: &[f32],
        terminated: bool,
        truncated: bool,
    ) -> usize {
        debug_assert_eq!(obs.len(), self.obs_dim);
        debug_assert_eq!(next_obs.len(), self.obs_dim);
        debug_assert_eq!(action.len(), self.act_dim);
        debug_assert_eq!(costs.len(), self.num_costs);
        if self.len < self.capacity {
            self.obs.extend_from_slice(obs);
            self.actions.extend_from_slice(action);
            self.rewards.push(reward);
            self.costs.extend_from_slice(costs);
            self.next_obs.extend_from_slice(next_obs);
            self.terminated.push(terminated);
            self.truncated.push(truncated);
            self.episode_t.push(0);
            self.episode_len.push(0);
            self.dead.push(false);
            self.len += 1;
            return self.len - 1;
        }
        let k = self.head;
        if std::mem::take(&mut self.dead[k]) {
            self.dead_count -= 1;
        }
        let (o, a, c) = (self.obs_dim, self.act_dim, self.num_costs);
        self.obs[k * o..(k + 1) * o].copy_from_slice(obs);
        self.actions[k * a..(k + 1) * a].copy_from_slice(action);
        self.rewards[k] = reward;
        self.costs[k * c..(k + 1) * c].copy_from_slice(costs);
        self.next_obs[k * o..(k + 1) * o].copy_from_slice(next_obs);
        self.terminated[k] = terminated;
        self.truncated[k] = truncated;
        self.head = (self.head + 1) % self.capacity;
        k
    }

    /// Stores the transitions of one batched step: `obs` and `actions` are what every
    /// instance saw and did, `b` what the step returned. An instance that ended its episode
    /// (`has_final`) gets the ended episode's `final_obs` as its next observation. Every call
    /// must hold the same number of instances (an episode's steps are found by that stride).
    ///
    /// An instance lost with its server (`b.lost`) did not take this step: its slot is left
    /// dead (never sampled), and its episode ends at its previous transition, marked truncated
    /// — that transition's next observation is the state the lost step would have started
    /// from, so it bootstraps exactly as a time limit there would.
    pub fn push_step(&mut self, obs: &[f32], actions: &[f32], b: &Batch) {
        let (o, a, n) = (self.obs_dim, self.act_dim, b.num_envs);
        if self.open.is_empty() {
            self.open = vec![0; n];
        }
        assert_eq!(
            self.open.len(),
            n,
            "every batched step of a replay buffer holds the same instances"
        );
        for i in 0..n {
            if b.lost.get(i).copied().unwrap_or(false) {
                self.lose_step(i, n, &obs[i * self.obs_dim..(i + 1) * self.obs_dim], b);
                continue;
            }
            let next = if b.has_final[i] {
                b.final_obs_row(i)
            } else {
                b.obs_row(i)
            };
            let ended = b.terminated[i] || b.truncated[i];
            let k = self.store(
                &obs[i * o..(i + 1) * o],
                &actions[i * a..(i + 1) * a],
                b.rewards[i] * self.reward_scale,
                b.costs_row(i),
                next,
                b.terminated[i],
                b.truncated[i],
            );
            (self.episode_t[k], self.episode_len[k]) = (self.open[i], 0);
            self.open[i] += 1;
            if ended {
                self.close_episode(k, self.open[i], n);
                self.open[i] = 0;
            }
        }
    }

    /// Instance `i`'s slot of a step it lost (see [`push_step`](Self::push_step)).
    fn lose_step(&mut self, i: usize, n: usize, obs: &[f32], b: &Batch) {
        let zero_action = vec![0.0; self.act_dim];
        let k = self.store(obs, &zero_action, 0.0, b.costs_row(i), obs, false, true);
        self.dead[k] = true;
        self.dead_count += 1;
        (self.episode_t[k], self.episode_len[k]) = (0, 0);
        let steps = std::mem::take(&mut self.open[i]);
        if steps > 0 {
            if let Some(prev) = self.slot_offset(k, -(n as i64)) {
                self.truncated[prev] = true;
                self.close_episode(prev, steps, n);
            }
        }
    }

    /// Writes the length `len` into every still-stored transition of the episode that ended
    /// at slot `last`, walking back by the instance stride.
    fn close_episode(&mut self, last: usize, len: u32, stride: usize) {
        for back in 0..len as usize {
            let Some(k) = self.slot_offset(last, -((back * stride) as i64)) else {
                break;
            };
            if self.episode_t[k] as usize != len as usize - 1 - back {
                break;
            }
            self.episode_len[k] = len;
        }
    }

    /// The slot `delta` transitions after (negative: before) slot `k` in arrival order, if it
    /// holds a stored transition.
    fn slot_offset(&self, k: usize, delta: i64) -> Option<usize> {
        // Arrival order: the oldest stored transition is at `head` once the ring is full.
        let age = (k + self.capacity
            - if self.len < self.capacity {
                0
            } else {
                self.head
            })
            % self.capacity;
        let at = age as i64 + delta;
        (0..self.len as i64).contains(&at).then(|| {
            (at as usize
                + if self.len < self.capacity {
                    0
                } else {
                    self.head
                })
                % self.capacity
        })
    }

    /// Whether transition `k` (storage order) terminated / was truncated.
    pub fn ended(&self, k: usize) -> (bool, bool) {
        (self.terminated[k], self.truncated[k])
    }

    /// The next observation stored for transition `k` (storage order).
    pub fn next_obs_row(&self, k: usize) -> &[f32] {
        &self.next_obs[k * self.obs_dim..(k + 1) * self.obs_dim]
    }

    /// Draws `n` transitions uniformly with replacement from `rng` into `out`, reusing its
    /// buffers (no allocation once they have grown to `n` rows); with n-step returns
    /// ([`ReplayBuffer::returns`]) each row sums its window.
    pub fn sample(&self, n: usize, rng: &mut ChaCha8Rng, out: &mut Minibatch) {
        assert!(
            self.len > self.dead_count,
            "sampling a replay buffer that holds no transition"
        );
        let (o, a, c) = (self.obs_dim, self.act_dim, self.num_costs);
        out.len = n;
        out.relabelled = 0;
        out.her_rows.clear();
        out.steps.clear();
        for v in [
            &mut out.obs,
            &mut out.actions,
            &mut out.rewards,
            &mut out.costs,
            &mut out.next_obs,
            &mut out.terminated,
        ] {
            v.clear();
        }
        for _ in 0..n {
            let k = loop {
                let k = rng.random_range(0..self.len);
                if !self.dead[k] {
                    break k;
                }
            };
            out.obs.extend_from_slice(&self.obs[k * o..(k + 1) * o]);
            out.actions
                .extend_from_slice(&self.actions[k * a..(k + 1) * a]);
            out.rewards.push(self.rewards[k]);
            out.costs.extend_from_slice(&self.costs[k * c..(k + 1) * c]);
            let last = self.n_step_window(k, out);
            out.next_obs
                .extend_from_slice(&self.next_obs[last * o..(last + 1) * o]);
            out.terminated
                .push(f32::from(u8::from(self.terminated[last])));
            out.her_rows.push(k);
        }
    }

    /// Adds to the row just pushed into `out` (transition `k`'s reward and costs) the
    /// discounted rewards and costs of the rest of its n-step window, pushes the window's
    /// length to `out.steps` and returns the window's last transition.
    fn n_step_window(&self, k: usize, out: &mut Minibatch) -> usize {
        let NStep {
            n,
            gamma,
            cost_gamma,
        } = self.returns;
        // push_step's instance stride; a buffer filled by `push` has one-step episodes.
        let stride = self.open.len();
        let (mut last, mut m) = (k, 1);
        if n > 1 && stride > 0 {
            let c = self.num_costs;
            let row = out.rewards.len() - 1;
            while m < n && !self.terminated[last] && !self.truncated[last] {
                let Some(next) = self.slot_offset(last, stride as i64) else {
                    break; // the episode's newest stored step
                };
                if self.episode_t[next] != self.episode_t[last] + 1 {
                    break; // overwritten by a later episode
                }
                out.rewards[row] += (gamma.powi(m as i32) as f32) * self.rewards[next];
                let gc = cost_gamma.powi(m as i32) as f32;
                for j in 0..c {
                    out.costs[row * c + j] += gc * self.costs[next * c + j];
                }
                (last, m) = (next, m + 1);
            }
        }
        out.steps.push(m as u32);
        last
    }
}

/// HER's goal-selection strategies (SB3 `GoalSelectionStrategy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HerStrategy {
    /// No relabelling.
    None,
    /// A goal achieved at a uniformly drawn step t' ∈ [t, T − 1] of the same episode
    /// (inclusive of t, as SB3's).
    Future,
    /// The goal achieved at the episode's last step.
    Final,
    /// A goal achieved at a uniformly drawn step t' ∈ [0, T − 1] of the same episode, before
    /// or after t (SB3's `episode`).
    Episode,
}

/// `[her]`: hindsight experience replay (Andrychowicz et al. 2017) as SB3's
/// `HerReplayBuffer`, for goal envs, with any off-policy algorithm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HerConfig {
    /// `none` (the default), `future` (SB3's and RL-Zoo's choice), `final` or `episode`.
    pub strategy: HerStrategy,
    /// Virtual goals per real one, k: a sampled transition is relabelled with probability
    /// 1 − 1/(1 + k) (SB3 `n_sampled_goal` 4: 0.8). Valid: 0..=1000.
    pub n_sampled_goal: usize,
}

impl Default for HerConfig {
    fn default() -> Self {
        Self {
            strategy: HerStrategy::None,
            n_sampled_goal: 4,
        }
    }
}

impl HerConfig {
    pub fn validate(&self) -> Result<()> {
        anyhow::ensure!(
            self.n_sampled_goal <= 1000,
            "her.n_sampled_goal must be in 0..=1000, got {}",
            self.n_sampled_goal
        );
        Ok(())
    }
}

/// Hindsight relabelling of sampled transitions, SB3's `HerReplayBuffer` semantics: a sampled
/// transition of an ended episode is relabelled with probability `1 − 1/(1 + k)`; its new
/// goal g' is the `achieved_goal` of the *next* observation of the chosen step t' (SB3:
/// `next_observations["achieved_goal"]`), written into the `desired_goal` of its observation
/// and next observation; its reward becomes the env's `compute_reward(achieved_goal of its
/// next observation, g')`. As in SB3 the stored termination flag is kept (the relabelled
/// goal does not end the episode in the TD target). Transitions of episodes still running
/// are sampled as stored (SB3 does not sample them at all; here they are a small share).
#[derive(Debug, Clone)]
pub struct Her {
    pub layout: GoalLayout,
    pub strategy: HerStrategy,
    /// Relabelling probability, 1 − 1/(1 + k).
    pub p: f64,
    /// The instances per batched step (the buffer's stride).
    stride: usize,
}

impl Her {
    /// HER for an env of `spec` with `num_envs` instances; `None` for strategy `none`, an
    /// error when the env is not a goal env.
    pub fn new(cfg: &HerConfig, spec: &EnvSpec, num_envs: usize) -> Result<Option<Self>> {
        if cfg.strategy == HerStrategy::None {
            return Ok(None);
        }
        let layout = GoalLayout::of(&spec.observation_space).map_err(|e| {
            anyhow::anyhow!("her.strategy = {:?} needs a goal env: {e}", cfg.strategy)
        })?;
        Ok(Some(Self {
            layout,
            strategy: cfg.strategy,
            p: 1.0 - 1.0 / (1.0 + cfg.n_sampled_goal as f64),
            stride: num_envs,
        }))
    }

    /// Relabels rows of `out` (just sampled from `buffer`), recomputing their rewards with
    /// `env`'s `compute_reward` in one batched call.
    pub fn relabel(
        &self,
        buffer: &ReplayBuffer,
        env: &mut dyn QueryVecEnv,
        rng: &mut ChaCha8Rng,
        out: &mut Minibatch,
    ) -> Result<()> {
        let o = buffer.obs_dim;
        let (ag, dg) = (
            self.layout.achieved_goal.clone(),
            self.layout.desired_goal.clone(),
        );
        let g = self.layout.goal_dim();
        out.her_achieved.clear();
        out.her_goals.clear();
        out.her_chosen.clear();
        for row in 0..out.her_rows.len() {
            let k = out.her_rows[row];
            // One draw per row whether or not it is relabelled, so the stream does not depend
            // on which episodes have ended.
            let u: f64 = rng.random();
            let (t, len) = (buffer.episode_t[k], buffer.episode_len[k]);
            if u >= self.p || len == 0 {
                continue;
            }
            let t_goal = match self.strategy {
                HerStrategy::Future => rng.random_range(t..len),
                HerStrategy::Final => len - 1,
                HerStrategy::Episode => rng.random_range(0..len),
                HerStrategy::None => unreachable!("Her::new returns None for none"),
            };
            let delta = (t_goal as i64 - t as i64) * self.stride as i64;
            let Some(src) = buffer.slot_offset(k, delta) else {
                continue;
            };
            let goal = &buffer.next_obs[src * o..(src + 1) * o][ag.clone()];
            let next = &mut out.next_obs[row * o..(row + 1) * o];
            next[dg.clone()].copy_from_slice(goal);
            out.her_achieved.extend_from_slice(&next[ag.clone()]);
            out.obs[row * o..(row + 1) * o][dg.clone()].copy_from_slice(goal);
            out.her_goals.extend_from_slice(goal);
            out.her_chosen.push(row);
        }
        let chosen = out.her_chosen.len();
        out.her_rewards.resize(chosen, 0.0);
        if chosen > 0 {
            env.compute_reward(&out.her_achieved, &out.her_goals, &mut out.her_rewards)?;
        }
        for (i, &row) in out.her_chosen.iter().enumerate() {
            out.rewards[row] = out.her_rewards[i] * buffer.reward_scale;
        }
        debug_assert_eq!(out.her_achieved.len(), chosen * g);
        out.relabelled = chosen;
        Ok(())
    }
}

/// What an off-policy gradient step samples its minibatch from: the replay buffer, and with
/// HER the relabelling and the env whose `compute_reward` recomputes the rewards.
pub enum Sampler<'a> {
    Plain(&'a ReplayBuffer),
    Her {
        buffer: &'a ReplayBuffer,
        her: &'a Her,
        env: &'a mut dyn QueryVecEnv,
    },
}

impl Sampler<'_> {
    pub fn buffer(&self) -> &ReplayBuffer {
        match self {
            Sampler::Plain(b) => b,
            Sampler::Her { buffer, .. } => buffer,
        }
    }

    /// `n` transitions into `out` (its buffers reused), relabelled with HER when it is on.
    pub fn sample(&mut self, n: usize, rng: &mut ChaCha8Rng, out: &mut Minibatch) -> Result<()> {
        match self {
            Sampler::Plain(b) => {
                b.sample(n, rng, out);
                Ok(())
            }
            Sampler::Her { buffer, her, env } => {
                buffer.sample(n, rng, out);
                her.relabel(buffer, &mut **env, rng, out)
            }
        }
    }
}

/// Uniform random actions (the warm-up's), one row per instance: uniform in the action box,
/// or a uniform index of a Discrete space.
pub fn uniform_actions(
    space: &Space,
    n: usize,
    rng: &mut ChaCha8Rng,
    out: &mut Vec<f32>,
) -> Result<()> {
    out.clear();
    match space {
        Space::Box(b) => {
            for _ in 0..n {
                for (lo, hi) in b.low.iter().zip(&b.high) {
                    let u: f32 = rng.random();
                    out.push(lo + u * (hi - lo));
                }
            }
        }
        Space::Discrete { n: k } => {
            out.extend((0..n).map(|_| rng.random_range(0..*k) as f32));
        }
        Space::Dict { .. } => anyhow::bail!("Dict action spaces are not supported"),
    }
    Ok(())
}

impl Collector {
    /// Steps every instance of `env` `steps` times into `buffer`: with uniform random actions
    /// when `actor` is `None` (the warm-up), else with `actor`'s stochastic actions.
    pub fn collect_replay(
        &mut self,
        env: &mut dyn QueryVecEnv,
        actor: Option<&dyn Act>,
        steps: usize,
        rng: &mut ChaCha8Rng,
        stats: &mut EpisodeStats,
        buffer: &mut ReplayBuffer,
    ) -> Result<()> {
        let (n, o) = (env.num_envs(), env.spec().obs_dim());
        let mut obs = vec![];
        let mut actions = vec![];
        for _ in 0..steps {
            obs.clear();
            obs.extend_from_slice(&self.batch.obs);
            match actor {
                Some(actor) => actor.act(&matrix(&obs, o)?, false, rng, &mut actions)?,
                None => uniform_actions(&env.spec().action_space, n, rng, &mut actions)?,
            }
            self.step_shielded(env, &actions)?;
            buffer.push_step(&obs, self.executed(), &self.batch);
            self.account_episodes(stats);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hardline_envs::VecEnv;
    use rand::SeedableRng;

    fn batch(n: usize) -> Batch {
        Batch {
            num_envs: n,
            obs_dim: 2,
            num_costs: 1,
            num_info: 0,
            obs: vec![0.0; n * 2],
            rewards: vec![0.0; n],
            costs: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            info: vec![],
            has_final: vec![false; n],
            final_obs: vec![0.0; n * 2],
            final_info: vec![],
            lost: vec![false; n],
        }
    }

    /// A lost instance's step (failover) leaves a dead slot that is never sampled, and its
    /// episode ends at its previous transition, truncated (so it bootstraps from the state
    /// the lost step would have started from) with its length written back.
    #[test]
    fn a_lost_step_is_never_sampled_and_truncates_the_episode_before_it() {
        let mut buf = ReplayBuffer::new(64, 2, 1, 1);
        let mut b = batch(2);
        for t in 0..3 {
            b.rewards = vec![1.0, 1.0];
            buf.push_step(&[t as f32; 4], &[0.0, 0.0], &b);
        }
        b.lost = vec![false, true];
        b.has_final = vec![false, true];
        b.truncated = vec![false, true];
        b.rewards = vec![1.0, 0.0];
        buf.push_step(&[3.0; 4], &[0.0, 0.0], &b);
        b.lost = vec![false, false];
        b.has_final = vec![false, false];
        b.truncated = vec![false, false];
        b.rewards = vec![1.0, 1.0];
        buf.push_step(&[4.0; 4], &[0.0, 0.0], &b);
        assert_eq!(buf.len(), 10);
        // Instance 1's transitions are slots 1, 3, 5 (lost: 7), then its new episode at 9.
        assert_eq!(
            buf.ended(5),
            (false, true),
            "the last real step is truncated"
        );
        assert_eq!(
            [buf.episode_len[1], buf.episode_len[3], buf.episode_len[5]],
            [3; 3]
        );
        assert!(buf.dead[7] && !buf.dead[9]);
        assert_eq!((buf.episode_t[9], buf.episode_len[0]), (0, 0));
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut mb = Minibatch::default();
        buf.sample(4000, &mut rng, &mut mb);
        assert!(
            mb.rewards.iter().all(|&r| r == 1.0),
            "the dead slot (reward 0) is never drawn"
        );
        // Overwritten by the ring, the dead slot is live again.
        for t in 0..40 {
            buf.push_step(&[t as f32; 4], &[0.0, 0.0], &b);
        }
        assert_eq!(buf.dead_count, 0);
    }

    #[test]
    fn an_ended_episode_stores_final_obs_and_truncation_is_not_termination() {
        let mut buf = ReplayBuffer::new(10, 2, 1, 1);
        assert_eq!(buf.bytes_per_transition(), 4 * (4 + 1 + 1 + 1) + 10);
        let mut b = batch(3);
        // Instance 0 runs on, 1 is truncated, 2 terminates; 1 and 2 autoreset.
        b.obs = vec![1.0, 1.0, 9.0, 9.0, 8.0, 8.0];
        b.final_obs = vec![0.0, 0.0, 2.0, 2.0, 3.0, 3.0];
        b.has_final = vec![false, true, true];
        b.truncated = vec![false, true, false];
        b.terminated = vec![false, false, true];
        b.rewards = vec![0.5, 0.6, 0.7];
        b.costs = vec![0.0, 1.0, 0.0];
        buf.push_step(&[0.0; 6], &[0.1, 0.2, 0.3], &b);
        assert_eq!(buf.next_obs_row(0), [1.0, 1.0]);
        assert_eq!(
            buf.next_obs_row(1),
            [2.0, 2.0],
            "the ended episode's final obs"
        );
        assert_eq!(buf.next_obs_row(2), [3.0, 3.0]);
        assert_eq!(buf.ended(1), (false, true));
        assert_eq!(buf.ended(2), (true, false));
        // Only termination stops the bootstrap.
        let mut mb = Minibatch::default();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..20 {
            buf.sample(1, &mut rng, &mut mb);
            let done = if mb.rewards[0] == 0.7 { 1.0 } else { 0.0 };
            assert_eq!(mb.terminated, [done]);
            if mb.rewards[0] == 0.6 {
                assert_eq!(mb.next_obs, [2.0, 2.0]);
                assert_eq!(mb.costs, [1.0]);
                assert_eq!(mb.actions, [0.2]);
            }
        }
    }

    /// Two instances, 5 steps: instance 0 terminates at its step 2 (then runs a new episode
    /// of 2 steps), instance 1 is truncated at step 3 and runs on once. Rewards encode
    /// (instance, step) as 10·i + t + 1, costs the same + 100, obs 2-D = (step, instance).
    fn n_step_buffer(n: usize, capacity: usize) -> ReplayBuffer {
        let mut buf = ReplayBuffer::new(capacity, 2, 1, 1);
        buf.returns = NStep {
            n,
            gamma: 0.5,
            cost_gamma: 0.25,
        };
        let ends: [[(bool, bool); 2]; 5] = [
            [(false, false), (false, false)],
            [(false, false), (false, false)],
            [(true, false), (false, false)],
            [(false, false), (false, true)],
            [(false, false), (false, false)],
        ];
        for (t, end) in ends.iter().enumerate() {
            let mut b = batch(2);
            let obs: Vec<f32> = (0..2).flat_map(|i| [t as f32, i as f32]).collect();
            b.obs = (0..2).flat_map(|i| [t as f32 + 1.0, i as f32]).collect();
            for (i, &(terminated, truncated)) in end.iter().enumerate() {
                b.rewards[i] = (10 * i + t + 1) as f32;
                b.costs[i] = b.rewards[i] + 100.0;
                (b.terminated[i], b.truncated[i]) = (terminated, truncated);
                if terminated || truncated {
                    b.has_final[i] = true;
                    b.final_obs[i * 2..i * 2 + 2].copy_from_slice(&[-1.0, i as f32]);
                }
            }
            buf.push_step(&obs, &[0.0, 0.0], &b);
        }
        buf
    }

    /// The windows of `n_step_buffer` by hand: for every slot, (reward, cost, steps, next obs
    /// x, terminated) of its n-step window.
    #[test]
    fn n_step_windows_sum_their_episode_and_stop_at_its_end() {
        let buf = n_step_buffer(3, 64);
        let mut mb = Minibatch::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let r = |i: usize, t: usize| (10 * i + t + 1) as f32;
        // slot = 2·t + i. Expected (reward, cost, m, next_obs[0], terminated).
        let want = |k: usize| -> (f32, f32, u32, f32, f32) {
            let (t, i) = (k / 2, k % 2);
            let c = |i, t| r(i, t) + 100.0;
            match (i, t) {
                // instance 0: steps 0, 1, 2 (terminates), then 3, 4 of a new episode.
                (0, 0) => (
                    r(0, 0) + 0.5 * r(0, 1) + 0.25 * r(0, 2),
                    c(0, 0) + 0.25 * c(0, 1) + 0.0625 * c(0, 2),
                    3,
                    -1.0,
                    1.0,
                ),
                (0, 1) => (
                    r(0, 1) + 0.5 * r(0, 2),
                    c(0, 1) + 0.25 * c(0, 2),
                    2,
                    -1.0,
                    1.0,
                ),
                (0, 2) => (r(0, 2), c(0, 2), 1, -1.0, 1.0),
                (0, 3) => (
                    r(0, 3) + 0.5 * r(0, 4),
                    c(0, 3) + 0.25 * c(0, 4),
                    2,
                    5.0,
                    0.0,
                ),
                (0, 4) => (r(0, 4), c(0, 4), 1, 5.0, 0.0),
                // instance 1: steps 0..=3 (truncated at 3: bootstrap from the final obs), 4.
                (1, 0) => (
                    r(1, 0) + 0.5 * r(1, 1) + 0.25 * r(1, 2),
                    c(1, 0) + 0.25 * c(1, 1) + 0.0625 * c(1, 2),
                    3,
                    3.0,
                    0.0,
                ),
                (1, 1) => (
                    r(1, 1) + 0.5 * r(1, 2) + 0.25 * r(1, 3),
                    c(1, 1) + 0.25 * c(1, 2) + 0.0625 * c(1, 3),
                    3,
                    -1.0,
                    0.0,
                ),
                (1, 2) => (
                    r(1, 2) + 0.5 * r(1, 3),
                    c(1, 2) + 0.25 * c(1, 3),
                    2,
                    -1.0,
                    0.0,
                ),
                (1, 3) => (r(1, 3), c(1, 3), 1, -1.0, 0.0),
                (1, 4) => (r(1, 4), c(1, 4), 1, 5.0, 0.0),
                _ => unreachable!(),
            }
        };
        buf.sample(400, &mut rng, &mut mb);
        let mut seen = [false; 10];
        for row in 0..mb.len {
            let k = mb.her_rows[row];
            seen[k] = true;
            let (reward, cost, m, next_x, done) = want(k);
            assert_eq!(mb.rewards[row], reward, "slot {k}");
            assert_eq!(mb.costs[row], cost, "slot {k}");
            assert_eq!(mb.steps[row], m, "slot {k}");
            assert_eq!(mb.next_obs[row * 2], next_x, "slot {k}");
            assert_eq!(mb.next_obs[row * 2 + 1], (k % 2) as f32, "slot {k}");
            assert_eq!(mb.terminated[row], done, "slot {k}");
        }
        assert!(seen.iter().all(|&s| s), "every slot drawn");
        // The bootstrap weight is γ^m·(1 − terminated).
        for (row, w) in mb.bootstrap(0.5).iter().enumerate() {
            let want = 0.5f32.powi(mb.steps[row] as i32) * (1.0 - mb.terminated[row]);
            assert_eq!(*w, want);
        }
    }

    /// One step is the one-step minibatch exactly, and a ring that overwrote an episode's
    /// start never sums into the next episode's slots.
    #[test]
    fn one_step_is_the_plain_minibatch_and_the_ring_keeps_windows_inside_an_episode() {
        let (one, mut plain) = (n_step_buffer(1, 64), n_step_buffer(3, 64));
        plain.returns.n = 1;
        let (mut a, mut b) = (Minibatch::default(), Minibatch::default());
        one.sample(50, &mut ChaCha8Rng::seed_from_u64(2), &mut a);
        plain.sample(50, &mut ChaCha8Rng::seed_from_u64(2), &mut b);
        assert_eq!(
            (&a.rewards, &a.costs, &a.next_obs),
            (&b.rewards, &b.costs, &b.next_obs)
        );
        assert!(a.steps.iter().all(|&m| m == 1));
        assert_eq!(
            a.bootstrap(0.99),
            a.terminated
                .iter()
                .map(|t| 0.99f32 * (1.0 - t))
                .collect::<Vec<_>>()
        );
        // Capacity 6 keeps slots of steps 2..=4 only; windows still end where their episode
        // ends, and the newest step sums nothing after it.
        let ring = n_step_buffer(3, 6);
        let mut mb = Minibatch::default();
        ring.sample(200, &mut ChaCha8Rng::seed_from_u64(3), &mut mb);
        for row in 0..mb.len {
            let obs_t = mb.obs[row * 2] as usize;
            let inst = mb.obs[row * 2 + 1] as usize;
            let expect_m = match (inst, obs_t) {
                (0, 2) | (0, 4) | (1, 3) | (1, 4) => 1,
                (0, 3) | (1, 2) => 2,
                other => panic!("slot of step {other:?} should have been overwritten"),
            };
            assert_eq!(mb.steps[row], expect_m, "instance {inst} step {obs_t}");
        }
    }

    #[test]
    fn rewards_enter_scaled_and_her_rescales_what_it_recomputes() {
        let mut buf = ReplayBuffer::new(4, 2, 1, 1);
        buf.reward_scale = 0.001;
        let mut b = batch(1);
        b.rewards = vec![1000.0];
        buf.push_step(&[0.0, 0.0], &[0.0], &b);
        assert_eq!(buf.rewards, [1.0]);
        let (goals, mut env, her) = goal_buffer();
        let mut scaled = goals;
        scaled.reward_scale = 0.5;
        let mut mb = Minibatch::default();
        let mut s = Sampler::Her {
            buffer: &scaled,
            her: &her,
            env: &mut env,
        };
        s.sample(400, &mut ChaCha8Rng::seed_from_u64(9), &mut mb)
            .unwrap();
        assert!(mb.relabelled > 0);
        // compute_reward's 0 / −1, halved.
        assert!(mb.rewards.iter().all(|r| [0.0, -0.5, -1.0].contains(r)));
        assert!(mb.rewards.contains(&-0.5));
    }

    #[test]
    fn bytes_per_transition_of_the_documented_envs() {
        let reg = hardline_envs::Registry::builtin();
        let bytes = |id: &str| {
            let env = reg.make(id, &serde_json::Value::Null).unwrap();
            ReplayBuffer::for_spec(1, env.spec()).bytes_per_transition()
        };
        assert_eq!(bytes("hazard-point-v0"), 298);
        assert_eq!(bytes("pendulum-v1"), 42);
        assert_eq!(bytes("bitflip-v0"), 306);
    }

    #[test]
    fn a_full_buffer_overwrites_the_oldest() {
        let mut buf = ReplayBuffer::new(3, 1, 1, 0);
        for k in 0..5 {
            let x = k as f32;
            buf.push(&[x], &[x], x, &[], &[x + 0.5], false, false);
        }
        assert_eq!(buf.len(), 3);
        // 0 and 1 were overwritten by 3 and 4: slots hold 3, 4, 2.
        assert_eq!(buf.rewards, [3.0, 4.0, 2.0]);
        assert_eq!(buf.next_obs, [3.5, 4.5, 2.5]);
        let mut mb = Minibatch::default();
        buf.sample(64, &mut ChaCha8Rng::seed_from_u64(1), &mut mb);
        assert!(mb.rewards.iter().all(|r| [2.0, 3.0, 4.0].contains(r)));
        assert!(mb.obs.iter().zip(&mb.next_obs).all(|(o, n)| n - o == 0.5));
    }

    #[test]
    fn sampling_is_seeded_and_uniform() {
        let mut buf = ReplayBuffer::new(100, 1, 1, 1);
        for k in 0..10 {
            let x = k as f32;
            buf.push(&[x], &[0.0], x, &[0.0], &[x], false, false);
        }
        let (mut a, mut b) = (Minibatch::default(), Minibatch::default());
        buf.sample(20_000, &mut ChaCha8Rng::seed_from_u64(7), &mut a);
        buf.sample(20_000, &mut ChaCha8Rng::seed_from_u64(7), &mut b);
        assert_eq!(a.rewards, b.rewards);
        let mut counts = [0usize; 10];
        for r in &a.rewards {
            counts[*r as usize] += 1;
        }
        // 2,000 expected per value; 5 σ ≈ 212.
        for c in counts {
            assert!((c as i64 - 2000).abs() < 212, "{counts:?}");
        }
        // Reused buffers keep their allocation.
        let cap = a.obs.capacity();
        buf.sample(100, &mut ChaCha8Rng::seed_from_u64(8), &mut a);
        assert_eq!(a.obs.capacity(), cap);
        assert_eq!(a.len, 100);
    }

    /// A bitflip-v0 (4 bits) buffer of 3 instances whose episodes end at different steps;
    /// every row encodes (instance, episode, step) in its observation part and the next
    /// step in its achieved goal, so a relabelled goal names where it came from.
    fn goal_buffer() -> (ReplayBuffer, hardline_envs::LocalVecEnv, Her) {
        goal_buffer_with(HerStrategy::Future)
    }

    fn goal_buffer_with(strategy: HerStrategy) -> (ReplayBuffer, hardline_envs::LocalVecEnv, Her) {
        let reg = hardline_envs::Registry::builtin();
        let cfg = serde_json::json!({"n_bits": 4, "max_steps": 50});
        let env =
            hardline_envs::LocalVecEnv::new(vec![reg.make("bitflip-v0", &cfg).unwrap()]).unwrap();
        let spec = env.spec().clone();
        let her_cfg = HerConfig {
            strategy,
            n_sampled_goal: 4,
        };
        let her = Her::new(&her_cfg, &spec, 3).unwrap().unwrap();
        let mut buf = ReplayBuffer::for_spec(10_000, &spec);
        let lengths = [3u32, 5, 7];
        let (mut t, mut episode) = ([0u32; 3], [0u32; 3]);
        let o = spec.obs_dim();
        for _ in 0..60 {
            let mut obs = vec![0.0f32; 3 * o];
            let mut b = Batch {
                num_envs: 3,
                obs_dim: o,
                num_costs: 0,
                num_info: 0,
                obs: vec![0.0; 3 * o],
                rewards: vec![-1.0; 3],
                costs: vec![],
                terminated: vec![false; 3],
                truncated: vec![false; 3],
                info: vec![],
                has_final: vec![false; 3],
                final_obs: vec![0.0; 3 * o],
                final_info: vec![],
                lost: vec![false; 3],
            };
            for i in 0..3 {
                let id = |step: u32| [i as f32, episode[i] as f32, step as f32, 0.0];
                let row = &mut obs[i * o..(i + 1) * o];
                row[her.layout.observation.clone()].copy_from_slice(&id(t[i]));
                row[her.layout.achieved_goal.clone()].copy_from_slice(&id(t[i]));
                row[her.layout.desired_goal.clone()].copy_from_slice(&[9.0; 4]);
                let next = &mut b.obs[i * o..(i + 1) * o];
                next[her.layout.achieved_goal.clone()].copy_from_slice(&id(t[i] + 1));
                next[her.layout.desired_goal.clone()].copy_from_slice(&[9.0; 4]);
                t[i] += 1;
                if t[i] == lengths[i] {
                    // Truncated: the next obs travels as final_obs.
                    b.truncated[i] = true;
                    b.has_final[i] = true;
                    let next = b.obs[i * o..(i + 1) * o].to_vec();
                    b.final_obs[i * o..(i + 1) * o].copy_from_slice(&next);
                    (t[i], episode[i]) = (0, episode[i] + 1);
                }
            }
            buf.push_step(&obs, &[0.0; 3], &b);
        }
        (buf, env, her)
    }

    #[test]
    fn future_relabelling_takes_goals_of_the_same_episode_at_or_after_t() {
        let (buf, mut env, her) = goal_buffer();
        let mut mb = Minibatch::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut relabelled, mut rows, mut same_step) = (0, 0, 0);
        let l = her.layout.clone();
        let o = buf.obs_dim;
        for _ in 0..100 {
            let mut s = Sampler::Her {
                buffer: &buf,
                her: &her,
                env: &mut env,
            };
            s.sample(200, &mut rng, &mut mb).unwrap();
            rows += mb.len;
            for row in 0..mb.len {
                let obs = &mb.obs[row * o..(row + 1) * o];
                let next = &mb.next_obs[row * o..(row + 1) * o];
                let goal = &obs[l.desired_goal.clone()];
                assert_eq!(
                    goal,
                    &next[l.desired_goal.clone()],
                    "obs and next obs agree"
                );
                if goal == [9.0; 4] {
                    assert_eq!(mb.rewards[row], -1.0, "kept rows keep their reward");
                    continue;
                }
                relabelled += 1;
                let me = &obs[l.observation.clone()];
                // The goal is the achieved goal after step t' of the same instance and episode.
                assert_eq!((goal[0], goal[1]), (me[0], me[1]), "same episode");
                assert!(
                    goal[2] - 1.0 >= me[2],
                    "t' = {} ≥ t = {}",
                    goal[2] - 1.0,
                    me[2]
                );
                let lengths = [3.0, 5.0, 7.0];
                assert!(goal[2] <= lengths[me[0] as usize], "inside the episode");
                // Its reward is the env's compute_reward of (next achieved, goal).
                let mut want = [0.0];
                env.compute_reward(&next[l.achieved_goal.clone()], goal, &mut want)
                    .unwrap();
                assert_eq!(mb.rewards[row], want[0]);
                same_step += usize::from(goal[2] - 1.0 == me[2]);
            }
            assert_eq!(
                mb.relabelled,
                mb.len
                    - (0..mb.len)
                        .filter(|&r| mb.obs[r * o..(r + 1) * o][l.desired_goal.clone()] == [9.0; 4])
                        .count()
            );
        }
        // 0.8 of the rows of ended episodes; the running one's 4 of 180 are never relabelled.
        let share = relabelled as f64 / rows as f64;
        let ended = 1.0 - 4.0 / 180.0;
        assert!(
            (share - 0.8 * ended).abs() < 0.02,
            "relabelled share {share}"
        );
        assert!(
            same_step > 0,
            "t' = t is possible (SB3's future is inclusive)"
        );
    }

    /// `episode` draws t' from the whole episode: goals come from the same instance and
    /// episode, before t as well as after, and every relabelled reward is the env's.
    #[test]
    fn episode_relabelling_takes_goals_of_the_same_episode_before_and_after_t() {
        let (buf, mut env, her) = goal_buffer_with(HerStrategy::Episode);
        let mut mb = Minibatch::default();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let l = her.layout.clone();
        let o = buf.obs_dim;
        let (mut before, mut after) = (0, 0);
        for _ in 0..50 {
            let mut s = Sampler::Her {
                buffer: &buf,
                her: &her,
                env: &mut env,
            };
            s.sample(200, &mut rng, &mut mb).unwrap();
            for row in 0..mb.len {
                let obs = &mb.obs[row * o..(row + 1) * o];
                let next = &mb.next_obs[row * o..(row + 1) * o];
                let goal = &obs[l.desired_goal.clone()];
                if goal == [9.0; 4] {
                    continue;
                }
                let me = &obs[l.observation.clone()];
                assert_eq!((goal[0], goal[1]), (me[0], me[1]), "same episode");
                let lengths = [3.0, 5.0, 7.0];
                assert!(goal[2] >= 1.0 && goal[2] <= lengths[me[0] as usize]);
                before += usize::from(goal[2] - 1.0 < me[2]);
                after += usize::from(goal[2] - 1.0 >= me[2]);
                let mut want = [0.0];
                env.compute_reward(&next[l.achieved_goal.clone()], goal, &mut want)
                    .unwrap();
                assert_eq!(mb.rewards[row], want[0]);
            }
        }
        assert!(
            before > 100 && after > 100,
            "before {before}, after {after}"
        );
    }
}
