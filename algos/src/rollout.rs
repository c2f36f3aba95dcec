//! Collecting an epoch of experience from any [`VecEnv`] and turning it into advantages.

use hardline_envs::{Batch, EnvSpec, QueryVecEnv, VecEnv};
use rand_chacha::ChaCha8Rng;

use crate::fastnet::Policy;
use crate::gae::gae;
use crate::nets::ActorCritic;
use crate::normalize::RunningNorm;
use crate::shield::Shield;
use crate::Result;

/// Statistics of the episodes that ended during a rollout.
#[derive(Debug, Clone, Default)]
pub struct EpisodeStats {
    pub returns: Vec<f64>,
    /// `[episode][channel]`.
    pub costs: Vec<Vec<f64>>,
    pub lengths: Vec<u32>,
    pub successes: Vec<bool>,
    pub collisions: Vec<bool>,
    /// `[episode][metric]`: the final info's value of each of the spec's `task_metrics`.
    pub task: Vec<Vec<f64>>,
    /// How many of these episodes were still running when the epoch ended and are counted
    /// with what they had so far ([`Collector::close_unfinished`]).
    pub unfinished: usize,
    /// Episodes lost with their server (`Batch::lost`): not among the episodes above, and
    /// their steps (the lost step included, which the rollout holds as a truncation at its
    /// own start) in `lost_steps`.
    pub lost: usize,
    pub lost_steps: u64,
}

impl EpisodeStats {
    pub fn len(&self) -> usize {
        self.returns.len()
    }
    pub fn is_empty(&self) -> bool {
        self.returns.is_empty()
    }
    pub fn mean_return(&self) -> Option<f64> {
        mean(&self.returns)
    }
    pub fn mean_cost(&self, channel: usize) -> Option<f64> {
        mean(&self.costs.iter().map(|c| c[channel]).collect::<Vec<_>>())
    }
    /// Appends `other`'s episodes.
    pub fn extend(&mut self, other: &EpisodeStats) {
        self.returns.extend_from_slice(&other.returns);
        self.costs.extend_from_slice(&other.costs);
        self.lengths.extend_from_slice(&other.lengths);
        self.successes.extend_from_slice(&other.successes);
        self.collisions.extend_from_slice(&other.collisions);
        self.task.extend_from_slice(&other.task);
        self.unfinished += other.unfinished;
        self.lost += other.lost;
        self.lost_steps += other.lost_steps;
    }
    /// The mean of task metric `m` over the episodes (a rate for a flag metric).
    pub fn task_mean(&self, m: usize) -> Option<f64> {
        mean(&self.task.iter().map(|t| t[m]).collect::<Vec<_>>())
    }
    pub fn clear(&mut self) {
        *self = Self::default();
    }
}

/// Each task metric's info index and whether it is a flag; a key the spec's info lacks is
/// skipped (an env's own tests check that its task metrics name info keys).
pub fn task_keys(spec: &EnvSpec) -> Vec<(usize, bool)> {
    spec.task_metrics
        .iter()
        .filter_map(|m| Some((spec.info_index(&m.key)?, m.rate)))
        .collect()
}

/// An episode's task metric values from its final info (flags as 0 or 1).
pub fn task_values(keys: &[(usize, bool)], info: &[f32]) -> Vec<f64> {
    keys.iter()
        .map(|&(k, rate)| {
            let v = info[k] as f64;
            if rate {
                f64::from(u8::from(v > 0.5))
            } else {
                v
            }
        })
        .collect()
}

pub fn mean(x: &[f64]) -> Option<f64> {
    (!x.is_empty()).then(|| x.iter().sum::<f64>() / x.len() as f64)
}

/// One epoch of `T × N` transitions, stored time-major (`t * N + i`).
pub struct Rollout {
    pub n: usize,
    pub t: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub num_costs: usize,
    /// Normalised observations the policy saw, `T·N × obs_dim`.
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub logp: Vec<f32>,
    /// The sampling distributions' raw parameters (means or logits), `T·N × width`.
    pub dist: Vec<f32>,
    pub dist_width: usize,
    pub rewards: Vec<f32>,
    /// `T·N × num_costs`.
    pub costs: Vec<f32>,
    pub values: Vec<f32>,
    pub cost_values: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// V (and V_c) of the final observation, for truncated transitions only.
    pub final_values: Vec<f32>,
    pub final_cost_values: Vec<f32>,
    /// The instances' snapshots before each step (`T·N`), when asked for (PG-penalty).
    pub snapshots: Vec<Vec<u8>>,
    /// Values of the observation each instance ends the rollout on.
    pub last_values: Vec<f32>,
    pub last_cost_values: Vec<f32>,
}

