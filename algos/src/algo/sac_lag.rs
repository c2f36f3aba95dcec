//! SAC-Lag (OmniSafe `off_policy/sac_lag.py`): SAC with a cost critic Q_c and a Lagrange
//! multiplier λ_c per constrained channel. λ_c descends −λ_c·(Ĵ_C − d_c) with Adam at every
//! update, Ĵ_C the mean cost of the last `window` episodes, once `warmup_epochs` epochs have
//! passed (OmniSafe: `if self._epoch > warmup_epochs`); the actor descends
//! [α·log π − min_i Q_i + Σ_c λ_c·Q_c]/(1 + Σ_c λ_c) (see `sac.rs`).
//!
//! The update rule and defaults, with their sources: `docs/algorithms.md` §SAC-Lag.

use std::collections::VecDeque;

use super::sac::SacNets;
use super::{AlgoEntry, Algorithm, BuildContext, Collection, UpdateInput, UpdateReport};
use crate::lagrange::Lagrange;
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
    /// `(channel, multiplier)` per constraint, in the order of `nets.cost_q`.
    multipliers: Vec<(usize, Lagrange)>,
    /// The costs of the last `window` episodes, per constraint.
    recent: Vec<VecDeque<f64>>,
    window: usize,
    warmup_epochs: usize,
}

impl SacLag {
    pub fn new(b: &BuildContext) -> Result<Self> {
        let l = &b.cfg.sac_lag;
        let channels: Vec<usize> = b.constraints.iter().map(|c| c.index).collect();
        Ok(Self {
            nets: SacNets::new(b.cfg, b.spec, &channels)?,
            multipliers: b
                .constraints
                .iter()
                .map(|c| {
                    let mut m = Lagrange::new(c.limit, l.lambda_init, l.lambda_lr);
                    m.optimizer = l.optimizer;
                    (c.index, m)
                })
                .collect(),
            recent: vec![VecDeque::new(); channels.len()],
            window: l.window,
            warmup_epochs: l.warmup_epochs,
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
    fn update(&mut self, input: UpdateInput<'_>) -> Result<UpdateReport> {
        let (buffer, updates) = input.replay()?;
        for ((c, m), recent) in self.multipliers.iter_mut().zip(&mut self.recent) {
            for ep in &input.episodes.costs {
                recent.push_back(ep[*c]);
                if recent.len() > self.window {
                    recent.pop_front();
                }
            }
            if input.epoch > self.warmup_epochs && !recent.is_empty() {
                m.update(recent.iter().sum::<f64>() / recent.len() as f64);
            }
        }
        let lambdas: Vec<f64> = self.multipliers.iter().map(|(_, m)| m.lambda).collect();
        self.nets.steps(buffer, updates, &lambdas, input.rng)
    }
    fn multipliers(&self) -> Vec<f64> {
        self.multipliers.iter().map(|(_, m)| m.lambda).collect()
    }
}
