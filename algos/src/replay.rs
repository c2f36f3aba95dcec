//! Off-policy experience: the replay buffer, and the collector step that fills it.
//!
//! [`ReplayBuffer`] is a struct of arrays of `f32` with a fixed capacity, written as a ring
//! (the oldest transition is overwritten once it is full). Termination and truncation are kept
//! apart: a truncated transition bootstraps from its next observation, a terminated one does
//! not, and only `terminated` enters the TD target's (1 − done). With Gymnasium's same-step
//! autoreset the next observation of an ended episode is the step's `final_obs`, not the
//! `obs` row (which already belongs to the next episode).
//!
//! Memory: each transition takes `4·(2·obs_dim + act_dim + 1 + num_costs) + 2` bytes
//! ([`ReplayBuffer::bytes_per_transition`]): observation, action, reward, every cost channel and
//! next observation as `f32`, the two end flags as one byte each. `hazard-point-v0` (obs 34,
//! action 2, 1 cost) takes 290 bytes, so OmniSafe's 10⁶-transition buffer is 290 MB;
//! `pendulum-v1` (obs 3, action 1, no cost) 34 bytes. The arrays grow to the capacity as transitions
//! arrive rather than being allocated whole up front.

use hardline_envs::{Batch, EnvSpec, QueryVecEnv, Space};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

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
    pub terminated: Vec<f32>,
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
        4 * (2 * self.obs_dim + self.act_dim + 1 + self.num_costs) + 2
    }

    /// Stores one transition, overwriting the oldest once full.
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
            self.len += 1;
            return;
        }
        let k = self.head;
        let (o, a, c) = (self.obs_dim, self.act_dim, self.num_costs);
        self.obs[k * o..(k + 1) * o].copy_from_slice(obs);
        self.actions[k * a..(k + 1) * a].copy_from_slice(action);
        self.rewards[k] = reward;
        self.costs[k * c..(k + 1) * c].copy_from_slice(costs);
        self.next_obs[k * o..(k + 1) * o].copy_from_slice(next_obs);
        self.terminated[k] = terminated;
        self.truncated[k] = truncated;
        self.head = (self.head + 1) % self.capacity;
    }

    /// Stores the transitions of one batched step: `obs` and `actions` are what every
    /// instance saw and did, `b` what the step returned. An instance that ended its episode
    /// (`has_final`) gets the ended episode's `final_obs` as its next observation.
    pub fn push_step(&mut self, obs: &[f32], actions: &[f32], b: &Batch) {
        let (o, a) = (self.obs_dim, self.act_dim);
        for i in 0..b.num_envs {
            let next = if b.has_final[i] {
                b.final_obs_row(i)
            } else {
                b.obs_row(i)
            };
            self.push(
                &obs[i * o..(i + 1) * o],
                &actions[i * a..(i + 1) * a],
                b.rewards[i],
                b.costs_row(i),
                next,
                b.terminated[i],
                b.truncated[i],
            );
        }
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
    /// buffers (no allocation once they have grown to `n` rows).
    pub fn sample(&self, n: usize, rng: &mut ChaCha8Rng, out: &mut Minibatch) {
        assert!(!self.is_empty(), "sampling an empty replay buffer");
        let (o, a, c) = (self.obs_dim, self.act_dim, self.num_costs);
        out.len = n;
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
            let k = rng.random_range(0..self.len);
            out.obs.extend_from_slice(&self.obs[k * o..(k + 1) * o]);
            out.actions
                .extend_from_slice(&self.actions[k * a..(k + 1) * a]);
            out.rewards.push(self.rewards[k]);
            out.costs.extend_from_slice(&self.costs[k * c..(k + 1) * c]);
            out.next_obs
                .extend_from_slice(&self.next_obs[k * o..(k + 1) * o]);
            out.terminated.push(f32::from(u8::from(self.terminated[k])));
        }
    }
}

/// Uniform random actions in the env's action box (the warm-up's), one row per instance.
pub fn uniform_actions(
    space: &Space,
    n: usize,
    rng: &mut ChaCha8Rng,
    out: &mut Vec<f32>,
) -> Result<()> {
    let Space::Box(b) = space else {
        anyhow::bail!("off-policy algorithms need a Box action space, got {space:?}");
    };
    out.clear();
    for _ in 0..n {
        for (lo, hi) in b.low.iter().zip(&b.high) {
            let u: f32 = rng.random();
            out.push(lo + u * (hi - lo));
        }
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
        }
    }

    #[test]
    fn an_ended_episode_stores_final_obs_and_truncation_is_not_termination() {
        let mut buf = ReplayBuffer::new(10, 2, 1, 1);
        assert_eq!(buf.bytes_per_transition(), 4 * (4 + 1 + 1 + 1) + 2);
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

    #[test]
    fn bytes_per_transition_of_the_documented_envs() {
        let reg = hardline_envs::Registry::builtin();
        let bytes = |id: &str| {
            let env = reg.make(id, &serde_json::Value::Null).unwrap();
            ReplayBuffer::for_spec(1, env.spec()).bytes_per_transition()
        };
        assert_eq!(bytes("hazard-point-v0"), 290);
        assert_eq!(bytes("pendulum-v1"), 34);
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
}