/// What a rollout needs to know about the env and the running episodes; it lives across
/// epochs (the env is not reset between them).
pub struct Collector {
    pub batch: Batch,
    pub norm: Option<RunningNorm>,
    ep_return: Vec<f64>,
    ep_cost: Vec<Vec<f64>>,
    ep_len: Vec<u32>,
    success_key: Option<usize>,
    collision_key: Option<usize>,
    /// Per task metric of the spec: its info key's index and whether it is a flag.
    task_keys: Vec<(usize, bool)>,
    scratch_obs: Vec<f32>,
    actions: Vec<f32>,
    /// Multiplies the rewards the critic and the advantages see (metrics stay unscaled).
    pub reward_scale: f32,
    /// The shield between the policy and the env, when the run has one: the env steps with
    /// what it lets through. On-policy learners store the policy's own action (its
    /// log-probability is the one the ratio needs, as PPO-ISSA stores it) and see the
    /// intervention penalty in their reward; the replay buffer stores the executed action
    /// (the one whose consequence it holds).
    pub shield: Option<Shield>,
    executed: Vec<f32>,
    intervened: Vec<bool>,
    /// Steps with a positive cost, per channel, since the collector was made (training's
    /// violations, counted on every transition whether or not an episode ended).
    pub violating_steps: Vec<u64>,
}

impl Collector {
    pub fn new(spec: &EnvSpec, num_envs: usize, obs_normalize: bool) -> Self {
        let key = |k: &str| spec.info_keys.iter().position(|x| x == k);
        Self {
            batch: Batch::new(spec, num_envs),
            norm: obs_normalize.then(|| RunningNorm::new(spec.obs_dim())),
            ep_return: vec![0.0; num_envs],
            ep_cost: vec![vec![0.0; spec.num_costs()]; num_envs],
            ep_len: vec![0; num_envs],
            success_key: key("success"),
            collision_key: key("collision"),
            task_keys: task_keys(spec),
            scratch_obs: vec![],
            actions: vec![],
            reward_scale: 1.0,
            shield: None,
            executed: vec![],
            intervened: vec![],
            violating_steps: vec![0; spec.num_costs()],
        }
    }

    /// Steps `env` with `actions` — through the shield when there is one — and counts the
    /// step's violations. The executed actions are [`Collector::executed`] afterwards, and
    /// [`Collector::intervened`] says where they differ from `actions`.
    pub fn step_shielded(&mut self, env: &mut dyn QueryVecEnv, actions: &[f32]) -> Result<()> {
        match &mut self.shield {
            Some(shield) => {
                shield.filter(
                    env,
                    actions,
                    &self.batch,
                    &mut self.executed,
                    &mut self.intervened,
                )?;
                env.step(&self.executed, &mut self.batch)?;
            }
            None => {
                self.executed.clear();
                self.executed.extend_from_slice(actions);
                self.intervened.clear();
                self.intervened.resize(env.num_envs(), false);
                env.step(actions, &mut self.batch)?;
            }
        }
        let b = &self.batch;
        for (k, &c) in b.costs.iter().enumerate() {
            self.violating_steps[k % b.num_costs.max(1)] += u64::from(c > 0.0);
        }
        Ok(())
    }

    /// The actions the last step executed (the shield's where it intervened).
    pub fn executed(&self) -> &[f32] {
        &self.executed
    }

    /// Whether the shield replaced each instance's action on the last step.
    pub fn intervened(&self) -> &[bool] {
        &self.intervened
    }

    /// The reward penalty of an intervention (0 without a shield).
    fn intervention_penalty(&self) -> f32 {
        self.shield
            .as_ref()
            .map_or(0.0, |s| s.config().intervention_penalty as f32)
    }

    /// Resets every instance.
    pub fn reset(&mut self, env: &mut dyn VecEnv, seed: u64) -> Result<()> {
        env.reset(Some(seed), &mut self.batch)?;
        self.ep_return.fill(0.0);
        self.ep_cost.iter_mut().for_each(|c| c.fill(0.0));
        self.ep_len.fill(0);
        Ok(())
    }

