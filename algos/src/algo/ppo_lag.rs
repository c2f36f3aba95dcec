//! PPO-Lag (Ray et al. 2019; OmniSafe `naive_lagrange/ppo_lag.py`): a Lagrange multiplier
//! λ_c per constrained channel, updated from the epoch's mean episode cost before the policy
//! update (gradient descent on −λ_c·(Ĵ_C − d_c), Adam by default), then PPO's clipped passes
//! on the combined advantage (A_r − Σ_c λ_c·A_c)/(1 + Σ_c λ_c).
//!
//! The update rule and defaults, with their sources: `docs/algorithms.md` §PPO-Lag.

use super::ppo::{clipped_passes, PpoParams};
use super::{AlgoEntry, Algorithm, BuildContext, Collection, UpdateInput, UpdateReport};
use crate::config::OnPolicyConfig;
use crate::lagrange::{ChannelMultipliers, Lagrange};
use crate::nets::{Act, ActorCritic, Params};
use crate::on_policy::{prepare, Networks};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "ppo-lag",
    summary:
        "PPO with a Lagrange multiplier per constrained channel: the first safe learner to try",
    constrained: true,
    tables: &["on_policy", "ppo", "lagrange"],
    build: |b| Ok(Box::new(PpoLag::new(b)?)),
};

pub struct PpoLag {
    nets: Networks,
    params: PpoParams,
    cfg: OnPolicyConfig,
    multipliers: ChannelMultipliers<Lagrange>,
}

impl PpoLag {
    pub fn new(b: &BuildContext) -> Result<Self> {
        let l = &b.cfg.lagrange;
        Ok(Self {
            nets: Networks::new(&b.cfg.on_policy, b.spec, b.cfg.seed)?,
            params: PpoParams::of(b.cfg),
            cfg: b.cfg.on_policy.clone(),
            multipliers: ChannelMultipliers::new(b.constraints, |limit| {
                let mut m = Lagrange::new(limit, l.init, l.lr);
                m.optimizer = l.optimizer;
                m
            }),
        })
    }
}

impl Algorithm for PpoLag {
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
