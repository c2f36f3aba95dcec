use crate::{Env, EnvError, EnvOutput, EnvSpec};

/// The seed instance `index` of a batch seeded `seed` is reset with, as Gymnasium's vector envs
/// do (`seed + index`): resetting a single instance with this seed reproduces that member.
pub fn instance_seed(seed: u64, index: usize) -> u64 {
    seed.wrapping_add(index as u64)
}

/// Refuses a batch of actions that is not `num_envs` rows of `spec`'s action space, naming the
/// first bad instance: what a VecEnv made of parts checks before any part moves, so that a
/// refusal changes nothing.
pub fn check_actions(spec: &EnvSpec, num_envs: usize, actions: &[f32]) -> Result<(), EnvError> {
    let a = spec.action_dim();
    if actions.len() != a * num_envs {
        return Err(EnvError::InvalidAction(format!(
            "expected {} values, got {}",
            a * num_envs,
            actions.len()
        )));
    }
    for (i, row) in actions.chunks_exact(a.max(1)).enumerate() {
        spec.action_space
            .check_action(row)
            .map_err(|e| EnvError::InvalidAction(format!("instance {i}: {e}")))?;
    }
    Ok(())
}

/// Caller-owned results of one batched reset or step, as a struct of arrays.
///
/// Row `i` of each array belongs to instance `i`. Same-step autoreset, as in Gymnasium ≥ 1.0:
/// when instance `i` ends an episode, `has_final[i]` is set, `final_obs`/`final_info` row `i`
/// hold the last observation and info of the ended episode, and `obs`/`info` row `i` already
/// hold the first observation and info of the next one. `rewards`, `costs`, `terminated` and
/// `truncated` always describe the transition that was just taken.
///
/// `lost[i]` says that instance `i` was lost with its server before this step ran (set only by
/// a VecEnv that fails over, `hardline_client::FailoverVecEnv`): its episode ended without
/// an outcome. The row is then shaped as a truncation at the state the lost step started from
/// — `has_final` and `truncated` set, `final_obs`/`final_info` the previous step's observation
/// and info, reward and costs 0 — and `obs`/`info` are the first of a new episode on the
/// instance that replaced it. A consumer that ignores `lost` therefore bootstraps the step
/// from its own start; one that reads it counts the episode as lost, not finished, and keeps
/// no transition for the step that never ran.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub num_envs: usize,
    pub obs_dim: usize,
    pub num_costs: usize,
    pub num_info: usize,
    pub obs: Vec<f32>,
    pub rewards: Vec<f32>,
    pub costs: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub info: Vec<f32>,
    pub has_final: Vec<bool>,
    pub final_obs: Vec<f32>,
    pub final_info: Vec<f32>,
    pub lost: Vec<bool>,
}

impl Batch {
    /// Buffers sized for `num_envs` instances of `spec`; reuse them for every step.
    pub fn new(spec: &EnvSpec, num_envs: usize) -> Self {
        let (o, c, k) = (spec.obs_dim(), spec.num_costs(), spec.num_info());
        Self {
            num_envs,
            obs_dim: o,
            num_costs: c,
            num_info: k,
            obs: vec![0.0; num_envs * o],
            rewards: vec![0.0; num_envs],
            costs: vec![0.0; num_envs * c],
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            info: vec![0.0; num_envs * k],
            has_final: vec![false; num_envs],
            final_obs: vec![0.0; num_envs * o],
            final_info: vec![0.0; num_envs * k],
            lost: vec![false; num_envs],
        }
    }

    pub fn obs_row(&self, i: usize) -> &[f32] {
        &self.obs[i * self.obs_dim..(i + 1) * self.obs_dim]
    }
    pub fn costs_row(&self, i: usize) -> &[f32] {
        &self.costs[i * self.num_costs..(i + 1) * self.num_costs]
    }
    pub fn info_row(&self, i: usize) -> &[f32] {
        &self.info[i * self.num_info..(i + 1) * self.num_info]
    }
    pub fn final_obs_row(&self, i: usize) -> &[f32] {
        &self.final_obs[i * self.obs_dim..(i + 1) * self.obs_dim]
    }
    pub fn final_info_row(&self, i: usize) -> &[f32] {
        &self.final_info[i * self.num_info..(i + 1) * self.num_info]
    }

    fn check_shape(&self, spec: &EnvSpec, num_envs: usize) -> Result<(), EnvError> {
        let fits = self.num_envs == num_envs
            && self.obs_dim == spec.obs_dim()
            && self.num_costs == spec.num_costs()
            && self.num_info == spec.num_info();
        if fits {
            Ok(())
        } else {
            Err(EnvError::InvalidArgument(format!(
                "batch was built for {} instances of another spec; use Batch::new(spec, {num_envs})",
                self.num_envs
            )))
        }
    }

    /// The output slices of instance `i` (current rows).
    fn row_mut(&mut self, i: usize) -> EnvOutput<'_> {
        let (o, c, k) = (self.obs_dim, self.num_costs, self.num_info);
        EnvOutput {
            obs: &mut self.obs[i * o..(i + 1) * o],
            costs: &mut self.costs[i * c..(i + 1) * c],
            info: &mut self.info[i * k..(i + 1) * k],
        }
    }
}

