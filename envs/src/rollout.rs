//! Multi-step what-if: from an instance's state, follow each of K candidate action sequences
//! for up to H steps and report what every step would give — costs, reward, termination, info
//! — without changing the instance (RNG included), as [`Env::cost`] does for one step.
//!
//! A candidate is either H explicit actions or one first action followed by a *backup policy*
//! for H − 1 steps: a named controller the env itself computes from the state it reaches
//! (`brake` on `act-v0` and the driving ids, `stop` on `dvml-*` and `hazard-point-v0`; each
//! env lists its own in [`EnvSpec::backup_policies`]). Shields ask "does [a, backup, backup, …]
//! keep every constraint?", which is what keeps a constraint recursively.
//!
//! Every env gets [`rollout_by_restore`] (snapshot once, restore before each candidate,
//! step, restore at the end — exactly "stepping a restored copy"); envs with a cheap copy of
//! their state run the same loop on a what-if copy through [`Fork`], which allocates nothing
//! once the outcome buffers have grown to the plan's size.

use crate::{Env, EnvError, EnvOutput, EnvSpec, StepResult};

/// Most steps (candidates × horizon) one rollout may ask for. Bounds the outcome's memory at
/// `MAX_ROLLOUT_STEPS × (3 + action_dim + cost channels + info keys)` values and its work at
/// as many env steps.
pub const MAX_ROLLOUT_STEPS: usize = 1 << 16;

/// What to roll out: K candidates of H steps each.
#[derive(Debug, Clone, Copy)]
pub struct RolloutPlan<'a> {
    /// Without `backup`: `candidates × horizon × action_dim` values, candidate-major (row
    /// `k * horizon + t` is step `t` of candidate `k`). With `backup`: `candidates ×
    /// action_dim`, each candidate's first action.
    pub actions: &'a [f32],
    /// K ≥ 1.
    pub candidates: usize,
    /// H ≥ 1; K × H ≤ [`MAX_ROLLOUT_STEPS`].
    pub horizon: usize,
    /// After each first action, follow this backup policy (an index into
    /// [`EnvSpec::backup_policies`]) for the remaining H − 1 steps.
    pub backup: Option<usize>,
    /// With `backup`: also roll out the backup itself from the first step, as one more
    /// candidate (index `candidates` of the outcome) — the fallback a shield takes when no
    /// candidate is admissible, and the action it would take.
    pub include_backup: bool,
}

impl<'a> RolloutPlan<'a> {
    /// The plan that asks nothing: [`QueryVecEnv::rollout_each`](crate::QueryVecEnv::rollout_each)
    /// skips its instance and empties its outcome, so a caller that needs answers for a few
    /// instances (a shield refining only the proposals that failed) pays for those alone.
    /// A rollout of one instance ([`Env::rollout`](crate::Env::rollout)) refuses it.
    pub const SKIP: Self = RolloutPlan {
        actions: &[],
        candidates: 0,
        horizon: 0,
        backup: None,
        include_backup: false,
    };

    /// Whether this is [`RolloutPlan::SKIP`] (no candidate).
    pub fn is_skip(&self) -> bool {
        self.candidates == 0
    }

    /// The candidates the outcome holds: `candidates`, plus the backup's own one.
    pub fn outcome_candidates(&self) -> usize {
        self.candidates + usize::from(self.include_backup)
    }
}

/// What a rollout gave, step by step, in caller-owned buffers that are reused (they grow to
/// the largest plan and never shrink). Row `k * horizon + t` is step `t` of candidate `k`.
///
/// A candidate stops where its episode would end (terminated or truncated): `lengths[k]`
/// counts the steps it took, and rows past it are zero / false.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RolloutOutcome {
    pub candidates: usize,
    pub horizon: usize,
    pub action_dim: usize,
    pub num_costs: usize,
    pub num_info: usize,
    /// The action each step applied (a backup's computed action included).
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub costs: Vec<f32>,
    pub info: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// Steps candidate `k` took (≤ horizon).
    pub lengths: Vec<u32>,
}

