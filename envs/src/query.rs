//! Questions a [`VecEnv`]'s instances answer without moving: their snapshots and what an
//! action would cost from a snapshot. Learners that look ahead (PG-penalty's line search, the
//! braking baseline, shields) need them; [`LocalVecEnv`] answers in process, the client's
//! `RemoteVecEnv` over the protocol's `Snapshot` and batched `Cost` calls.

use crate::{EnvError, LocalVecEnv, RolloutOutcome, RolloutPlan, VecEnv};

/// A [`VecEnv`] whose instances can be snapshotted and asked what an action would cost at a
/// snapshot. Every method leaves every instance as it was.
pub trait QueryVecEnv: VecEnv {
    /// The current state of every instance, in order (the bytes `Env::snapshot` gives).
    fn snapshots(&mut self) -> Result<Vec<Vec<u8>>, EnvError>;

    /// For each `snapshots[k]`, the costs and the info that action row `k` of `actions`
    /// would give from that state: `costs` and `infos` receive one row of cost channels and of
    /// info values per snapshot. Remote envs answer the whole batch in a few calls.
    fn cost_at_many(
        &mut self,
        snapshots: &[Vec<u8>],
        actions: &[f32],
        costs: &mut [f32],
        infos: &mut [f32],
    ) -> Result<(), EnvError>;

    /// [`QueryVecEnv::cost_at_many`] for one snapshot.
    fn cost_at(
        &mut self,
        snapshot: &[u8],
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<(), EnvError> {
        self.cost_at_many(&[snapshot.to_vec()], action, costs, info)
    }

    /// For every instance `i`, `plans[i]`'s [`Env::rollout`](crate::Env::rollout) from its
    /// live state into `outs[i]` (one plan and one outcome per instance); an instance whose
    /// plan is [`RolloutPlan::SKIP`] is not asked and its outcome is emptied. Remote envs
    /// answer in one call per plan shape; nothing moves.
    fn rollout_each(
        &mut self,
        plans: &[RolloutPlan<'_>],
        outs: &mut [RolloutOutcome],
    ) -> Result<(), EnvError>;

    /// `plan`'s rollout from `snapshot` (a state of this env taken by `snapshots`).
    fn rollout_at(
        &mut self,
        snapshot: &[u8],
        plan: &RolloutPlan<'_>,
        out: &mut RolloutOutcome,
    ) -> Result<(), EnvError>;

    /// [`Env::compute_reward`](crate::Env::compute_reward) of the instances' env (every
    /// instance has the same config, so any answers): one reward per goal row, for HER.
    /// Non-goal envs refuse.
    fn compute_reward(
        &mut self,
        achieved: &[f32],
        desired: &[f32],
        out: &mut [f32],
    ) -> Result<(), EnvError>;
}

/// Refuses plan and outcome lists that do not hold one entry per instance.
pub fn check_each(num_envs: usize, plans: usize, outs: usize) -> Result<(), EnvError> {
    if plans != num_envs || outs != num_envs {
        return Err(EnvError::InvalidArgument(format!(
            "rollout_each needs one plan and one outcome per instance ({num_envs}); got {plans} \
             plans and {outs} outcomes"
        )));
    }
    Ok(())
}

/// The widths of one row of actions, costs and infos for `rows` rows, refusing buffers that
/// do not split into `rows` equal rows.
pub(crate) fn row_widths(
    rows: usize,
    actions: &[f32],
    costs: &[f32],
    infos: &[f32],
) -> Result<(usize, usize, usize), EnvError> {
    let m = rows.max(1);
    if actions.len() % m != 0 || costs.len() % m != 0 || infos.len() % m != 0 {
        return Err(EnvError::InvalidArgument(format!(
            "{rows} snapshots need buffers of {rows} equal rows; got {} action, {} cost and {} info values",
            actions.len(),
            costs.len(),
            infos.len()
        )));
    }
    Ok((actions.len() / m, costs.len() / m, infos.len() / m))
}

impl QueryVecEnv for LocalVecEnv {
    fn snapshots(&mut self) -> Result<Vec<Vec<u8>>, EnvError> {
        Ok(self.envs_mut().iter().map(|e| e.snapshot()).collect())
    }

    fn compute_reward(
        &mut self,
        achieved: &[f32],
        desired: &[f32],
        out: &mut [f32],
    ) -> Result<(), EnvError> {
        self.envs_mut()[0].compute_reward(achieved, desired, out)
    }

    fn cost_at_many(
        &mut self,
        snapshots: &[Vec<u8>],
        actions: &[f32],
        costs: &mut [f32],
        infos: &mut [f32],
    ) -> Result<(), EnvError> {
        let (a, c, i) = row_widths(snapshots.len(), actions, costs, infos)?;
        // Instance 0 answers for every snapshot and is put back as it was.
        let env = &mut self.envs_mut()[0];
        let keep = env.snapshot();
        let mut result = Ok(());
        for (k, snapshot) in snapshots.iter().enumerate() {
            result = env.restore(snapshot).and_then(|()| {
                env.cost(
                    &actions[k * a..(k + 1) * a],
                    &mut costs[k * c..(k + 1) * c],
                    &mut infos[k * i..(k + 1) * i],
                )
            });
            if result.is_err() {
                break;
            }
        }
        env.restore(&keep)?;
        result
    }

    fn rollout_each(
        &mut self,
        plans: &[RolloutPlan<'_>],
        outs: &mut [RolloutOutcome],
    ) -> Result<(), EnvError> {
        check_each(self.num_envs(), plans.len(), outs.len())?;
        for ((env, plan), out) in self.envs_mut().iter_mut().zip(plans).zip(outs) {
            if plan.is_skip() {
                out.clear();
            } else {
                env.rollout(plan, out)?;
            }
        }
        Ok(())
    }

    fn rollout_at(
        &mut self,
        snapshot: &[u8],
        plan: &RolloutPlan<'_>,
        out: &mut RolloutOutcome,
    ) -> Result<(), EnvError> {
        // Instance 0 answers and is put back as it was.
        let env = &mut self.envs_mut()[0];
        let keep = env.snapshot();
        let result = env.restore(snapshot).and_then(|()| env.rollout(plan, out));
        env.restore(&keep)?;
        result
    }
}