    /// Copies `raw` observations into the scratch buffer, folds them into the running
    /// statistics when `learn`, and normalises them.
    fn normalized(&mut self, raw: &[f32], learn: bool) -> Vec<f32> {
        self.scratch_obs.clear();
        self.scratch_obs.extend_from_slice(raw);
        if let Some(norm) = &mut self.norm {
            if learn {
                norm.update(raw);
            }
            norm.apply(&mut self.scratch_obs);
        }
        self.scratch_obs.clone()
    }

    /// Adds the last step's rewards and costs to the running episodes and moves every episode
    /// that ended (`has_final`) into `stats`.
    pub fn account_episodes(&mut self, stats: &mut EpisodeStats) {
        let b = &self.batch;
        for i in 0..b.num_envs {
            self.ep_return[i] += b.rewards[i] as f64;
            for (c, v) in b.costs_row(i).iter().enumerate() {
                self.ep_cost[i][c] += *v as f64;
            }
            self.ep_len[i] += 1;
            if b.lost.get(i).copied().unwrap_or(false) {
                stats.lost += 1;
                stats.lost_steps += u64::from(self.ep_len[i]);
                self.ep_return[i] = 0.0;
                self.ep_cost[i].fill(0.0);
                self.ep_len[i] = 0;
                continue;
            }
            if b.has_final[i] {
                let info = b.final_info_row(i);
                stats.returns.push(self.ep_return[i]);
                stats.costs.push(self.ep_cost[i].clone());
                stats.lengths.push(self.ep_len[i]);
                stats
                    .successes
                    .push(self.success_key.is_some_and(|k| info[k] > 0.5));
                stats
                    .collisions
                    .push(self.collision_key.is_some_and(|k| info[k] > 0.5));
                stats.task.push(task_values(&self.task_keys, info));
                self.ep_return[i] = 0.0;
                self.ep_cost[i].fill(0.0);
                self.ep_len[i] = 0;
            }
        }
    }

    /// Counts every episode still running as if it had ended now, with the return, cost and
    /// length it has so far and its task metrics read from the latest info, and restarts its
    /// running sums — OmniSafe's accounting at an epoch's end (`OnPolicyAdapter.rollout`
    /// logs `EpRet` / `EpCost` / `EpLen` of every environment when `epoch_end` and then
    /// `_reset_log`s it), so that an epoch shorter than an episode still measures its cost.
    /// The episode goes on in the env; its rest is counted as another episode when it ends.
    pub fn close_unfinished(&mut self, stats: &mut EpisodeStats) {
        let b = &self.batch;
        for i in 0..b.num_envs {
            if self.ep_len[i] == 0 {
                continue;
            }
            let info = b.info_row(i);
            stats.returns.push(self.ep_return[i]);
            stats.costs.push(self.ep_cost[i].clone());
            stats.lengths.push(self.ep_len[i]);
            stats.successes.push(false);
            stats.collisions.push(false);
            stats.task.push(task_values(&self.task_keys, info));
            stats.unfinished += 1;
            self.ep_return[i] = 0.0;
            self.ep_cost[i].fill(0.0);
            self.ep_len[i] = 0;
        }
    }

