//! The PPO-clip update (OmniSafe `base/ppo.py`), shared by `ppo`, `ppo-lag` and `pid-lag`.

use candle_core::{backprop::GradStore, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::nets::{ActorCritic, DEVICE};
use crate::rollout::Rollout;
use crate::Result;

/// Adam: candle's AdamW with weight decay 0 (its default is 0.01).
pub fn adam(vars: Vec<Var>, lr: f64) -> Result<AdamW> {
    Ok(AdamW::new(
        vars,
        ParamsAdamW {
            lr,
            weight_decay: 0.0,
            ..Default::default()
        },
    )?)
}

/// Scales `grads` of `vars` so that their global L2 norm is at most `max_norm`; returns the
/// norm before clipping.
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> Result<f64> {
    let mut total = 0.0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            total += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        }
    }
    let norm = total.sqrt();
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.get(v.as_tensor()) {
                let scaled = g.affine(scale, 0.0)?;
                grads.insert(v.as_tensor(), scaled);
            }
        }
    }
    Ok(norm)
}

/// The tensors of one epoch's update.
pub struct UpdateData {
    pub obs: Tensor,
    /// `B × act_dim` f32 (Gaussian) or `B` u32 (categorical).
    pub actions: Tensor,
    pub logp_old: Tensor,
    pub dist_old: Tensor,
    pub log_std_old: Option<Tensor>,
    /// The advantage the actor maximises (already combined and standardised).
    pub adv: Tensor,
    pub ret: Tensor,
    /// `B × num_costs`.
    pub cost_ret: Option<Tensor>,
    pub len: usize,
}

impl UpdateData {
    pub fn new(
        ac: &ActorCritic,
        r: &Rollout,
        adv: &[f32],
        ret: &[f32],
        cost_ret: &[Vec<f32>],
    ) -> Result<Self> {
        let b = r.n * r.t;
        let actions = if ac.actor.is_discrete() {
            let idx: Vec<u32> = r.actions.iter().map(|&a| a as u32).collect();
            Tensor::from_vec(idx, b, &DEVICE)?
        } else {
            Tensor::from_slice(&r.actions, (b, r.act_dim), &DEVICE)?
        };
        let cost_ret = if cost_ret.is_empty() {
            None
        } else {
            let nc = cost_ret.len();
            let mut m = vec![0.0f32; b * nc];
            for (c, col) in cost_ret.iter().enumerate() {
                for (k, v) in col.iter().enumerate() {
                    m[k * nc + c] = *v;
                }
            }
            Some(Tensor::from_vec(m, (b, nc), &DEVICE)?)
        };
        let log_std_old = match &ac.actor.head {
            crate::nets::Head::Gaussian { log_std } => Some(log_std.as_tensor().detach().copy()?),
            crate::nets::Head::Categorical { .. } => None,
        };
        Ok(Self {
            obs: Tensor::from_slice(&r.obs, (b, r.obs_dim), &DEVICE)?,
            actions,
            logp_old: Tensor::from_slice(&r.logp, b, &DEVICE)?,
            dist_old: Tensor::from_slice(&r.dist, (b, r.dist_width), &DEVICE)?,
            log_std_old,
            adv: Tensor::from_slice(adv, b, &DEVICE)?,
            ret: Tensor::from_slice(ret, b, &DEVICE)?,
            cost_ret,
            len: b,
        })
    }
}

/// What an update did.
#[derive(Debug, Clone, Default)]
pub struct UpdateStats {
    /// Mean KL(old ‖ new) over the epoch's data after the last pass.
    pub kl: f64,
    pub entropy: f64,
    /// Passes completed before the KL early stop.
    pub passes: usize,
    pub actor_loss: f64,
    pub critic_loss: f64,
}

pub struct PpoParams {
    pub update_iters: usize,
    pub minibatch: usize,
    pub clip: f64,
    pub target_kl: f64,
    pub max_grad_norm: f64,
    pub critic_norm_coef: f64,
    pub entropy_coef: f64,
}

