//! PID-Lag (Stooke, Achiam & Abbeel 2020; OmniSafe `pid_lagrange/cppo_pid.py`): PPO-Lag with
//! each multiplier set by a PID controller on the episode cost's violation instead of a
//! gradient step, which damps the oscillation of λ around the limit. The policy update is
//! PPO's clipped passes on (A_r − Σ_c λ_c·A_c)/(1 + Σ_c λ_c).
//!
//! The update rule and defaults, with their sources: `docs/algorithms.md` §PID-Lag.

use super::ppo::{clipped_passes, PpoParams};
use super::{AlgoEntry, Algorithm, BuildContext, Collection, UpdateInput, UpdateReport};
use crate::config::OnPolicyConfig;
use crate::lagrange::{ChannelMultipliers, PidLagrange};
use crate::nets::{Act, ActorCritic, Params};
use crate::on_policy::{prepare, Networks};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "pid-lag",
    summary: "PPO with PID multipliers: PPO-Lag with less overshoot around the limit",
    constrained: true,
    tables: &["on_policy", "ppo", "pid_lag"],
    build: |b| Ok(Box::new(PidLag::new(b)?)),
};

pub struct PidLag {
    nets: Networks,
    params: PpoParams,
    cfg: OnPolicyConfig,
    multipliers: ChannelMultipliers<PidLagrange>,
}

impl PidLag {
    pub fn new(b: &BuildContext) -> Result<Self> {
        let p = &b.cfg.pid_lag;
        Ok(Self {
            nets: Networks::new(&b.cfg.on_policy, b.spec, b.cfg.seed)?,
            params: PpoParams::of(b.cfg),
            cfg: b.cfg.on_policy.clone(),
            multipliers: ChannelMultipliers::new(b.constraints, |limit| {
                PidLagrange::new(limit, p.kp, p.ki, p.kd, p.init)
            }),
        })
    }
}

impl Algorithm for PidLag {
    fn name(&self) -> &'static str {
        ENTRY.name
    }
    fn collection(&self) -> Collection {
        Collection::Epoch { snapshots: false }
    }
    fn actor_critic(&self) -> Option<&ActorCritic> {
        Some(&self.nets.ac)
    }
    fn policy(&self) -> &dyn Act {
        &self.nets.ac.actor
    }
    fn params(&self) -> &Params {
        &self.nets.ac.params
    }
    fn begin_epoch(&mut self, epoch: usize, epochs: usize) {
        self.nets.begin_epoch(epoch, epochs);
    }
    fn update(&mut self, input: UpdateInput<'_>) -> Result<UpdateReport> {
        // The multipliers first, from the episodes that ended (none ended: λ stays).
        self.multipliers.update(input.episodes);
        let lambdas = self.multipliers.lambdas();
        let (_, data) = prepare(&self.nets.ac, input.rollout()?, &self.cfg, &lambdas)?;
        clipped_passes(&mut self.nets, &data, &self.params, input.rng)
    }
    fn multipliers(&self) -> Vec<f64> {
        self.multipliers.values()
    }
}