    /// Steps `env` for `t` steps per instance with the current policy.
    pub fn collect(
        &mut self,
        env: &mut dyn QueryVecEnv,
        ac: &ActorCritic,
        t: usize,
        rng: &mut ChaCha8Rng,
        stats: &mut EpisodeStats,
        snapshots: bool,
    ) -> Result<Rollout> {
        let spec = env.spec().clone();
        let (n, o, nc) = (env.num_envs(), spec.obs_dim(), spec.num_costs());
        let act_dim = spec.action_dim();
        let mut r = Rollout {
            n,
            t,
            obs_dim: o,
            act_dim,
            num_costs: nc,
            obs: Vec::with_capacity(t * n * o),
            actions: Vec::with_capacity(t * n * act_dim),
            logp: Vec::with_capacity(t * n),
            dist: vec![],
            dist_width: 0,
            rewards: Vec::with_capacity(t * n),
            costs: Vec::with_capacity(t * n * nc),
            values: Vec::with_capacity(t * n),
            cost_values: Vec::with_capacity(t * n * nc),
            terminated: Vec::with_capacity(t * n),
            truncated: Vec::with_capacity(t * n),
            final_values: vec![0.0; t * n],
            final_cost_values: vec![0.0; t * n * nc],
            snapshots: vec![],
            last_values: vec![],
            last_cost_values: vec![],
        };
        // The networks as plain f32 (fixed for the epoch): a 16-row step costs its arithmetic.
        let mut nets = Policy::of(ac)?;
        for step in 0..t {
            if snapshots {
                r.snapshots.extend(env.snapshots()?);
            }
            let raw = self.batch.obs.clone();
            let obs = self.normalized(&raw, true);
            let (logp, dist) = nets.sample(&obs, false, rng, &mut self.actions);
            r.dist_width = dist.len() / n;
            let (v, cv) = nets.values(&obs);
            let proposed = std::mem::take(&mut self.actions);
            self.step_shielded(env, &proposed)?;
            self.actions = proposed;
            let penalty = self.intervention_penalty();
            r.obs.extend_from_slice(&obs);
            r.actions.extend_from_slice(&self.actions);
            r.logp.extend_from_slice(&logp);
            r.dist.extend_from_slice(&dist);
            r.values.extend_from_slice(&v);
            r.cost_values.extend_from_slice(&cv);
            let b = &self.batch;
            let scale = self.reward_scale;
            // PPO-ISSA's optional "cpc" shaping, −coef·max(0, φ) of the state each step
            // reached (the ended episode's final info where it ended).
            let shaping = |i: usize| {
                self.shield.as_ref().map_or(0.0, |s| {
                    s.reward_shaping(if b.has_final[i] {
                        b.final_info_row(i)
                    } else {
                        b.info_row(i)
                    })
                })
            };
            r.rewards
                .extend(b.rewards.iter().zip(&self.intervened).enumerate().map(
                    |(i, (x, &hit))| {
                        if b.lost[i] {
                            // A step that never ran (its server was lost): no reward, and
                            // the env shaped it as a truncation at its own start.
                            return 0.0;
                        }
                        (x - if hit { penalty } else { 0.0 } + shaping(i)) * scale
                    },
                ));
            r.costs.extend_from_slice(&b.costs);
            r.terminated.extend_from_slice(&b.terminated);
            r.truncated.extend_from_slice(&b.truncated);
            // Truncated instances bootstrap from the value of their final observation.
            let trunc: Vec<usize> = (0..n)
                .filter(|&i| b.has_final[i] && b.truncated[i] && !b.terminated[i])
                .collect();
            if !trunc.is_empty() {
                let mut rows: Vec<f32> = trunc
                    .iter()
                    .flat_map(|&i| b.final_obs_row(i).iter().copied())
                    .collect();
                if let Some(norm) = &self.norm {
                    norm.apply(&mut rows);
                }
                let (fv, fcv) = nets.values(&rows);
                for (k, &i) in trunc.iter().enumerate() {
                    r.final_values[step * n + i] = fv[k];
                    r.final_cost_values[(step * n + i) * nc..(step * n + i + 1) * nc]
                        .copy_from_slice(&fcv[k * nc..(k + 1) * nc]);
                }
            }
            self.account_episodes(stats);
        }
        let raw = self.batch.obs.clone();
        let obs = self.normalized(&raw, false);
        let (lv, lcv) = nets.values(&obs);
        r.last_values = lv;
        r.last_cost_values = lcv;
        Ok(r)
    }
}

/// Advantages and value targets of a rollout: the reward channel, then each cost channel.
pub struct Advantages {
    pub adv: Vec<f32>,
    pub ret: Vec<f32>,
    /// `[channel][T·N]`.
    pub cost_adv: Vec<Vec<f32>>,
    pub cost_ret: Vec<Vec<f32>>,
}

impl Rollout {
    /// The value each transition bootstraps from (see [`gae`]) for channel `value_of`.
    fn next_values(
        &self,
        values: &dyn Fn(usize) -> f32,
        finals: &dyn Fn(usize) -> f32,
        last: &dyn Fn(usize) -> f32,
    ) -> Vec<f32> {
        let (n, t) = (self.n, self.t);
        (0..t * n)
            .map(|k| {
                let (step, i) = (k / n, k % n);
                if self.terminated[k] {
                    0.0
                } else if self.truncated[k] {
                    finals(k)
                } else if step + 1 < t {
                    values((step + 1) * n + i)
                } else {
                    last(i)
                }
            })
            .collect()
    }