impl RolloutOutcome {
    /// Sizes (and zeroes) the buffers for `plan` on `spec`.
    fn prepare(&mut self, spec: &EnvSpec, candidates: usize, horizon: usize) {
        let n = candidates * horizon;
        self.candidates = candidates;
        self.horizon = horizon;
        self.action_dim = spec.action_dim();
        self.num_costs = spec.num_costs();
        self.num_info = spec.num_info();
        let fill = |v: &mut Vec<f32>, len: usize| {
            v.clear();
            v.resize(len, 0.0);
        };
        fill(&mut self.actions, n * self.action_dim);
        fill(&mut self.rewards, n);
        fill(&mut self.costs, n * self.num_costs);
        fill(&mut self.info, n * self.num_info);
        self.terminated.clear();
        self.terminated.resize(n, false);
        self.truncated.clear();
        self.truncated.resize(n, false);
        self.lengths.clear();
        self.lengths.resize(candidates, 0);
    }

    /// Empties the outcome (no candidate): what a skipped instance of
    /// [`QueryVecEnv::rollout_each`](crate::QueryVecEnv::rollout_each) gets.
    pub fn clear(&mut self) {
        self.candidates = 0;
        self.horizon = 0;
        for v in [
            &mut self.actions,
            &mut self.rewards,
            &mut self.costs,
            &mut self.info,
        ] {
            v.clear();
        }
        self.terminated.clear();
        self.truncated.clear();
        self.lengths.clear();
    }

    /// Row index of step `t` of candidate `k`.
    pub fn row(&self, k: usize, t: usize) -> usize {
        k * self.horizon + t
    }

    /// The cost channels of step `t` of candidate `k`.
    pub fn costs_at(&self, k: usize, t: usize) -> &[f32] {
        let (r, c) = (self.row(k, t), self.num_costs);
        &self.costs[r * c..(r + 1) * c]
    }

    /// The info row of step `t` of candidate `k`.
    pub fn info_at(&self, k: usize, t: usize) -> &[f32] {
        let (r, i) = (self.row(k, t), self.num_info);
        &self.info[r * i..(r + 1) * i]
    }

    /// The action step `t` of candidate `k` applied.
    pub fn action_at(&self, k: usize, t: usize) -> &[f32] {
        let (r, a) = (self.row(k, t), self.action_dim);
        &self.actions[r * a..(r + 1) * a]
    }

    /// The sum over the steps candidate `k` took of the channels `channels` selects (all of
    /// them when `None`).
    pub fn total_cost(&self, k: usize, channels: Option<&[usize]>) -> f64 {
        (0..self.lengths[k] as usize)
            .map(|t| {
                let row = self.costs_at(k, t);
                match channels {
                    Some(ch) => ch.iter().map(|&c| row[c] as f64).sum::<f64>(),
                    None => row.iter().map(|&c| c as f64).sum(),
                }
            })
            .sum()
    }

    /// The undiscounted return of candidate `k` over the steps it took.
    pub fn total_reward(&self, k: usize) -> f64 {
        let r = self.row(k, 0);
        self.rewards[r..r + self.lengths[k] as usize]
            .iter()
            .map(|&x| x as f64)
            .sum()
    }
}

/// Checks `plan` against `spec` before anything runs, so a refused rollout changes nothing.
pub fn check_plan(spec: &EnvSpec, plan: &RolloutPlan<'_>) -> Result<(), EnvError> {
    let (k, h) = (plan.candidates, plan.horizon);
    if k == 0 || h == 0 || plan.outcome_candidates().saturating_mul(h) > MAX_ROLLOUT_STEPS {
        return Err(EnvError::InvalidArgument(format!(
            "a rollout needs 1 ≤ candidates, 1 ≤ horizon and (candidates + the backup's own) × \
             horizon ≤ {MAX_ROLLOUT_STEPS}; got {} × {h}",
            plan.outcome_candidates()
        )));
    }
    if plan.include_backup && plan.backup.is_none() {
        return Err(EnvError::InvalidArgument(
            "include_backup needs a backup policy to roll out".into(),
        ));
    }
    if let Some(b) = plan.backup {
        if b >= spec.backup_policies.len() {
            return Err(no_backup(spec, b));
        }
    }
    let a = spec.action_dim();
    let rows = if plan.backup.is_some() { k } else { k * h };
    if plan.actions.len() != rows * a {
        return Err(EnvError::InvalidAction(format!(
            "a rollout of {k} candidates × {h} steps{} needs {} action values ({rows} rows × \
             {a}), got {}",
            if plan.backup.is_some() {
                " with a backup"
            } else {
                ""
            },
            rows * a,
            plan.actions.len()
        )));
    }
    for (i, row) in plan.actions.chunks_exact(a.max(1)).enumerate() {
        spec.action_space
            .check_action(row)
            .map_err(|e| EnvError::InvalidAction(format!("action row {i}: {e}")))?;
    }
    Ok(())
}

