//! DDPG-Lag (OmniSafe `off_policy/ddpg_lag.py`): DDPG with a cost critic Q_c and a Lagrange
//! multiplier λ_c per constrained channel. λ_c descends −λ_c·(Ĵ_C − d_c) with Adam at every
//! update, Ĵ_C the mean cost of the last `window` episodes, once `warmup_epochs` epochs have
//! passed — SAC-Lag's schedule, [`OffPolicyMultipliers`]; the actor descends
//! mean[−Q(s, μ(s)) + Σ_c λ_c·Q_c(s, μ(s))]/(1 + Σ_c λ_c) (see `ddpg.rs`), so that a large λ
//! does not also scale up the actor's step.
//!
//! The update rule and defaults (`[ddpg_lag]`), with their sources: `docs/algorithms.md`
//! §SAC-Lag and §DDPG-Lag.

use super::ddpg::{DeterministicNets, DeterministicOptions};
use super::{AlgoEntry, Algorithm, BuildContext, Collection, UpdateInput, UpdateReport};
use crate::lagrange::OffPolicyMultipliers;
use crate::nets::{Act, Params};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "ddpg-lag",
    summary: "DDPG with a cost critic and a Lagrange multiplier per constrained channel (the DVML study's learner); TD3-Lag is usually the better choice",
    constrained: true,
    tables: &["off_policy", "ddpg", "ddpg_lag"],
    build: |b| {
        Ok(Box::new(DdpgLag::new(
            ENTRY.name,
            b,
            DeterministicOptions::ddpg(),
        )?))
    },
};

/// DDPG-Lag, or TD3-Lag (the same struct with [`DeterministicOptions::td3`]).
pub struct DdpgLag {
    name: &'static str,
    nets: DeterministicNets,
    /// λ per constraint, in the order of `nets.cost_q`.
    multipliers: OffPolicyMultipliers,
}

impl DdpgLag {
    /// Registered as `name`, its step as `options` say.
    pub fn new(
        name: &'static str,
        b: &BuildContext,
        options: DeterministicOptions,
    ) -> Result<Self> {
        let channels: Vec<usize> = b.constraints.iter().map(|c| c.index).collect();
        Ok(Self {
            name,
            nets: DeterministicNets::new(b.cfg, b.spec, options, &channels)?,
            multipliers: OffPolicyMultipliers::new(b.constraints, &b.cfg.ddpg_lag),
        })
    }
}

impl Algorithm for DdpgLag {
    fn name(&self) -> &'static str {
        self.name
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::ddpg::tests::{pendulum_spec, set_linear_in_action, small_config};
    use candle_core::Tensor;
    use candle_nn::Optimizer;

    /// With Q_r(s, a) = a + 10 and Q_c(s, a) = 3(a + 10), the actor's loss has slope
    /// (−1 + 3λ)/(1 + λ) in a: below λ = 1/3 descending it raises a (more reward), above it
    /// lowers a (less cost). Checked through the gradient of the actor's output bias, whose
    /// da/db = 1 − a² > 0.
    #[test]
    fn the_lagrangian_actor_gradient_turns_from_reward_to_cost_as_lambda_grows() {
        let mut spec = pendulum_spec();
        spec.cost_channels = vec!["made-up".into()];
        let cfg = small_config(vec![4]);
        let obs_dim = spec.obs_dim();
        for options in [
            DeterministicOptions::ddpg(),
            DeterministicOptions::td3(&cfg.td3),
        ] {
            let nets = DeterministicNets::new(&cfg, &spec, options, &[0]).unwrap();
            set_linear_in_action(&nets.q[0].online, obs_dim, 1.0, 0.0);
            set_linear_in_action(&nets.cost_q[0].1.online, obs_dim, 3.0, 0.0);
            let obs = crate::nets::matrix(&[0.3f32, -0.2, 0.1, 1.0, 0.0, -1.0], 3).unwrap();
            let a: Vec<f32> = nets
                .actor
                .forward(&obs)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            let bias = &nets.actor.net.layers().last().unwrap().1;
            for (lambda, sign) in [(0.0, -1.0), (0.2, -1.0), (0.5, 1.0), (5.0, 1.0)] {
                let loss = nets.actor_loss(&obs, &[lambda]).unwrap();
                let grads = loss.backward().unwrap();
                let g = grads
                    .get(bias.as_tensor())
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()[0] as f64;
                let slope = (-1.0 + 3.0 * lambda) / (1.0 + lambda);
                let want = a
                    .iter()
                    .map(|a| slope * (1.0 - (*a as f64).powi(2)))
                    .sum::<f64>()
                    / 2.0;
                assert!((g - want).abs() < 1e-5, "λ {lambda}: {g} vs {want}");
                assert_eq!(g.signum(), sign, "λ {lambda}");
                // The critics are held constant: the actor's loss gives them no gradient.
                for v in nets.q[0]
                    .online
                    .vars()
                    .iter()
                    .chain(&nets.cost_q[0].1.online.vars())
                {
                    assert!(grads.get(v.as_tensor()).is_none());
                }
            }
            // One descent step with a large λ moves μ(s) down, with λ = 0 up.
            for (lambda, down) in [(0.0, false), (5.0, true)] {
                let nets = DeterministicNets::new(&cfg, &spec, options, &[0]).unwrap();
                set_linear_in_action(&nets.q[0].online, obs_dim, 1.0, 0.0);
                set_linear_in_action(&nets.cost_q[0].1.online, obs_dim, 3.0, 0.0);
                let mean = |t: Tensor| t.mean_all().unwrap().to_scalar::<f32>().unwrap();
                let before = mean(nets.actor.forward(&obs).unwrap());
                let mut opt = crate::on_policy::adam(nets.actor.net.vars(), 1e-2).unwrap();
                opt.step(
                    &nets
                        .actor_loss(&obs, &[lambda])
                        .unwrap()
                        .backward()
                        .unwrap(),
                )
                .unwrap();
                let after = mean(nets.actor.forward(&obs).unwrap());
                assert_eq!(after < before, down, "λ {lambda}: {before} → {after}");
            }
        }
    }
}
