//! SAC (Haarnoja et al. 2018; OmniSafe `off_policy/sac.py`, SB3 `SAC`): a tanh-squashed
//! Gaussian actor, twin Q critics with Polyak-averaged targets, and an entropy temperature α
//! learned towards H_target = −|A|. Every gradient step samples a minibatch from the replay
//! buffer and takes, in OmniSafe's order:
//!
//! - critics: y = r + γ(1 − terminated)·(min_i Q_targ,i(s', ã') − α·log π(ã'|s')), ã' ~ π(·|s'),
//!   each Q_i descending mean (Q_i(s, a) − y)²; a truncated transition bootstraps (only
//!   termination zeroes the target's tail);
//! - actor: ã ~ π(·|s) reparameterised, descending mean(α·log π(ã|s) − min_i Q_i(s, ã)) — with
//!   cost critics and multipliers (`sac-lag`), [α·log π − min_i Q_i + Σ_c λ_c·Q_c]/(1 + Σ_c λ_c);
//! - α (with `auto_alpha`): log α descending −log α·(log π(ã|s) + H_target);
//! - targets: φ_targ ← (1 − τ)·φ_targ + τ·φ.
//!
//! Cost critics Q_c (one per constrained channel, `sac-lag`) learn y_c = c + γ_c(1 −
//! terminated)·Q_c,targ(s', ã'). The update rules and defaults, with their sources:
//! `docs/algorithms.md` §SAC and §SAC-Lag.

use candle_core::{Tensor, Var};
use candle_nn::{AdamW, Optimizer};
use hardline_envs::EnvSpec;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{AlgoEntry, Algorithm, Collection, UpdateInput, UpdateReport};
use crate::config::{Config, OffPolicyConfig, SacConfig};
use crate::nets::{Act, Params, DEVICE};
use crate::off_policy::{
    add_cost_critic_losses, lagrangian_actor_loss, replay_collection, td_loss, td_target,
    BatchTensors, SquashedGaussian, WithTarget,
};
use crate::on_policy::adam;
use crate::replay::{Minibatch, Sampler};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "sac",
    summary: "Soft Actor-Critic from a replay buffer, unconstrained (costs logged): the off-policy reference return",
    constrained: false,
    tables: &["off_policy", "sac"],
    build: |b| Ok(Box::new(Sac::new(b.cfg, b.spec)?)),
};

/// What an algorithm adds to SAC's gradient step (WC-SAC's Gaussian safety critics and its
/// safety weight); SAC and SAC-Lag add nothing. Its networks and optimisers are its own, so
/// it changes none of SAC's numbers.
pub trait SacExtension {
    /// After SAC's critic step, on the same minibatch `b` and the next action ã' ~ π(·|s')
    /// the reward critics' targets used: the extension's own critic step; returns its loss.
    fn critic_step(&mut self, b: &BatchTensors, next_action: &Tensor) -> Result<f64>;
    /// The per-row term (`batch`) it adds to the actor's objective at the reparameterised
    /// ã (`action`), its own parameters held constant.
    fn actor_term(&self, obs: &Tensor, action: &Tensor) -> Result<Tensor>;
    /// After the actor's and α's steps: its other parameters and its targets' Polyak step.
    fn finish_step(&mut self, tau: f64) -> Result<()>;
}

/// SAC's networks, optimisers and minibatch buffers; `sac-lag` adds cost critics.
pub struct SacNets {
    pub actor: SquashedGaussian,
    pub q: [WithTarget; 2],
    /// `(channel, critic)` per constrained channel.
    pub cost_q: Vec<(usize, WithTarget)>,
    pub log_alpha: Var,
    pub params: Params,
    actor_opt: AdamW,
    critic_opt: AdamW,
    alpha_opt: AdamW,
    target_entropy: f64,
    cfg: OffPolicyConfig,
    sac: SacConfig,
    mb: Minibatch,
}

