//! TRPO-Lag (Ray et al. 2019; OmniSafe `naive_lagrange/trpo_lag.py`): PPO-Lag's multipliers
//! (one per constrained channel, updated from the epoch's mean episode cost first), then
//! TRPO's natural-gradient step on the combined advantage (A_r − Σ_c λ_c·A_c)/(1 + Σ_c λ_c).
//!
//! The update rule and defaults, with their sources: `docs/algorithms.md` §TRPO-Lag.

use super::trpo::{finish, natural_gradient_step, TrpoParams};
use super::{AlgoEntry, Algorithm, BuildContext, Collection, UpdateInput, UpdateReport};
use crate::config::OnPolicyConfig;
use crate::lagrange::{ChannelMultipliers, Lagrange};
use crate::nets::{Act, ActorCritic, Params};
use crate::on_policy::{prepare, Networks};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "trpo-lag",
    summary:
        "TRPO with Lagrange multipliers: PPO-Lag's constraint handling with trust-region steps",
    constrained: true,
    tables: &["on_policy", "trust_region", "lagrange"],
    build: |b| Ok(Box::new(TrpoLag::new(b)?)),
};

pub struct TrpoLag {
    nets: Networks,
    params: TrpoParams,
    cfg: OnPolicyConfig,
    multipliers: ChannelMultipliers<Lagrange>,
}

impl TrpoLag {
    pub fn new(b: &BuildContext) -> Result<Self> {
        let l = &b.cfg.lagrange;
        Ok(Self {
            nets: Networks::new(&b.cfg.on_policy, b.spec, b.cfg.seed)?,
            params: TrpoParams::of(b.cfg),
            cfg: b.cfg.on_policy.clone(),
            multipliers: ChannelMultipliers::new(b.constraints, |limit| {
                let mut m = Lagrange::new(limit, l.init, l.lr);
                m.optimizer = l.optimizer;
                m
            }),
        })
    }
}

impl Algorithm for TrpoLag {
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
        let step = natural_gradient_step(&self.nets.ac, &data, &data.adv, None, &self.params)?;
        finish(&mut self.nets, &data, step, &self.cfg, input.rng)
    }
    fn multipliers(&self) -> Vec<f64> {
        self.multipliers.values()
    }
}