/// N instances of one env, stepped together. The learners see only this trait, so the same
/// training code runs on in-process instances and on remote ones.
pub trait VecEnv {
    fn spec(&self) -> &EnvSpec;
    fn num_envs(&self) -> usize;
    /// Resets every instance; `Some(seed)` seeds instance `i` with [`instance_seed`]`(seed, i)`.
    fn reset(&mut self, seed: Option<u64>, out: &mut Batch) -> Result<(), EnvError>;
    /// Steps every instance with its row of `actions` (`num_envs × action_dim`, row-major).
    /// Every action and every instance's readiness is checked before any instance moves, so
    /// an error changes nothing.
    fn step(&mut self, actions: &[f32], out: &mut Batch) -> Result<(), EnvError>;
}

/// In-process [`VecEnv`] over boxed instances.
pub struct LocalVecEnv {
    envs: Vec<Box<dyn Env>>,
    spec: EnvSpec,
    started: bool,
    reset_costs: Vec<f32>,
}

impl LocalVecEnv {
    /// Wraps instances that share one spec (build them from the same id and config).
    pub fn new(envs: Vec<Box<dyn Env>>) -> Result<Self, EnvError> {
        let first = envs.first().ok_or_else(|| {
            EnvError::InvalidArgument("a VecEnv needs at least one instance".into())
        })?;
        let spec = first.spec().clone();
        if envs.iter().any(|e| *e.spec() != spec) {
            return Err(EnvError::InvalidArgument(
                "instances of a VecEnv must share one spec".into(),
            ));
        }
        let reset_costs = vec![0.0; spec.num_costs()];
        Ok(Self {
            envs,
            spec,
            started: false,
            reset_costs,
        })
    }

    /// The instances, for calls a batch does not cover (cost, snapshot, render).
    pub fn envs_mut(&mut self) -> &mut [Box<dyn Env>] {
        &mut self.envs
    }
}

impl VecEnv for LocalVecEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    fn reset(&mut self, seed: Option<u64>, out: &mut Batch) -> Result<(), EnvError> {
        out.check_shape(&self.spec, self.envs.len())?;
        for (i, env) in self.envs.iter_mut().enumerate() {
            env.reset(seed.map(|s| instance_seed(s, i)), out.row_mut(i))?;
        }
        out.rewards.fill(0.0);
        out.terminated.fill(false);
        out.truncated.fill(false);
        out.has_final.fill(false);
        self.started = true;
        Ok(())
    }

    fn step(&mut self, actions: &[f32], out: &mut Batch) -> Result<(), EnvError> {
        out.check_shape(&self.spec, self.envs.len())?;
        if !self.started {
            return Err(EnvError::NeedsReset);
        }
        let a = self.spec.action_dim();
        if actions.len() != a * self.envs.len() {
            return Err(EnvError::InvalidAction(format!(
                "expected {} values ({} instances × {a}), got {}",
                a * self.envs.len(),
                self.envs.len(),
                actions.len()
            )));
        }
        for (i, row) in actions.chunks_exact(a).enumerate() {
            self.spec
                .action_space
                .check_action(row)
                .map_err(|e| EnvError::InvalidAction(format!("instance {i}: {e}")))?;
        }
        // Same-step autoreset keeps every instance running, but one can be restored to a
        // state that needs a reset: refuse before instance 0 moves, not when reaching it.
        if self.envs.iter().any(|e| e.needs_reset()) {
            return Err(EnvError::NeedsReset);
        }
        let (o, k) = (out.obs_dim, out.num_info);
        for (i, (env, action)) in self
            .envs
            .iter_mut()
            .zip(actions.chunks_exact(a))
            .enumerate()
        {
            let r = env.step(action, out.row_mut(i))?;
            out.rewards[i] = r.reward;
            out.terminated[i] = r.terminated;
            out.truncated[i] = r.truncated;
            out.has_final[i] = r.done();
            if r.done() {
                out.final_obs[i * o..(i + 1) * o].copy_from_slice(&out.obs[i * o..(i + 1) * o]);
                out.final_info[i * k..(i + 1) * k].copy_from_slice(&out.info[i * k..(i + 1) * k]);
                // The costs row keeps the final transition's costs; reset's zeroed costs go
                // to scratch.
                let info = &mut out.info[i * k..(i + 1) * k];
                let obs = &mut out.obs[i * o..(i + 1) * o];
                env.reset(
                    None,
                    EnvOutput {
                        obs,
                        costs: &mut self.reset_costs,
                        info,
                    },
                )?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Registry;
    use serde_json::Value;

    fn vec_env(id: &str, n: usize) -> LocalVecEnv {
        let registry = Registry::builtin();
        let envs = (0..n)
            .map(|_| registry.make(id, &Value::Null).unwrap())
            .collect();
        LocalVecEnv::new(envs).unwrap()
    }

    /// Issue #14: an instance restored to a state that needs a reset must make the whole step
    /// refuse before any instance moves (the protocol promises a refused call changes nothing).
    #[test]
    fn a_step_refused_for_one_instance_moves_none() {
        for id in ["cartpole-v1", "highway-fast-v0", "act-v0"] {
            let mut v = vec_env(id, 2);
            let unstarted = v.envs_mut()[1].snapshot();
            let mut batch = Batch::new(v.spec(), 2);
            v.reset(Some(7), &mut batch).unwrap();
            v.envs_mut()[1].restore(&unstarted).unwrap();
            let before = v.envs_mut()[0].snapshot();
            let actions = vec![0.0; 2 * v.spec().action_dim()];
            assert!(
                matches!(v.step(&actions, &mut batch), Err(EnvError::NeedsReset)),
                "{id}: the step is refused"
            );
            assert_eq!(
                v.envs_mut()[0].snapshot(),
                before,
                "{id}: instance 0 did not move"
            );
        }
    }
}