impl SacNets {
    /// Networks for `spec` with a cost critic for each of `cost_channels`, seeded by the run.
    pub fn new(cfg: &Config, spec: &EnvSpec, cost_channels: &[usize]) -> Result<Self> {
        let o = &cfg.off_policy;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let mut params = Params::new();
        let (obs_dim, hidden) = (spec.obs_dim(), &o.hidden);
        let actor = SquashedGaussian::new(
            "actor",
            obs_dim,
            hidden,
            &spec.action_space,
            &mut rng,
            &mut params,
        )?;
        let a = actor.act_dim;
        let mut q = |name: &str| WithTarget::new(name, obs_dim, a, hidden, &mut rng, &mut params);
        let q = [q("q0")?, q("q1")?];
        let cost_q = cost_channels
            .iter()
            .map(|&c| {
                let name = format!("cost_q{c}");
                Ok((
                    c,
                    WithTarget::new(&name, obs_dim, a, hidden, &mut rng, &mut params)?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let log_alpha =
            Var::from_tensor(&Tensor::new(&[cfg.sac.alpha_init.ln() as f32], &DEVICE)?)?;
        params.insert("log_alpha".into(), log_alpha.clone());
        let mut critic_vars: Vec<Var> = q.iter().flat_map(|n| n.online.vars()).collect();
        critic_vars.extend(cost_q.iter().flat_map(|(_, n)| n.online.vars()));
        Ok(Self {
            actor_opt: adam(actor.net.vars(), o.actor_lr)?,
            critic_opt: adam(critic_vars, o.critic_lr)?,
            alpha_opt: adam(vec![log_alpha.clone()], cfg.sac.alpha_lr)?,
            target_entropy: cfg.sac.target_entropy.unwrap_or(-(a as f64)),
            actor,
            q,
            cost_q,
            log_alpha,
            params,
            cfg: o.clone(),
            sac: cfg.sac.clone(),
            mb: Minibatch::default(),
        })
    }

    /// The replay schedule of `[off_policy]`.
    pub fn collection(&self) -> Collection {
        replay_collection(&self.cfg)
    }

    pub fn alpha(&self) -> Result<f64> {
        Ok((self.log_alpha.as_tensor().to_vec1::<f32>()?[0] as f64).exp())
    }

    /// `updates` gradient steps on minibatches of `replay`; `lambdas[k]` weighs cost critic
    /// `k` in the actor's loss (empty: SAC).
    pub fn steps(
        &mut self,
        replay: &mut Sampler,
        updates: usize,
        lambdas: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateReport> {
        self.steps_with(replay, updates, lambdas, None, rng)
    }

    /// The same, with `ext`'s additions in every step.
    pub fn steps_with(
        &mut self,
        replay: &mut Sampler,
        updates: usize,
        lambdas: &[f64],
        mut ext: Option<&mut dyn SacExtension>,
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateReport> {
        let mut report = UpdateReport::default();
        for _ in 0..updates {
            let (a, c, e) = self.step(replay, lambdas, ext.as_deref_mut(), rng)?;
            report.actor_loss += a / updates as f64;
            report.critic_loss += c / updates as f64;
            report.entropy += e / updates as f64;
        }
        report.passes = updates;
        report.kl = f64::NAN;
        report.alpha = Some(self.alpha()?);
        Ok(report)
    }

    /// One gradient step; returns (actor loss, critic loss, −mean log π).
    fn step<'e>(
        &mut self,
        replay: &mut Sampler,
        lambdas: &[f64],
        mut ext: Option<&mut (dyn SacExtension + 'e)>,
        rng: &mut ChaCha8Rng,
    ) -> Result<(f64, f64, f64)> {
        let b = BatchTensors::sample(
            replay,
            self.cfg.batch_size,
            &self.actor.scale,
            rng,
            &mut self.mb,
        )?;
        let alpha = self.alpha()?;

        // Critics: TD targets from the targets at ã' ~ π(·|s'), held constant.
        let next = self.actor.rsample(&b.next_obs, rng)?;
        let next_a = next.action.detach();
        let next_logp = next.logp.detach();
        let q_next = self.q[0]
            .target
            .q_frozen(&b.next_obs, &next_a)?
            .minimum(&self.q[1].target.q_frozen(&b.next_obs, &next_a)?)?
            .sub(&next_logp.affine(alpha, 0.0)?)?;
        let y = td_target(&b.rewards, &b.bootstrap(self.cfg.gamma)?, &q_next)?;
        let mut critic_loss = Tensor::new(0f32, &DEVICE)?;
        for q in &self.q {
            critic_loss = critic_loss.add(&td_loss(&q.online, &b.obs, &b.actions, &y)?)?;
        }
        let critic_loss =
            add_cost_critic_losses(critic_loss, &self.cost_q, &b, &next_a, self.cfg.cost_gamma)?;
        self.critic_opt.step(&critic_loss.backward()?)?;
        let mut critic_report = critic_loss.to_scalar::<f32>()? as f64;
        if let Some(ext) = ext.as_deref_mut() {
            critic_report += ext.critic_step(&b, &next_a)?;
        }

        // Actor: reparameterised ã, the critics held constant.
        let pi = self.actor.rsample(&b.obs, rng)?;
        let q_pi = self.q[0]
            .online
            .q_frozen(&b.obs, &pi.action)?
            .minimum(&self.q[1].online.q_frozen(&b.obs, &pi.action)?)?;
        let mut objective = pi.logp.affine(alpha, 0.0)?.sub(&q_pi)?;
        if let Some(ext) = ext.as_deref() {
            objective = objective.add(&ext.actor_term(&b.obs, &pi.action)?)?;
        }
        let actor_loss =
            lagrangian_actor_loss(objective, &self.cost_q, &b.obs, &pi.action, lambdas)?;
        self.actor_opt.step(&actor_loss.backward()?)?;

        // α towards the target entropy.
        let logp = pi.logp.detach();
        if self.sac.auto_alpha {
            let alpha_loss = logp
                .affine(1.0, self.target_entropy)?
                .broadcast_mul(self.log_alpha.as_tensor())?
                .mean_all()?
                .neg()?;
            self.alpha_opt.step(&alpha_loss.backward()?)?;
        }

        for q in self.q.iter().chain(self.cost_q.iter().map(|(_, q)| q)) {
            q.polyak(self.cfg.tau)?;
        }
        if let Some(ext) = ext {
            ext.finish_step(self.cfg.tau)?;
        }
        Ok((
            actor_loss.to_scalar::<f32>()? as f64,
            critic_report,
            -(logp.mean_all()?.to_scalar::<f32>()? as f64),
        ))
    }
}

/// SAC: the steps above with no cost critic.
pub struct Sac {
    nets: SacNets,
}

impl Sac {
    pub fn new(cfg: &Config, spec: &EnvSpec) -> Result<Self> {
        Ok(Self {
            nets: SacNets::new(cfg, spec, &[])?,
        })
    }
}

impl Algorithm for Sac {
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
        let (mut replay, updates, rng) = input.replay()?;
        self.nets.steps(&mut replay, updates, &[], rng)
    }
}
