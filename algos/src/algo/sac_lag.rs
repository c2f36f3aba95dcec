//! SAC-Lag (OmniSafe `off_policy/sac_lag.py`): SAC with a cost critic Q_c and a Lagrange
//! multiplier λ_c per constrained channel. λ_c descends −λ_c·(Ĵ_C − d_c) with Adam at every
//! update, Ĵ_C the mean cost of the last `window` episodes, once `warmup_epochs` epochs have
//! passed (OmniSafe: `if self._epoch > warmup_epochs`); the actor descends
//! [α·log π − min_i Q_i + Σ_c λ_c·Q_c]/(1 + Σ_c λ_c) (see `sac.rs`).
//!
//! The update rule and defaults, with their sources: `docs/algorithms.md` §SAC-Lag.

use super::sac::SacNets;
use super::{AlgoEntry, Algorithm, BuildContext, Collection, UpdateInput, UpdateReport};
use crate::lagrange::OffPolicyMultipliers;
use crate::nets::{Act, Params};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "sac-lag",
    summary: "SAC with a cost critic and a Lagrange multiplier per constrained channel: the off-policy safe learner",
    constrained: true,
    tables: &["off_policy", "sac", "sac_lag"],
    build: |b| Ok(Box::new(SacLag::new(b)?)),
};

pub struct SacLag {
    nets: SacNets,
    /// λ per constraint, in the order of `nets.cost_q`.
    multipliers: OffPolicyMultipliers,
}

impl SacLag {
    pub fn new(b: &BuildContext) -> Result<Self> {
        let channels: Vec<usize> = b.constraints.iter().map(|c| c.index).collect();
        Ok(Self {
            nets: SacNets::new(b.cfg, b.spec, &channels)?,
            multipliers: OffPolicyMultipliers::new(b.constraints, &b.cfg.sac_lag),
        })
    }
}

impl Algorithm for SacLag {
    fn name(&self) -> &'static str {
        ENTRY.name
    }
    fn collection(&self) -> Collection {
        self.nets.collection()
    }
    fn policy(&self) -> &dyn Act {
        &self.nets.actor
    }
    fn params(&self) -> &Params {
        &self.nets.params
    }
    fn update(&mut self, mut input: UpdateInput<'_>) -> Result<UpdateReport> {
        self.multipliers.update(input.episodes, input.epoch);
        let lambdas = self.multipliers.values();
        let (mut replay, updates, rng) = input.replay()?;
        self.nets.steps(&mut replay, updates, &lambdas, rng)
    }
    fn multipliers(&self) -> Vec<f64> {
        self.multipliers.values()
    }
}