/// A what-if copy of an env's state that a rollout steps.
pub(crate) trait Fork {
    fn spec(&self) -> &EnvSpec;
    /// Sets the copy to the live state (before each candidate).
    fn fork(&mut self) -> Result<(), EnvError>;
    /// One step of the copy, with the env's own transition.
    fn step_fork(
        &mut self,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<StepResult, EnvError>;
    /// Backup policy `backup`'s action at the copy's state.
    fn backup_fork(&self, backup: usize, action: &mut [f32]) -> Result<(), EnvError>;
}

/// The rollout loop every env shares: checks, then each candidate from a fresh fork.
pub(crate) fn run(
    fork: &mut impl Fork,
    needs_reset: bool,
    plan: &RolloutPlan<'_>,
    out: &mut RolloutOutcome,
) -> Result<(), EnvError> {
    if needs_reset {
        return Err(EnvError::NeedsReset);
    }
    check_plan(fork.spec(), plan)?;
    let (h, a, c, i) = {
        let spec = fork.spec();
        (
            plan.horizon,
            spec.action_dim(),
            spec.num_costs(),
            spec.num_info(),
        )
    };
    out.prepare(fork.spec(), plan.outcome_candidates(), h);
    for k in 0..plan.outcome_candidates() {
        fork.fork()?;
        // The backup's own candidate (`include_backup`) follows it from the first step.
        let own = k == plan.candidates;
        for t in 0..h {
            let r = k * h + t;
            let action = &mut out.actions[r * a..(r + 1) * a];
            match plan.backup {
                Some(b) if t > 0 || own => fork.backup_fork(b, action)?,
                Some(_) => action.copy_from_slice(&plan.actions[k * a..(k + 1) * a]),
                None => action.copy_from_slice(&plan.actions[r * a..(r + 1) * a]),
            }
            let result = fork.step_fork(
                &out.actions[r * a..(r + 1) * a],
                &mut out.costs[r * c..(r + 1) * c],
                &mut out.info[r * i..(r + 1) * i],
            )?;
            out.rewards[r] = result.reward;
            out.terminated[r] = result.terminated;
            out.truncated[r] = result.truncated;
            out.lengths[k] = t as u32 + 1;
            if result.done() {
                break;
            }
        }
    }
    Ok(())
}

/// The rollout of any env through its own `snapshot`, `restore` and `step`: the definition
/// the faster forks are tested against. The instance is restored to its snapshot before each
/// candidate and at the end, also when a step fails.
pub fn rollout_by_restore<E: Env + ?Sized>(
    env: &mut E,
    plan: &RolloutPlan<'_>,
    out: &mut RolloutOutcome,
) -> Result<(), EnvError> {
    if env.needs_reset() {
        return Err(EnvError::NeedsReset);
    }
    check_plan(env.spec(), plan)?;
    let keep = env.snapshot();
    let obs = vec![0.0; env.spec().obs_dim()];
    let mut fork = ByRestore {
        env,
        keep: &keep,
        obs,
        first: true,
    };
    let result = run(&mut fork, false, plan, out);
    let restored = fork.env.restore(&keep);
    result.and(restored)
}

struct ByRestore<'a, E: Env + ?Sized> {
    env: &'a mut E,
    keep: &'a [u8],
    obs: Vec<f32>,
    /// The live state is the fork for the first candidate.
    first: bool,
}

impl<E: Env + ?Sized> Fork for ByRestore<'_, E> {
    fn spec(&self) -> &EnvSpec {
        self.env.spec()
    }
    fn fork(&mut self) -> Result<(), EnvError> {
        if !std::mem::take(&mut self.first) {
            self.env.restore(self.keep)?;
        }
        Ok(())
    }
    fn step_fork(
        &mut self,
        action: &[f32],
        costs: &mut [f32],
        info: &mut [f32],
    ) -> Result<StepResult, EnvError> {
        self.env.step(
            action,
            EnvOutput {
                obs: &mut self.obs,
                costs,
                info,
            },
        )
    }
    fn backup_fork(&self, backup: usize, action: &mut [f32]) -> Result<(), EnvError> {
        self.env.backup_action(backup, action)
    }
}

/// The refusal of an env without backup policies.
pub(crate) fn no_backup(spec: &EnvSpec, backup: usize) -> EnvError {
    EnvError::InvalidArgument(format!(
        "backup policy {backup} does not exist: {} has {:?}",
        spec.id, spec.backup_policies
    ))
}