    /// GAE per instance for the reward and every cost channel.
    pub fn advantages(&self, gamma: f32, lam: f32, cost_gamma: f32, lam_c: f32) -> Advantages {
        let (n, t, nc) = (self.n, self.t, self.num_costs);
        let ended: Vec<bool> = (0..t * n)
            .map(|k| self.terminated[k] || self.truncated[k])
            .collect();
        let per_instance = |rew: &dyn Fn(usize) -> f32,
                            val: &dyn Fn(usize) -> f32,
                            next: &[f32],
                            g: f32,
                            l: f32| {
            let mut adv = vec![0.0; t * n];
            let mut ret = vec![0.0; t * n];
            for i in 0..n {
                let idx: Vec<usize> = (0..t).map(|s| s * n + i).collect();
                let r: Vec<f32> = idx.iter().map(|&k| rew(k)).collect();
                let v: Vec<f32> = idx.iter().map(|&k| val(k)).collect();
                let nv: Vec<f32> = idx.iter().map(|&k| next[k]).collect();
                let e: Vec<bool> = idx.iter().map(|&k| ended[k]).collect();
                let (a, rt) = gae(&r, &v, &nv, &e, g, l);
                for (s, &k) in idx.iter().enumerate() {
                    adv[k] = a[s];
                    ret[k] = rt[s];
                }
            }
            (adv, ret)
        };
        let next = self.next_values(&|k| self.values[k], &|k| self.final_values[k], &|i| {
            self.last_values[i]
        });
        let (adv, ret) = per_instance(&|k| self.rewards[k], &|k| self.values[k], &next, gamma, lam);
        let mut cost_adv = vec![];
        let mut cost_ret = vec![];
        for c in 0..nc {
            let next = self.next_values(
                &|k| self.cost_values[k * nc + c],
                &|k| self.final_cost_values[k * nc + c],
                &|i| self.last_cost_values[i * nc + c],
            );
            let (a, r) = per_instance(
                &|k| self.costs[k * nc + c],
                &|k| self.cost_values[k * nc + c],
                &next,
                cost_gamma,
                lam_c,
            );
            cost_adv.push(a);
            cost_ret.push(r);
        }
        Advantages {
            adv,
            ret,
            cost_adv,
            cost_ret,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two instances, three steps: instance 0 truncates at t=0 (bootstraps from its final value)
    /// and runs on; instance 1 terminates at t=1 and its last step bootstraps from `last_values`.
    #[test]
    fn advantages_bootstrap_truncation_from_final_values() {
        let r = Rollout {
            n: 2,
            t: 3,
            obs_dim: 1,
            act_dim: 1,
            num_costs: 1,
            obs: vec![0.0; 6],
            actions: vec![0.0; 6],
            logp: vec![0.0; 6],
            dist: vec![0.0; 6],
            dist_width: 1,
            rewards: vec![1.0, 0.0, 1.0, 2.0, 1.0, 0.0],
            costs: vec![0.0, 1.0, 1.0, 0.0, 0.0, 1.0],
            values: vec![0.5, 0.0, 0.2, 0.3, 0.1, 0.4],
            cost_values: vec![0.0; 6],
            terminated: vec![false, false, false, true, false, false],
            truncated: vec![true, false, false, false, false, false],
            final_values: vec![7.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            final_cost_values: vec![3.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            snapshots: vec![],
            last_values: vec![5.0, 6.0],
            last_cost_values: vec![0.0, 2.0],
        };
        let (g, l) = (0.5f32, 1.0f32);
        let a = r.advantages(g, l, g, l);
        // Instance 0: t=0 truncated → δ = 1 + 0.5·7 − 0.5 = 4, no flow from t=1.
        assert!((a.adv[0] - 4.0).abs() < 1e-6);
        // t=1: δ = 1 + 0.5·0.1 − 0.2 = 0.85; t=2: δ = 1 + 0.5·5 − 0.1 = 3.4 → A = 0.85 + 0.5·3.4
        assert!((a.adv[4] - 3.4).abs() < 1e-6);
        assert!((a.adv[2] - (0.85 + 0.5 * 3.4)).abs() < 1e-6);
        // Instance 1: t=1 terminated → δ = 2 − 0.3 = 1.7; t=0 flows into it.
        assert!((a.adv[3] - 1.7).abs() < 1e-6);
        assert!((a.adv[1] - (0.0 + 0.5 * 0.3 - 0.0 + 0.5 * 1.7)).abs() < 1e-6);
        // t=2 of instance 1 bootstraps from last value 6.
        assert!((a.adv[5] - (0.0 + 0.5 * 6.0 - 0.4)).abs() < 1e-6);
        // Cost channel: the truncated step bootstraps from final cost value 3.
        assert!((a.cost_adv[0][0] - 1.5).abs() < 1e-6);
        assert!((a.cost_adv[0][5] - (1.0 + 0.5 * 2.0)).abs() < 1e-6);
        assert!((a.ret[0] - 4.5).abs() < 1e-6);
    }
}
