//! Several [`VecEnv`]s (e.g. one per env-server) behind one: instance `i` of the whole is
//! instance `i − offset` of the part that holds it.

use crate::query::row_widths;
use crate::{Batch, EnvError, EnvSpec, QueryVecEnv, RolloutOutcome, RolloutPlan, VecEnv};

/// Parts that share one spec, stepped as one [`VecEnv`] (and queried as one
/// [`QueryVecEnv`]: snapshots in order, costs at snapshots answered by the first part).
pub struct ConcatVecEnv {
    parts: Vec<Box<dyn QueryVecEnv>>,
    batches: Vec<Batch>,
    spec: EnvSpec,
    num_envs: usize,
}

impl ConcatVecEnv {
    /// Parts must share one spec.
    pub fn new(parts: Vec<Box<dyn QueryVecEnv>>) -> Result<Self, EnvError> {
        let first = parts
            .first()
            .ok_or_else(|| EnvError::InvalidArgument("no VecEnv to concatenate".into()))?;
        let spec = first.spec().clone();
        if parts.iter().any(|p| *p.spec() != spec) {
            return Err(EnvError::InvalidArgument(
                "concatenated VecEnvs must share one spec".into(),
            ));
        }
        let batches = parts
            .iter()
            .map(|p| Batch::new(&spec, p.num_envs()))
            .collect();
        let num_envs = parts.iter().map(|p| p.num_envs()).sum();
        Ok(Self {
            parts,
            batches,
            spec,
            num_envs,
        })
    }

    /// Copies the parts' batches into `out`, in order.
    fn gather(&self, out: &mut Batch) {
        let (o, c, k) = (out.obs_dim, out.num_costs, out.num_info);
        let mut at = 0;
        for b in &self.batches {
            let n = b.num_envs;
            let rows = at..at + n;
            out.obs[rows.start * o..rows.end * o].copy_from_slice(&b.obs);
            out.final_obs[rows.start * o..rows.end * o].copy_from_slice(&b.final_obs);
            out.costs[rows.start * c..rows.end * c].copy_from_slice(&b.costs);
            out.info[rows.start * k..rows.end * k].copy_from_slice(&b.info);
            out.final_info[rows.start * k..rows.end * k].copy_from_slice(&b.final_info);
            out.rewards[rows.clone()].copy_from_slice(&b.rewards);
            out.terminated[rows.clone()].copy_from_slice(&b.terminated);
            out.truncated[rows.clone()].copy_from_slice(&b.truncated);
            out.has_final[rows].copy_from_slice(&b.has_final);
            at += n;
        }
    }

    fn check(&self, out: &Batch) -> Result<(), EnvError> {
        if out.num_envs != self.num_envs || out.obs_dim != self.spec.obs_dim() {
            return Err(EnvError::InvalidArgument(format!(
                "batch was built for {} instances; use Batch::new(spec, {})",
                out.num_envs, self.num_envs
            )));
        }
        Ok(())
    }
}

impl VecEnv for ConcatVecEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn num_envs(&self) -> usize {
        self.num_envs
    }
    fn reset(&mut self, seed: Option<u64>, out: &mut Batch) -> Result<(), EnvError> {
        self.check(out)?;
        let mut offset = 0u64;
        for (p, b) in self.parts.iter_mut().zip(&mut self.batches) {
            // Part instance j gets instance_seed(seed, offset + j), as in one big VecEnv.
            p.reset(seed.map(|s| s.wrapping_add(offset)), b)?;
            offset += p.num_envs() as u64;
        }
        self.gather(out);
        Ok(())
    }
    /// Every part checks its actions before it moves, but an error from a later part leaves
    /// the earlier parts stepped: check actions against the spec first, as the trainer does.
    fn step(&mut self, actions: &[f32], out: &mut Batch) -> Result<(), EnvError> {
        self.check(out)?;
        crate::check_actions(&self.spec, self.num_envs, actions)?;
        let a = self.spec.action_dim();
        let mut at = 0;
        for (p, b) in self.parts.iter_mut().zip(&mut self.batches) {
            let n = p.num_envs();
            p.step(&actions[at * a..(at + n) * a], b)?;
            at += n;
        }
        self.gather(out);
        Ok(())
    }
}