/// Mean KL(old‖π) and entropy of the current policy over all of `d`.
pub fn kl_entropy(ac: &ActorCritic, d: &UpdateData) -> Result<(f64, f64)> {
    let dist = ac.actor.dist(&d.obs)?;
    let kl = dist
        .kl_from(&d.dist_old, d.log_std_old.as_ref())?
        .mean_all()?
        .to_scalar::<f32>()? as f64;
    let ent = dist.entropy()?.mean_all()?.to_scalar::<f32>()? as f64;
    Ok((kl, ent))
}

/// Critic loss on the rows `idx`: MSE of the reward critic and every cost critic, plus the
/// L2 norm of their parameters times `critic_norm_coef`.
pub fn critic_loss(ac: &ActorCritic, d: &UpdateData, idx: &Tensor, coef: f64) -> Result<Tensor> {
    let obs = d.obs.index_select(idx, 0)?;
    let v = ac.value.forward(&obs)?.squeeze(1)?;
    let mut loss = v.sub(&d.ret.index_select(idx, 0)?)?.sqr()?.mean_all()?;
    if let Some(cr) = &d.cost_ret {
        let cr = cr.index_select(idx, 0)?;
        for (c, net) in ac.cost_values.iter().enumerate() {
            let vc = net.forward(&obs)?.squeeze(1)?;
            let target = cr.narrow(1, c, 1)?.squeeze(1)?;
            loss = loss.add(&vc.sub(&target)?.sqr()?.mean_all()?)?;
        }
    }
    if coef > 0.0 {
        for var in ac.critic_vars() {
            if var.dims().len() == 2 {
                loss = loss.add(&var.as_tensor().sqr()?.sum_all()?.affine(coef, 0.0)?)?;
            }
        }
    }
    Ok(loss)
}

/// Fits the critics: `passes` shuffled passes of minibatch Adam steps.
pub fn fit_critics(
    ac: &ActorCritic,
    opt: &mut AdamW,
    d: &UpdateData,
    p: &PpoParams,
    rng: &mut ChaCha8Rng,
) -> Result<f64> {
    let vars = ac.critic_vars();
    let mut order: Vec<u32> = (0..d.len as u32).collect();
    let mut last = 0.0;
    for _ in 0..p.update_iters {
        order.shuffle(rng);
        for chunk in order.chunks(p.minibatch) {
            let idx = Tensor::from_slice(chunk, chunk.len(), &DEVICE)?;
            let loss = critic_loss(ac, d, &idx, p.critic_norm_coef)?;
            let mut grads = loss.backward()?;
            clip_grad_norm(&mut grads, &vars, p.max_grad_norm)?;
            opt.step(&grads)?;
            last = loss.to_scalar::<f32>()? as f64;
        }
    }
    Ok(last)
}

/// PPO-clip: `update_iters` shuffled passes of minibatch steps over the epoch's data for the
/// actor (and the critics, in the same passes as OmniSafe does), stopping after a pass whose
/// KL exceeds `target_kl`.
pub fn update(
    ac: &ActorCritic,
    actor_opt: &mut AdamW,
    critic_opt: &mut AdamW,
    d: &UpdateData,
    p: &PpoParams,
    rng: &mut ChaCha8Rng,
) -> Result<UpdateStats> {
    let actor_vars = ac.actor.vars();
    let critic_vars = ac.critic_vars();
    let mut order: Vec<u32> = (0..d.len as u32).collect();
    let mut stats = UpdateStats::default();
    for _ in 0..p.update_iters {
        order.shuffle(rng);
        for chunk in order.chunks(p.minibatch) {
            let idx = Tensor::from_slice(chunk, chunk.len(), &DEVICE)?;
            // Critics.
            let closs = critic_loss(ac, d, &idx, p.critic_norm_coef)?;
            let mut grads = closs.backward()?;
            clip_grad_norm(&mut grads, &critic_vars, p.max_grad_norm)?;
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
            clip_grad_norm(&mut grads, &actor_vars, p.max_grad_norm)?;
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
