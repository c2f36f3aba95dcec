//! PPO-clip (Schulman et al. 2017; OmniSafe `base/ppo.py`): `update_iters` shuffled passes
//! of minibatch steps on the clipped surrogate, critics fitted in the same passes, stopped
//! after a pass whose KL exceeds `target_kl`. `ppo-lag` and `pid-lag` run the same passes on
//! their combined advantage.
//!
//! The update rule and defaults, with their sources: `docs/algorithms.md` §PPO.

use candle_core::Tensor;
use candle_nn::{AdamW, Optimizer};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use super::{AlgoEntry, Algorithm, Collection, UpdateInput, UpdateReport};
use crate::config::Config;
use crate::nets::{Act, ActorCritic, Params, DEVICE};
use crate::on_policy::{
    clip_grad_norm, critic_loss, kl_entropy, prepare, CriticFit, Networks, UpdateData,
};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "ppo",
    summary: "PPO-clip, unconstrained (costs logged, not optimised): the reference return",
    constrained: false,
    tables: &["on_policy", "ppo"],
    build: |b| Ok(Box::new(Ppo::new(b.cfg, b.spec)?)),
};

/// The clipped passes' parameters.
pub struct PpoParams {
    pub clip: f64,
    pub target_kl: f64,
    pub entropy_coef: f64,
    pub critics: CriticFit,
}

impl PpoParams {
    pub fn of(cfg: &Config) -> Self {
        Self {
            clip: cfg.ppo.clip,
            target_kl: cfg.ppo.target_kl,
            entropy_coef: cfg.ppo.entropy_coef,
            critics: CriticFit::of(&cfg.on_policy),
        }
    }
}

/// PPO: the clipped passes on the reward advantage alone.
pub struct Ppo {
    nets: Networks,
    params: PpoParams,
    cfg: crate::config::OnPolicyConfig,
}

impl Ppo {
    pub fn new(cfg: &Config, spec: &hardline_envs::EnvSpec) -> Result<Self> {
        Ok(Self {
            nets: Networks::new(&cfg.on_policy, spec, cfg.seed)?,
            params: PpoParams::of(cfg),
            cfg: cfg.on_policy.clone(),
        })
    }
}

impl Algorithm for Ppo {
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
        let (_, data) = prepare(&self.nets.ac, input.rollout()?, &self.cfg, &[])?;
        clipped_passes(&mut self.nets, &data, &self.params, input.rng)
    }
}

/// PPO-clip: `update_iters` shuffled passes of minibatch steps over the epoch's data for the
/// actor (and the critics, in the same passes as OmniSafe does), stopping after a pass whose
/// KL exceeds `target_kl`.
pub fn clipped_passes(
    nets: &mut Networks,
    d: &UpdateData,
    p: &PpoParams,
    rng: &mut ChaCha8Rng,
) -> Result<UpdateReport> {
    let Networks {
        ac,
        actor_opt,
        critic_opt,
        ..
    } = nets;
    let ac: &ActorCritic = ac;
    let (actor_opt, critic_opt): (&mut AdamW, &mut AdamW) = (actor_opt, critic_opt);
    let actor_vars = ac.actor.vars();
    let critic_vars = ac.critic_vars();
    let mut order: Vec<u32> = (0..d.len as u32).collect();
    let mut stats = UpdateReport::default();
    for _ in 0..p.critics.passes {
        order.shuffle(rng);
        for chunk in order.chunks(p.critics.minibatch) {
            let idx = Tensor::from_slice(chunk, chunk.len(), &DEVICE)?;
            // Critics.
            let closs = critic_loss(ac, d, &idx, p.critics.norm_coef)?;
            let mut grads = closs.backward()?;
            clip_grad_norm(&mut grads, &critic_vars, p.critics.max_grad_norm)?;
            critic_opt.step(&grads)?;
            // Actor.
            let obs = d.obs.index_select(&idx, 0)?;
            let dist = ac.actor.dist(&obs)?;
            let logp = dist.log_prob(&d.actions.index_select(&idx, 0)?)?;
            let ratio = logp.sub(&d.logp_old.index_select(&idx, 0)?)?.exp()?;
            let adv = d.adv.index_select(&idx, 0)?;
            let surr1 = ratio.mul(&adv)?;
            let surr2 = ratio.clamp(1.0 - p.clip, 1.0 + p.clip)?.mul(&adv)?;
            let mut loss = surr1.minimum(&surr2)?.mean_all()?.neg()?;
            if p.entropy_coef != 0.0 {
                let ent = dist.entropy()?.mean_all()?;
                loss = loss.sub(&ent.affine(p.entropy_coef, 0.0)?)?;
            }
            let mut grads = loss.backward()?;
            clip_grad_norm(&mut grads, &actor_vars, p.critics.max_grad_norm)?;
            actor_opt.step(&grads)?;
            stats.actor_loss = loss.to_scalar::<f32>()? as f64;
            stats.critic_loss = closs.to_scalar::<f32>()? as f64;
        }
        stats.passes += 1;
        let (kl, _) = kl_entropy(ac, d)?;
        stats.kl = kl;
        if kl > p.target_kl {
            break;
        }
    }
    let (kl, ent) = kl_entropy(ac, d)?;
    stats.kl = kl;
    stats.entropy = ent;
    Ok(stats)
}