impl QueryVecEnv for ConcatVecEnv {
    fn snapshots(&mut self) -> Result<Vec<Vec<u8>>, EnvError> {
        let mut all = Vec::with_capacity(self.num_envs);
        for p in &mut self.parts {
            all.extend(p.snapshots()?);
        }
        Ok(all)
    }

    /// Every part has the same id and config, so the first answers.
    fn compute_reward(
        &mut self,
        achieved: &[f32],
        desired: &[f32],
        out: &mut [f32],
    ) -> Result<(), EnvError> {
        self.parts[0].compute_reward(achieved, desired, out)
    }

    /// A snapshot holds the whole state of an instance, so any part can answer for it: the
    /// first one does.
    fn cost_at_many(
        &mut self,
        snapshots: &[Vec<u8>],
        actions: &[f32],
        costs: &mut [f32],
        infos: &mut [f32],
    ) -> Result<(), EnvError> {
        row_widths(snapshots.len(), actions, costs, infos)?;
        self.parts[0].cost_at_many(snapshots, actions, costs, infos)
    }

    fn rollout_each(
        &mut self,
        plans: &[RolloutPlan<'_>],
        outs: &mut [RolloutOutcome],
    ) -> Result<(), EnvError> {
        crate::query::check_each(self.num_envs, plans.len(), outs.len())?;
        let mut at = 0;
        for p in &mut self.parts {
            let n = p.num_envs();
            p.rollout_each(&plans[at..at + n], &mut outs[at..at + n])?;
            at += n;
        }
        Ok(())
    }

    fn rollout_at(
        &mut self,
        snapshot: &[u8],
        plan: &RolloutPlan<'_>,
        out: &mut RolloutOutcome,
    ) -> Result<(), EnvError> {
        self.parts[0].rollout_at(snapshot, plan, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Registry;
    use serde_json::Value;

    #[test]
    fn two_parts_behave_as_one_vec_env() {
        let reg = Registry::builtin();
        let id = "hazard-point-v0";
        let mut whole = reg.make_vec(id, &Value::Null, 5).unwrap();
        let mut split = ConcatVecEnv::new(vec![
            Box::new(reg.make_vec(id, &Value::Null, 2).unwrap()),
            Box::new(reg.make_vec(id, &Value::Null, 3).unwrap()),
        ])
        .unwrap();
        let spec = whole.spec().clone();
        let (mut a, mut b) = (Batch::new(&spec, 5), Batch::new(&spec, 5));
        whole.reset(Some(4), &mut a).unwrap();
        split.reset(Some(4), &mut b).unwrap();
        assert_eq!(a, b);
        for t in 0..200 {
            let actions: Vec<f32> = (0..10)
                .map(|k| (((t + k) % 7) as f32 - 3.0) / 3.0)
                .collect();
            whole.step(&actions, &mut a).unwrap();
            split.step(&actions, &mut b).unwrap();
            assert_eq!(a, b, "step {t}");
        }
        assert!(split.step(&[0.0; 3], &mut b).is_err());
        // Queries answer as one VecEnv's would.
        let snaps = split.snapshots().unwrap();
        assert_eq!(snaps, whole.snapshots().unwrap());
        let nc = spec.num_costs();
        let ni = spec.num_info();
        let actions = vec![0.5f32; 5 * spec.action_dim()];
        let (mut c1, mut i1) = (vec![0.0; 5 * nc], vec![0.0; 5 * ni]);
        let (mut c2, mut i2) = (c1.clone(), i1.clone());
        whole
            .cost_at_many(&snaps, &actions, &mut c1, &mut i1)
            .unwrap();
        split
            .cost_at_many(&snaps, &actions, &mut c2, &mut i2)
            .unwrap();
        assert_eq!((c1, i1), (c2, i2));
        assert_eq!(split.snapshots().unwrap(), snaps, "queries changed nothing");
    }
}
